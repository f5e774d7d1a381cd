"""What a new user met on the shared files, each a one-line answer: option values out of range said
at once, Python warnings said as ``skelanim: warning: ...``, a truncated BVH refused, retarget's
``--map`` and ``--clip`` errors naming the file, a bake of a non-uniform clip at its own key times,
and a video too big for memory refused before it is drawn."""
import warnings

import numpy as np
import pytest

from conftest import TWO_JOINT_BVH_HEAD
from skelanim.cli import build_parser, main


def _error(capsys, argv):
    """``main(argv)`` fails in the project's format; returns the error line."""
    assert main(argv) == 2, argv
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert lines and lines[0].startswith("skelanim: error: "), cap.err
    assert "Traceback" not in cap.err and cap.out == ""
    return lines[0]


def _bvh(tmp_path, rows, frames=None, name="m.bvh"):
    p = tmp_path / name
    body = "".join(" ".join(f"{v:.4f}" for v in r) + "\n" for r in rows)
    p.write_text(TWO_JOINT_BVH_HEAD.replace("FRAMES", str(len(rows) if frames is None else frames)) + body)
    return p


def _rows(n):
    k = np.arange(n)[:, None]
    return np.concatenate([k * [1.0, 0, 0], k * [5.0, 2, 1], k * [3.0, 0, -4]], axis=1)


@pytest.mark.parametrize("cmd", ["compress", "convert"])
def test_threshold_outside_0_to_180_degrees_is_refused(capsys, tmp_path, cmd):
    out = str(tmp_path / "x.spu")
    for bad in ("200", "180.5", "-1"):
        line = _error(capsys, [cmd, "builtin", "-o", out, "-t", bad])
        assert line.startswith("skelanim: error: argument -t: must be"), line
    assert "must be in 0..180 degrees, got 200" in _error(capsys, [cmd, "builtin", "-o", out, "-t", "200"])
    assert build_parser().parse_args([cmd, "builtin", "-o", out, "-t", "180"]).t == 180.0
    assert not (tmp_path / "x.spu").exists()


def test_plot_order_and_jobs_values_are_checked_before_anything_runs(capsys, tmp_path):
    out = str(tmp_path / "x.spu")
    assert "argument --plot: the plot is a PNG image" in _error(
        capsys, ["compress", "builtin", "-o", out, "-t", "1", "--plot", str(tmp_path / "p.jpg")])
    assert "argument --order: expected a permutation of XYZ" in _error(
        capsys, ["export", "builtin", "-o", str(tmp_path / "x.bvh"), "--order", "XXY"])
    assert build_parser().parse_args(["export", "-o", "x.bvh", "--order", "yxz"]).order == "YXZ"
    assert "argument --jobs/-j: must be >= 1, got 0" in _error(
        capsys, ["convert", str(tmp_path), "-o", str(tmp_path / "o"), "--jobs", "0"])
    assert not list(tmp_path.iterdir())


