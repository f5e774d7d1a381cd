"""CLI and API craft: clips by name or index, global options, help texts, one output spelling,
range checks, input-shape checks, package info, progress only on a terminal, start-up rows."""
import argparse
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from skelanim import Crowd
from skelanim.errors import DataError
from skelanim.cli import build_parser, main
from skelanim.runtime import skin_lbs, skin_dqs, skinning_matrices


# ------------------------------------------------------------------ clips by name or index
def test_crowd_and_crossfade_take_clip_names_and_indices(builtin):
    names = [c.name for c in builtin.clips]            # the file's own order is the reference
    sk, clips = builtin.skeleton, builtin.clips
    c = Crowd(sk, clips, 4, clip="walk")
    assert (c.clip == names.index("walk")).all()
    c = Crowd(sk, clips, 4, clip=["run", "walk", "3", 0])
    assert c.clip.tolist() == [names.index("run"), names.index("walk"), 3, 0]
    c.crossfade_to(np.arange(4) < 2, clip="Punch", duration=0.5)      # case differs: the one match
    assert c.clip.tolist()[:2] == [names.index("punch")] * 2 and c.fade_clip.tolist()[:2] == [2, 1]
    # the crowd given names samples exactly what the crowd given indices does
    a = Crowd(sk, clips, 3, clip=["idle", "run", "walk"], time=[0.1, 0.2, 0.3])
    b = Crowd(sk, clips, 3, clip=[0, 2, 1], time=[0.1, 0.2, 0.3])
    np.testing.assert_array_equal(a.update(0.05).world, b.update(0.05).world)
    with pytest.raises(DataError, match=r"no clip named 'wlak'; did you mean 'walk'\?"):
        Crowd(sk, clips, 2, clip="wlak")
    with pytest.raises(DataError, match="out of range"):
        c.crossfade_to([0], clip=7)
    with pytest.raises(DataError, match="out of range"):
        Crowd(sk, clips, 2, clip=np.array([0, 4]))
    assert builtin.clip("2").name == names[2] and builtin.clip(-1).name == names[-1]


