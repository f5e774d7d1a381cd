"""What the CLI prints and writes, checked against the data (not only exit codes): info text and
--tree, bench --quick --json rows, convert --clip / --fps / --report, --max-error without -t."""
import json
import re

import numpy as np
import pytest

from conftest import asset, patch_bench, toc_entries
from skelanim.cli import main
from skelanim.package.assets import load_package, save_package


def _depths(parents):
    d = []
    for p in parents:                      # parent-first: a parent's depth is known before its child's
        d.append(0 if p < 0 else d[p] + 1)
    return d


def test_info_text_and_tree(capsys, builtin):
    sk = builtin.skeleton
    depth = _depths(sk.parents)
    capsys.readouterr()
    assert main(["info", "--tree"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = re.match(r".*: (\d+) joints, depth (\d+), roots (.+)$", next(l for l in lines if "joints, depth" in l))
    roots = [sk.names[j] for j in range(sk.num_joints) if sk.parents[j] < 0]
    assert (int(head.group(1)), int(head.group(2)), head.group(3)) == (sk.num_joints, max(depth) + 1, ", ".join(roots))
    for c in builtin.clips:                  # duration = (F - 1) / fps (docs/format.md)
        assert f"clip {c.name!r}: {(c.num_frames - 1) / c.fps:.3f} s, {c.fps:g} fps, {c.num_frames} frames" in "\n".join(lines)
    m, s = builtin.meshes[0], builtin.skins[0]
    assert any(f"mesh {m.name!r}: {len(m.positions)} vertices, {len(m.triangles)} triangles" in l for l in lines)
    assert any(f"skin of {s.mesh!r}: {len(s.weights)} vertices, up to {int((s.weights > 0).sum(1).max())} influences"
               in l for l in lines)
    # --tree: every joint once, parent-first, indented two spaces per level below its parent
    tree = [l for l in lines if l.strip() in sk.names and not l.lstrip().startswith(("clip", "mesh", "skin"))]
    assert [l.strip() for l in tree] == list(sk.names)
    ind = [len(l) - len(l.lstrip()) for l in tree]
    assert all(ind[j] - ind[0] == 2 * depth[j] for j in range(sk.num_joints))


def test_bench_quick_json_rows(monkeypatch, capsys, tmp_path, builtin):
    """`bench --quick --json`: the README's stages, 1 and 100 characters (quick), and per-joint /
    per-vertex times that are the row's ms per frame divided out. Timing is stubbed to one call
    per measurement (performance lives in the numbers, not in this test)."""
    import time
    from skelanim import bench

    def once(fn, *a, **k):
        t = time.perf_counter()
        fn()
        return max(time.perf_counter() - t, 1e-9)
    patch_bench(monkeypatch, "_best", once)
    # the shared-BVH rows on a small file (the bench's own cmu_01_01 costs seconds to compress); the
    # dataset FK rows (torch, their own units) are tested in test_research_data.py and left out here
    small = asset("bvh/pybvh_bvh_test1.bvh")
    patch_bench(monkeypatch, "_shared_bvh", lambda: small)
    monkeypatch.setattr(bench, "dataset_fk_rows", lambda quick=False: [])
    capsys.readouterr()
    assert main(["bench", "--quick", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    stages = {r["stage"] for r in rows}
    core = ("sample", "blend", "local_to_world", "frame", "crowd_update", "skin", "sample_dense_clip",
            "sample_compressed_clip", "sample_compressed_clip_t0.5")
    for r in rows:
        if r["stage"] in core:           # the README's CPU stage rows (other rows have their own units)
            assert r["backend"] == "cpu" and r["characters"] in (1, 100) and r["ms_per_frame"] > 0, r
        if "ms_per_frame" not in r:
            continue
        work = r["characters"] * r["joints"]
        if r.get("ns_per_joint") is not None:
            assert r["ns_per_joint"] == pytest.approx(r["ms_per_frame"] * 1e6 / work, rel=0.02, abs=0.02), r
        if r.get("ns_per_vertex") is not None:
            assert r["ns_per_vertex"] == pytest.approx(r["ms_per_frame"] * 1e6 / (r["characters"] * r["vertices"]),
                                                       rel=0.02, abs=0.02), r
    assert set(core) <= stages
    skin = [r for r in rows if r["stage"] == "skin"]
    assert skin and all(r["vertices"] == builtin.meshes[0].num_vertices for r in skin)
    assert {r["characters"] for r in rows if r["stage"] == "frame"} == {1, 100}
    assert {"import_bvh", "convert_bvh", "open_package_toc", "load_package"} <= stages
    assert {r["skeleton"] for r in rows if r["stage"] == "import_bvh"} == {small.name}
    loads = [r for r in rows if r["stage"] == "load_package" and r["skeleton"] == "builtin"]
    save_package(builtin, tmp_path / "b.spu")                    # the package measured is the built-in's
    assert loads[0]["bytes"] == (tmp_path / "b.spu").stat().st_size
    assert main(["bench", "--quick"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("# skelanim bench") and len(table) == 3 + len(rows)


def test_convert_clip_fps_report(tmp_path, capsys, builtin):
    out = tmp_path / "c.spu"
    assert main(["convert", "builtin", "--clip", "run", "--clip", "walk", "--fps", "15", "-o", str(out)]) == 0
    a = load_package(out)
    assert [c.name for c in a.clips] == ["run", "walk"]          # the clips asked for, in that order
    for c in a.clips:
        src = builtin.clip(c.name)
        assert c.fps == 15 and c.num_frames == int(round(src.duration * 15)) + 1
        t = c.frame_times()
        p, q = c.sample(t, loop=False), src.sample(t, loop=False)
        np.testing.assert_allclose(p.translations, q.translations, atol=1e-5)
        d = np.minimum(np.abs(p.rotations - q.rotations).max(-1), np.abs(p.rotations + q.rotations).max(-1))
        assert d.max() < 1e-5
    # --report prints one row per clip; --max-error alone (no -t) compresses within the budget
    capsys.readouterr()
    z = tmp_path / "z.spu"
    assert main(["convert", "builtin", "--max-error", "0.5", "--report", "-o", str(z)]) == 0
    rep = capsys.readouterr().out.splitlines()
    toc = toc_entries(z.read_bytes())
    b = load_package(z)
    from skelanim.compress import measure_error
    unit = builtin.meta["unit_cm"]
    for c in builtin.clips:
        row = next(l.split() for l in rep if l.split()[:1] == [c.name])
        kept, frames = map(int, row[1].split("/"))
        assert frames == c.num_frames and int(row[2]) == toc[("CLPZ", c.name)][1]
        cc = b.clip(c.name)
        assert type(cc).__name__ == "CompressedClip" and len(cc.keys) == kept
        e = measure_error(builtin.skeleton, c, cc, unit_cm=unit)["max_cm"]
        assert e <= 0.5 * (1 + 1e-3) and f"{e:.4f}" == row[4]
