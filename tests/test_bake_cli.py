"""The bake contract, checked by ../shared/tools/check-bake, and the bake options."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import ASSETS, asset
from skelanim.cli import main

CHECK = ASSETS.parent / "tools" / "check-bake"


def _check(path):
    if not CHECK.exists():
        pytest.skip(f"{CHECK} not found")
    r = subprocess.run([sys.executable, str(CHECK), str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("src", ["builtin", "gltf/CesiumMan.gltf", "gltf/RobotExpressive_raylib.glb",
                                 "fbx/maya_kenney_character_7700_binary.fbx", "bvh/pybvh_bvh_test1.bvh"])
def test_bake_follows_contract(tmp_path, src):
    inp = src if src == "builtin" else str(asset(src))
    out = tmp_path / "b.npz"
    assert main(["bake", inp, "-o", str(out)]) == 0
    _check(out)
    d = np.load(out)
    assert str(d["source"]).endswith(src.split("/")[-1])
    if "bvh" not in src:
        assert "skinned" in d.files


def test_bake_options(tmp_path, builtin):
    out = tmp_path / "b.npz"
    assert main(["bake", "--clip", "run", "--fps", "60", "--duration", "0.5", "-o", str(out)]) == 0
    d = np.load(out)
    np.testing.assert_allclose(d["times"], np.arange(31) / 60)
    assert str(d["clip"]) == "run"
    assert main(["bake", "--times", "0,0.25,1.5", "-o", str(out)]) == 0
    d = np.load(out)
    np.testing.assert_allclose(d["times"], [0, 0.25, 1.5])
    assert d["world"].shape == (3, builtin.skeleton.num_joints, 4, 4)
    # defaults: first clip, its whole length, its own frame rate
    assert main(["bake", "-o", str(out)]) == 0
    d = np.load(out)
    assert str(d["clip"]) == "idle" and len(d["times"]) == builtin.clips[0].num_frames
    for bad in (["--fps", "0"], ["--fps", "nan"], ["--duration", "-1"], ["--clip", "nope"]):
        assert main(["bake", *bad, "-o", str(tmp_path / "x.npz")]) == 2
    assert main(["bake", "-o", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.npz").exists()


def test_bake_same_from_package_and_compressed_package(tmp_path):
    src = asset("gltf/Fox.glb")
    assert main(["convert", str(src), "-o", str(tmp_path / "f.spu")]) == 0
    assert main(["bake", str(src), "--clip", "Walk", "-o", str(tmp_path / "a.npz")]) == 0
    assert main(["bake", str(tmp_path / "f.spu"), "--clip", "Walk", "-o", str(tmp_path / "b.npz")]) == 0
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert np.array_equal(a["world"], b["world"]) and np.array_equal(a["skinned"], b["skinned"])
    assert main(["convert", str(src), "--max-error", "0.01", "-o", str(tmp_path / "z.spu")]) == 0
    assert main(["bake", str(tmp_path / "z.spu"), "--clip", "Walk", "-o", str(tmp_path / "c.npz")]) == 0
    _check(tmp_path / "c.npz")
    c = np.load(tmp_path / "c.npz")
    # 0.01 cm budget on a glTF (metres): joint positions within 1e-4 m
    assert np.abs(c["world"][..., :3, 3] - a["world"][..., :3, 3]).max() < 1e-4


def test_bake_times_past_the_end_hold_the_last_pose_and_say_so(tmp_path, capsys, builtin):
    out = tmp_path / "b.npz"
    walk = builtin.clip("walk")
    assert walk.duration == pytest.approx(1.0)              # the numbers below are about this clip
    assert main(["bake", "--clip", "walk", "--times", "0,0.5,1,1.5,7", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert warn == ["skelanim: warning: 2 of 5 times are past the end of clip 'walk' (1.000 s); they hold its "
                    "last pose (--loop repeat or pingpong plays on)"], err
    w = np.load(out)["world"]
    np.testing.assert_array_equal(w[3], w[2])               # held: the pose at the end, as documented
    np.testing.assert_array_equal(w[4], w[2])
    for quiet in (["--times", "0,0.5,1"], ["--times", "0,1.5", "--loop", "repeat"],
                  ["--times", "0,1.5", "--loop", "pingpong"], ["--times", "0,1.5", "-q"]):
        assert main(["bake", "--clip", "walk", *quiet, "-o", str(out)]) == 0
        assert "warning" not in capsys.readouterr().err, quiet
    assert main(["bake", "--clip", "walk", "--duration", "2", "-o", str(out)]) == 0   # a duration past it too
    n = len(np.load(out)["times"])
    assert f"{n - walk.num_frames} of {n} times are past the end of clip 'walk'" in capsys.readouterr().err


def test_bake_times_before_the_start_hold_the_first_pose_and_say_so(tmp_path, capsys):
    """Under --loop once a negative time holds the clip's first pose, as one past the end holds its
    last: said the same way (it was silent); repeat and pingpong wrap it into the clip, unsaid."""
    out = tmp_path / "b.npz"
    assert main(["bake", "--clip", "walk", "--times=-1,-0.25,0,0.75,2", "-o", str(out)]) == 0
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert warn == ["skelanim: warning: 2 of 5 times are before the start of clip 'walk' (0 s); they hold its "
                    "first pose (--loop repeat or pingpong wraps them into the clip)",
                    "skelanim: warning: 1 of 5 times are past the end of clip 'walk' (1.000 s); they hold its "
                    "last pose (--loop repeat or pingpong plays on)"], warn
    w = np.load(out)["world"]
    np.testing.assert_array_equal(w[0], w[2])
    np.testing.assert_array_equal(w[1], w[2])
    assert main(["bake", "--clip", "walk", "--times=-0.25,0.75", "--loop", "repeat", "-o", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err
    w = np.load(out)["world"]
    np.testing.assert_allclose(w[0], w[1], atol=1e-6)        # -0.25 s is 0.75 s into a 1 s loop


def test_a_bake_too_big_for_memory_is_refused_before_it_runs(tmp_path, capsys, monkeypatch):
    out = tmp_path / "b.npz"
    # 1e11 times: refused at once (nothing of that size is made), with the estimate and the way out
    assert main(["bake", "--clip", "walk", "--fps", "1e6", "--duration", "1e5", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skelanim: error: builtin: baking 100,000,000,001 times x 22 joints x 8,404 skinned "
                          "vertices of clip 'walk' would need about "), err
    assert "--max-memory SIZE or $SKELANIM_MAX_MEMORY" in err and "Traceback" not in err
    assert not out.exists()
    # a small bake over an explicit limit, by flag or by environment; none lifts it
    assert main(["bake", "--clip", "walk", "--max-memory", "1M", "-o", str(out)]) == 2
    assert "over the limit of 1 MiB (--max-memory)" in capsys.readouterr().err
    monkeypatch.setenv("SKELANIM_MAX_MEMORY", "1M")
    assert main(["bake", "--clip", "walk", "-o", str(out)]) == 2
    assert "over the limit of 1 MiB ($SKELANIM_MAX_MEMORY)" in capsys.readouterr().err
    assert not out.exists()
    assert main(["bake", "--clip", "walk", "--max-memory", "none", "-o", str(out)]) == 0
    assert main(["bake", "--max-memory", "lots", "-o", str(out)]) == 2
    assert "argument --max-memory: expected a size such as 512M" in capsys.readouterr().err


def test_bake_memory_estimate_is_close_to_the_measured_peak(builtin):
    import tracemalloc
    from skelanim.bake import bake, bake_bytes
    bake(builtin, clip="walk", fps=5)                        # kernels compiled, caches made
    tracemalloc.start()
    try:
        d = bake(builtin, clip="walk", fps=120)
        peak = tracemalloc.get_traced_memory()[1]           # the independent measure: every NumPy buffer
    finally:
        tracemalloc.stop()
    est = bake_bytes(len(d["times"]), builtin.skeleton.num_joints, d["skinned"].shape[1], builtin.num_morphs)
    assert 0.9 * peak <= est <= 1.5 * peak, (est, peak)
