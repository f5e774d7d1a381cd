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