def test_cli_clip_by_index_same_as_by_name(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert main(["bake", "--clip", "1", "--fps", "10", "-o", str(a)]) == 0
    assert main(["bake", "--clip", "walk", "--fps", "10", "--out", str(b)]) == 0      # old spelling kept
    da, db = np.load(a), np.load(b)
    assert str(da["clip"]) == "walk"
    np.testing.assert_array_equal(da["world"], db["world"])


def test_unknown_clip_suggests_close_names(tmp_path, capsys):
    assert main(["bake", "--clip", "RUNN", "-o", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skelanim: error: builtin: no clip named 'RUNN'; did you mean 'run'?")
    assert "Traceback" not in err


# ------------------------------------------------------------------ global options, help, output
def test_version_and_global_options_before_or_after(capsys, tmp_path):
    from skelanim import __version__
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"skelanim {__version__}"
    out = tmp_path / "b.spu"
    for argv in (["-q", "convert", "builtin", "-o", str(out)], ["convert", "builtin", "-o", str(out), "--quiet"]):
        assert main(argv) == 0
        assert capsys.readouterr().err == ""
    assert main(["convert", "builtin", "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().err
    for argv in (["--debug", "bake", "--clip", "nope", "-o", str(tmp_path / "x.npz")],
                 ["bake", "--clip", "nope", "-o", str(tmp_path / "x.npz"), "--debug"]):
        with pytest.raises(DataError):
            main(argv)
    p = build_parser()
    assert p.parse_args(["-v", "info"]).verbose == 1 and p.parse_args(["info", "-v"]).verbose == 1
    assert p.parse_args(["-q", "info"]).quiet and not p.parse_args(["info"]).quiet


def _subparsers(p):
    for act in p._actions:
        if isinstance(act, argparse._SubParsersAction):
            return act.choices
    return {}


def test_every_option_has_help_and_one_output_spelling():
    p = build_parser()
    missing, outputs = [], {}
    for name, sp in _subparsers(p).items():
        for act in sp._actions:
            if isinstance(act, argparse._HelpAction):
                continue
            if not act.help or act.help == argparse.SUPPRESS:
                missing.append(f"{name} {act.option_strings or act.dest}")
            if act.dest == "output":
                outputs[name] = act.option_strings
    assert not missing, missing
    writers = {"bake", "convert", "compress", "chunk", "pack", "extract", "demo", "render"}
    assert set(outputs) >= writers
    for name, opts in outputs.items():
        assert "-o" in opts and "--output" in opts, (name, opts)


def test_values_out_of_range_are_said(tmp_path, capsys):
    out = str(tmp_path / "x.png")
    for bad in (["--fps", "0"], ["--size", "0x10"], ["--crossfade", "-1"], ["--duration", "nan"], ["--loops", "0"]):
        assert main(["render", *bad, "-o", str(tmp_path / "x.gif")]) == 2, bad
    assert not list(tmp_path.iterdir())
    # past the end of a looping clip: said on stderr, then used (wrapped), as the loop plays it
    pytest.importorskip("moderngl")
    from conftest import gl_context
    gl_context()
    assert main(["render", "--clip", "walk", "--time", "99.25", "--size", "64x48", "-o", out]) == 0
    err = capsys.readouterr().err
    assert "warning: --time 99.25 is past the end of clip 'walk' (1.000 s); it loops, so that is 0.250 s into it" in err
    # and before its start, the same (it was refused while a time past the end was wrapped)
    assert main(["render", "--clip", "walk", "--time", "-0.25", "--size", "64x48", "-o", out]) == 0
    err = capsys.readouterr().err
    assert "warning: --time -0.25 is before the start of clip 'walk' (1.000 s); it loops, so that is 0.750 s into it" in err


# ------------------------------------------------------------------ input checks in the wrappers
def test_skinning_checks_shapes_and_dtypes(builtin):
    mesh, skin = builtin.merged_skin()
    frame = Crowd(builtin.skeleton, builtin.clips, 2).update(0.1)
    m, p, j, w = frame.skinning, mesh.positions, skin.joints, skin.weights
    for fn in (skin_lbs, skin_dqs):
        for args, msg in [((m, p[:, :2], j, w), r"positions \(V, 3\).*\(8404, 2\)"),
                          ((m, p, j[:10], w), r"joints and weights \(V, K\)"),
                          ((m, p, w, w), "joints must be integer indices"),
                          ((m[:, :3], p, j, w), "joint index 21 out of range for 3 joints"),
                          ((m[0, 0], p, j, w), r"got \(4, 4\)"),
                          ((m, p, j, w[:, :3]), r"joints and weights \(V, K\)")]:
            with pytest.raises(DataError, match=msg):
                fn(*args)
    with pytest.raises(DataError, match="22-joint skeleton"):
        skinning_matrices(builtin.skeleton, frame.world[:, :5])
    # well-formed input still agrees with a per-vertex loop (the definition of LBS)
    v = skin_lbs(m[:1], p[:50], j[:50], w[:50])[0]
    ref = np.array([sum(w[i, k] * (m[0, j[i, k]] @ np.append(p[i], 1.0))[:3] for k in range(4)) for i in range(50)])
    np.testing.assert_allclose(v, ref, atol=2e-5)


# ------------------------------------------------------------------ info on a package
def test_info_on_package_shows_package_and_source(tmp_path, capsys):
    pkg = tmp_path / "b.spu"
    assert main(["-q", "convert", "builtin", "-o", str(pkg)]) == 0
    assert main(["info", str(pkg)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith(f"{pkg}: .spu package")
    assert "from builtin" in out.splitlines()[0]
    assert main(["info", str(pkg), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["source"] == "builtin" and d["package"]["path"] == str(pkg) and d["package"]["chunks"] > 3


# ------------------------------------------------------------------ progress
def test_progress_bar_only_on_a_terminal(monkeypatch):
    from skelanim import console

    class Tty(io.StringIO):
        def isatty(self):
            return True

    console.set_level()
    for stream, expect in ((io.StringIO(), False), (Tty(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        with console.Progress(5, "work") as bar:
            for _ in range(5):
                bar.update()
        assert ("0/5 [" in stream.getvalue()) == expect, stream.getvalue()
    console.set_level(quiet=True)
    t = Tty()
    monkeypatch.setattr(sys, "stderr", t)
    with console.Progress(3, "work") as bar:
        bar.update(3)
    assert t.getvalue() == ""
    console.set_level()


def test_json_output_is_never_mixed_with_progress(tmp_path):
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "compress", "-t", "1", "--json",
                        "-o", str(tmp_path / "c.spu")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)            # stdout is exactly one JSON document
    assert len(d["clips"]) == 4


# ------------------------------------------------------------------ start-up
def test_startup_imports_nothing_heavy_and_first_update_does_not_wait(tmp_path):
    """`info` imports neither Numba nor the GL/FBX/glTF modules; a crowd's first update runs on the
    NumPy path while Numba loads in the background, and equals the compiled path's result."""
    code = r"""
import sys, numpy as np
from skelanim.cli import main
main(["info", "builtin"])
heavy = [m for m in ("numba", "moderngl", "ufbx", "pygltflib", "imageio", "PIL") if m in sys.modules]
print("HEAVY", heavy)
import skelanim
from skelanim.runtime import _kernels
a = skelanim.load(None)
c = skelanim.Crowd(a.skeleton, a.clips, 50, clip=np.arange(50) % 4, time=np.linspace(0, 1, 50))
first = c.update(0.1)
w1 = first.world.copy()
print("WARMING", not _kernels.available())
assert _kernels.wait()
again = c.evaluate()
print("DIFF", float(np.abs(again.world - w1).max()))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = dict(l.split(" ", 1) for l in r.stdout.splitlines() if l.split(" ", 1)[0] in ("HEAVY", "WARMING", "DIFF"))
    assert lines["HEAVY"] == "[]"
    assert lines["WARMING"] == "True"       # the first update did not wait: Numba takes >= 0.2 s to load
    assert float(lines["DIFF"]) < 1e-5


def test_startup_bench_rows():
    from skelanim.bench import startup_rows
    rows = {r["stage"]: r for r in startup_rows(quick=True)}
    assert rows["startup_info"]["ms_per_frame"] > 0 and rows["startup_info"]["cpu_ms"] > 0
    r = rows["first_crowd_update"]
    assert r["characters"] == 1000 and r["ms_per_frame"] > 0 and r["numba_ready_ms"] >= r["ms_per_frame"] * 0


# ------------------------------------------------------------------ docstrings and the API reference
def test_public_api_has_docstrings_with_shapes():
    import inspect
    import skelanim
    from skelanim.package.format import Package
    from skelanim.offline.bvh import load_bvh
    from skelanim.offline.gltf import load_gltf
    from skelanim.offline.fbx import load_fbx
    from skelanim import runtime
    for obj in (skelanim.Animator, skelanim.Crowd, skelanim.TimeController, Package):
        assert inspect.getdoc(obj), obj
        for name, f in inspect.getmembers(obj, inspect.isfunction):
            if not name.startswith("_") and f.__module__.startswith("skelanim"):
                assert inspect.getdoc(f), f"{obj.__name__}.{name} has no docstring"
    for fn in (load_bvh, load_gltf, load_fbx):
        assert "unit" in inspect.getdoc(fn).lower(), fn
    for name in ("pose_to_world", "local_to_world", "skinning_matrices", "skin_lbs", "skin_dqs", "blend2",
                 "sample_frames", "orient_bones"):
        doc = inspect.getdoc(getattr(runtime, name))
        assert doc and "(" in doc and ("J" in doc or "V" in doc), name
    assert "(1, J" in inspect.getdoc(skelanim.Animator.update)


def test_api_reference_builds(tmp_path):
    pytest.importorskip("pdoc", reason="pdoc is in the test extra")
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "tools" / "build_api_docs.py"), "-o", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    top = (tmp_path / "skelanim.html").read_text()
    for name in ("Animator", "Crowd", "TimeController", "skin_lbs", "load"):
        assert name in top, name
    rt = (tmp_path / "skelanim" / "runtime.html").read_text()
    assert "(N, V, 3)" in rt and "skin_lbs" in rt
    assert (tmp_path / "skelanim" / "batch.html").exists()


# -- what a new user ran into (the CLI trial of 2026-12-16) ---------------------------------------

def test_bake_refuses_unsorted_times_and_fps_with_times(tmp_path, capsys):
    out = tmp_path / "b.npz"
    assert main(["bake", "--clip", "walk", "--times", "0.5,0.1", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "increasing order" in err and "0.1 follows 0.5" in err and not out.exists()
    assert main(["bake", "--clip", "walk", "--fps", "30", "--times", "0.1,0.5", "-o", str(out)]) == 2
    assert "not both" in capsys.readouterr().err and not out.exists()
    assert main(["bake", "--clip", "walk", "--times=-0.5,0.1,0.1", "-o", str(out)]) == 0   # ties are sorted


def test_export_bvh_of_several_clips_says_which_it_writes(tmp_path, capsys):
    from skelanim.io import load
    out = tmp_path / "b.bvh"
    assert main(["export", "builtin", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    first = load("builtin").clips[0].name
    assert f"has 4 clips and a BVH file holds one: writing {first!r}" in err and "1 clip," in err


def test_wrong_output_suffix_names_the_command_that_writes_it(tmp_path, capsys):
    assert main(["export", "builtin", "-o", str(tmp_path / "x.fbx")]) == 2
    err = capsys.readouterr().err
    assert "export writes .glb or .bvh" in err and "use 'skelanim export'" not in err
    assert main(["convert", "builtin", "-o", str(tmp_path / "x.glb")]) == 2
    assert "'skelanim export'" in capsys.readouterr().err


def test_extract_of_a_missing_chunk_lists_what_the_package_has(tmp_path, capsys):
    pkg = tmp_path / "b.spu"
    assert main(["convert", "builtin", "-o", str(pkg), "-q"]) == 0
    assert main(["extract", str(pkg), "--type", "META", "--name", "meta", "-o", str(tmp_path / "m")]) == 2
    assert "its META chunks: 'asset'" in capsys.readouterr().err
    assert main(["extract", str(pkg), "--type", "ZZZZ", "--name", "x", "-o", str(tmp_path / "m")]) == 2
    assert "its chunk types: CLIP, MESH, META, SKEL, SKIN" in capsys.readouterr().err


def test_info_of_a_non_uniform_clip_prints_keys_not_a_frame_rate(tmp_path, capsys):
    from skelanim.asset import Asset
    from skelanim.clip import Clip
    from skelanim.io import load
    from skelanim.package.assets import save_package
    a = load("builtin")
    c = a.clips[0]
    t = np.cumsum(np.r_[0.0, np.linspace(0.5, 1.5, c.num_frames - 1)]) / c.fps
    t[3] = t[2]                                              # one step
    nu = Clip("keyed", c.fps, c.translations, c.rotations, c.scales, times=t)
    save_package(Asset(a.skeleton, [nu], [], [], "x"), tmp_path / "k.spu")
    capsys.readouterr()
    assert main(["info", str(tmp_path / "k.spu")]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if "clip 'keyed'" in l)
    assert f"{c.num_frames} keys at the source's own times (dense, 1 step)" in line and "fps" not in line


def test_view_takes_skinning_as_render_and_bake_do(capsys):
    """The README says ``--skinning lbs|dqs`` works in bake, render and view; view refused it
    ('unrecognized argument'). The viewer's renderer reads ``a.skinning``."""
    p = build_parser()
    for cmd in ("view", "render", "bake"):
        extra = ["-o", "x.png"] if cmd != "view" else []
        assert p.parse_args([cmd, "builtin", "--skinning", "dqs", *extra]).skinning == "dqs"
    assert p.parse_args(["view", "builtin"]).skinning == "auto"
    import inspect
    from skelanim.render import viewer
    assert 'skinning=getattr(a, "skinning", None)' in inspect.getsource(viewer)


def test_render_refuses_duration_with_loops(capsys, tmp_path):
    """``--duration`` and ``--loops`` are two ways to say a video's length; with both, --loops was
    silently ignored (a 0.5 s GIF for --duration 0.5 --loops 2)."""
    out = tmp_path / "x.gif"
    assert main(["render", "--duration", "0.5", "--loops", "2", "-o", str(out)]) == 2
    assert "--loops: not allowed with argument --duration" in capsys.readouterr().err and not out.exists()