def test_python_warnings_are_said_as_skelanim_warnings(capsys, tmp_path):
    p = _bvh(tmp_path, _rows(4), frames=6)          # complete rows short of the header's count
    shown = warnings.showwarning
    assert main(["info", str(p)]) == 0
    err = capsys.readouterr().err
    assert f"skelanim: warning: {p}: header says 6 frames, data has 4; using the data" in err.splitlines(), err
    assert "UserWarning" not in err and ".py:" not in err, err
    assert warnings.showwarning is shown                 # Python's own display is back after main
    assert main(["info", str(p), "-q"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_truncated_bvh_is_refused_naming_where_it_ends(capsys, tmp_path):
    whole = _bvh(tmp_path, _rows(8), name="whole.bvh").read_text()
    cut = tmp_path / "cut.bvh"
    for end in (whole.rindex("\n", 0, len(whole) - 1) - 20,      # inside the last row's values
                whole.rindex("-") + 1):                             # after a minus sign: "... -"
        cut.write_text(whole[:end])
        line = _error(capsys, ["info", str(cut)])
        assert line.startswith(f"skelanim: error: {cut}: truncated: the header says 8 frames, the file ends "
                               "inside frame "), line
    rows = whole.splitlines()
    rows[-4] = rows[-4].replace(rows[-4].split()[2], "abc")      # a bad value mid-file: said, with its row
    cut.write_text("\n".join(rows) + "\n")
    assert _error(capsys, ["info", str(cut)]) == f"skelanim: error: {cut}: MOTION row 5 has a non-numeric value 'abc'"


def test_retarget_map_and_clip_errors_name_the_file_and_clips_by_index(capsys, tmp_path):
    out = tmp_path / "r.spu"
    base = ["retarget", "builtin", "--to", "builtin", "-o", str(out)]
    assert _error(capsys, [*base, "--map", str(tmp_path / "no.json")]) == \
        f"skelanim: error: {tmp_path / 'no.json'}: no such file (the --map joint map)"
    bad = tmp_path / "bad.json"
    bad.write_text('{"pelvis": ')
    assert _error(capsys, [*base, "--map", str(bad)]).startswith(
        f"skelanim: error: {bad}: the joint map is not valid JSON: ")
    bad.write_text('{"NoSuchJoint": "pelvis"}')
    assert _error(capsys, [*base, "--map", str(bad)]) == f"skelanim: error: {bad}: the target has no joint 'NoSuchJoint'"
    assert "did you mean 'walk'?" in _error(capsys, [*base, "--clip", "wlk"])
    assert not out.exists()
    assert main([*base, "--clip", "1"]) == 0                    # by index, as every command
    err = capsys.readouterr().err
    assert f"wrote {out}: 1 clip on 22 joints" in err, err
    import skelanim
    assert [c.name for c in skelanim.load(out).clips] == ["walk"]


def test_bake_of_a_non_uniform_clip_samples_its_own_key_times():
    import skelanim
    from skelanim.asset import Asset
    from skelanim.bake import bake, bake_count, bake_times
    from skelanim.clip import Clip
    a = skelanim.load(None)
    walk = a.clip("walk").to_dense()
    keys = np.array([0.0, 0.1, 0.25, 0.25, 0.6, 0.93])      # uneven, a step at 0.25, ends off a 30 fps grid
    rows = np.round(keys * walk.fps).astype(int)
    c = Clip("uneven", walk.fps, walk.translations[rows], walk.rotations[rows], walk.scales[rows], times=keys)
    assert not c.uniform
    assert bake_count(c) == 6 and bake_times(c).dtype == np.float64
    np.testing.assert_array_equal(bake_times(c), keys)                 # the clip's own numbers
    assert bake_count(c, fps=10) == 10 and bake_count(c, duration=0.5) == 16      # a grid when asked
    out = bake(Asset(a.skeleton, [c], a.meshes, a.skins, "uneven"), max_memory="none")
    np.testing.assert_array_equal(out["times"], keys)
    assert len(out["world"]) == 6


def test_a_video_too_big_for_memory_is_refused_before_it_is_drawn(capsys, tmp_path, monkeypatch):
    out = tmp_path / "v.gif"
    # (`render --fps 100000` was killed by the kernel after minutes; without the check these small
    # cases render a few frames and succeed, so the test fails quickly rather than filling memory)
    line = _error(capsys, ["render", "--clip", "walk", "--fps", "60", "--max-memory", "20M", "-o", str(out)])
    assert line.startswith("skelanim: error: builtin: rendering 60 frames of 640x480 would need about "), line
    assert "over the limit of 20 MiB (--max-memory); render fewer frames" in line
    monkeypatch.setenv("SKELANIM_MAX_MEMORY", "10M")             # 30 frames of 640x480 are ~53 MiB
    assert "over the limit of 10 MiB ($SKELANIM_MAX_MEMORY)" in _error(capsys, ["render", "--clip", "walk", "-o", str(out)])
    assert not out.exists()


def test_hand_packed_chunks_errors_name_the_file(capsys, tmp_path):
    raw = tmp_path / "raw.txt"
    raw.write_text("hi\n")
    c = tmp_path / "a.chunk"
    pkg = tmp_path / "p.spu"
    assert main(["chunk", str(raw), "--type", "USER", "--name", "x", "-o", str(c)]) == 0
    assert main(["pack", str(c), "-o", str(pkg)]) == 0
    assert capsys.readouterr().err.splitlines()[-1] == f"wrote {pkg}: 1 chunk"
    assert _error(capsys, ["pack", str(raw), "-o", str(tmp_path / "q.spu")]).startswith(
        f"skelanim: error: {raw}: not a chunk file (it does not begin with ")     # was "truncated chunk file"
    c2 = tmp_path / "b.chunk"
    c2.write_bytes(c.read_bytes())
    assert _error(capsys, ["pack", str(c), str(c2), "-o", str(tmp_path / "q.spu")]) == \
        f"skelanim: error: {c2}: a second chunk of type USER named 'x' (the first is {c})"
    assert not (tmp_path / "q.spu").exists()
    for cmd in (["info", str(pkg)], ["bake", str(pkg), "-o", str(tmp_path / "b.npz")]):
        assert _error(capsys, cmd) == (f"skelanim: error: {pkg}: this package holds no asset (no META chunk named "
                                       "'asset'; its chunk types: USER): 'skelanim ls' lists its chunks, "
                                       "'skelanim extract' reads one")


def test_compress_table_columns_line_up_with_their_headings(capsys):
    from skelanim.compress.report import print_reports
    row = {"clip": "Survey", "keys_kept": 17, "frames": 83, "bytes": 3080, "ratio": 26.95, "max_cm": 1.5,
           "mean_cm": 0.1, "p99_cm": 1.0, "acl_max_cm": 1.4, "threshold_deg": 0.5, "mean_bits": 9.9, "packing": "x"}
    print_reports([row])
    head, line = capsys.readouterr().out.splitlines()
    for title, value in (("keys", "17/83"), ("bytes", "3080"), ("ratio", "26.95")):
        assert head.index(title) + len(title) == line.index(value) + len(value), (title, head, line)


def test_render_beside_says_the_size_of_the_image_it_wrote(capsys, tmp_path):
    from conftest import gl_context
    gl_context()
    from PIL import Image
    out = tmp_path / "side.png"
    assert main(["render", "--clip", "walk", "--beside", "builtin", "--size", "64x48", "-o", str(out)]) == 0
    assert Image.open(out).size == (128, 48)                        # the file's own size: two 64x48 views
    assert f"wrote {out}: 1 frame 128x48 in " in capsys.readouterr().err


def test_resampling_that_would_not_fit_is_refused_before_allocating(tmp_path, capsys, monkeypatch):
    """--fps on import is checked against the memory limit before the grid is built: a BVH and a
    glTF (own resampling paths) at 1e8 fps fail at once, naming the frames and the variable that
    raises the limit (convert has no --max-memory flag); a sane rate under a small limit passes."""
    from conftest import asset
    monkeypatch.setenv("SKELANIM_MAX_MEMORY", "200M")
    for src in (asset("bvh/pybvh_bvh_test1.bvh"), asset("gltf/Fox.glb")):
        line = _error(capsys, ["convert", str(src), "-o", str(tmp_path / "x.spu"), "--fps", "1e8"])
        assert "at 1e+08 fps" in line and "frames) would need about" in line and "$SKELANIM_MAX_MEMORY=SIZE" in line, line
        assert "--max-memory" not in line and not (tmp_path / "x.spu").exists()
    assert main(["-q", "convert", str(asset("bvh/pybvh_bvh_test1.bvh")), "-o", str(tmp_path / "ok.spu"), "--fps", "60"]) == 0
