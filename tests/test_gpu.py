import numpy as np
import pytest

from conftest import gl_context, asset
from skelanim import Crowd
from skelanim.bake import bake
from skelanim.io import load


@pytest.fixture(scope="module")
def ctx():
    return gl_context()


@pytest.mark.parametrize("src", ["builtin", "gltf/Fox.glb", "gltf/CesiumMan.gltf"])
def test_gpu_bake_matches_cpu(ctx, src):
    a = load(None if src == "builtin" else asset(src))
    h = a.skeleton.height()
    for c in a.clips[:3]:
        cpu = bake(a, clip=c.name, backend="cpu")
        gpu = bake(a, clip=c.name, backend="gpu")
        assert np.abs(cpu["world"] - gpu["world"]).max() < 1e-5 * max(h, 1)
        if "skinned" in cpu:
            diag = a.merged_skin()[0].bbox_diagonal()
            assert np.abs(cpu["skinned"] - gpu["skinned"]).max() < 1e-4 * diag


def test_gpu_crowd_of_1000_mixed_clips_and_blends(ctx, builtin):
    from skelanim.gpu import GpuAnimator
    n = 1000
    rng = np.random.default_rng(0)
    crowd = Crowd(builtin.skeleton, builtin.clips, n, clip=rng.integers(0, 4, n), time=rng.uniform(0, 2, n),
                  speed=rng.uniform(0.5, 1.5, n))
    crowd.update(0.1)
    crowd.crossfade_to(rng.random(n) < 0.5, duration=rng.uniform(0.3, 1.0), frozen=True)
    crowd.crossfade_to(rng.random(n) < 0.2, duration=0.8, frozen=False)
    for _ in range(3):
        crowd.update(0.07)
    assert crowd.fading.any() and not crowd.fading.all()
    g = GpuAnimator(builtin).crowd(crowd, orient=True, skin=True)
    gw, gs, gb, gv = g.read_world().copy(), g.read_skinning().copy(), g.read_bones().copy(), g.read_skinned().copy()
    f = crowd.evaluate(orient=True)
    h = builtin.skeleton.height()
    assert np.abs(gw - f.world).max() < 1e-5 * h
    assert np.abs(gs - f.skinning).max() < 1e-5 * h
    assert np.abs(gb - f.bones).max() < 1e-5 * h
    from skelanim.runtime import skin_lbs
    mesh, skin = builtin.meshes[0], builtin.skins[0]
    cpu_v = skin_lbs(f.skinning[:50], mesh.positions, skin.joints, skin.weights)
    assert np.abs(gv[:50] - cpu_v).max() < 1e-4 * mesh.bbox_diagonal()


def test_gpu_backend_error_is_clear(monkeypatch):
    import skelanim.gpu.context as c
    from skelanim.errors import BackendError
    monkeypatch.setattr(c, "_ctx", None)
    import moderngl
    def boom(**kw):
        raise RuntimeError("no display")
    monkeypatch.setattr(moderngl, "create_context", boom)
    with pytest.raises(BackendError, match="--backend cpu"):
        c.create_context()


def test_gpu_segment_scale_compensation_matches_cpu(ctx):
    a = load(asset("fbx/maya_game_sausage_7500_binary_combined.fbx"))
    assert a.skeleton.compensates_scale
    c = a.clip("deform")
    cpu, gpu = bake(a, clip=c.name), bake(a, clip=c.name, backend="gpu")
    assert np.abs(cpu["world"] - gpu["world"]).max() < 1e-5 * a.skeleton.height()


def test_crowd_backend_gpu_equals_cpu(ctx, builtin):
    n = 64
    rng = np.random.default_rng(3)
    kw = dict(clip=rng.integers(0, 4, n), time=rng.uniform(0, 2, n), speed=rng.uniform(0.5, 1.5, n))
    cpu = Crowd(builtin.skeleton, builtin.clips, n, **kw)
    gpu = Crowd(builtin.skeleton, builtin.clips, n, backend="gpu", **kw)
    for k in range(6):
        if k == 1:
            for c in (cpu, gpu):
                c.crossfade_to(np.arange(n) % 3 == 0, duration=0.25)
        fc, fg = cpu.update(0.05, orient=True), gpu.update(0.05, orient=True)
        assert np.abs(fc.world - fg.world).max() < 1e-5
        assert np.abs(fc.bones - fg.bones).max() < 1e-5
        np.testing.assert_allclose(fc.pose.translations, fg.pose.translations, atol=1e-5)
        assert (cpu.fading == gpu.fading).all()


def _retimed(clip, seed, name):
    """The clip's keys at irregular times with steps (duplicate times) inside and at the end."""
    from skelanim.clip import Clip
    F = clip.num_frames
    gaps = np.random.default_rng(seed).uniform(0.005, 0.12, F - 1)
    gaps[[2, F // 2, F - 2]] = 0.0
    return Clip(name, clip.fps, clip.translations, clip.rotations, clip.scales,
                times=np.concatenate([[0.0], np.cumsum(gaps)]))


def _nonuniform_asset(builtin):
    from skelanim.asset import Asset
    clips = [_retimed(builtin.clips[0], 1, "nu_a"), builtin.clips[1], _retimed(builtin.clips[2], 2, "nu_b")]
    return Asset(builtin.skeleton, clips, builtin.meshes, builtin.skins, source="builtin-retimed")


@pytest.mark.parametrize("loop", [False, True])
def test_gpu_key_search_equals_cpu_on_stepped_non_uniform_clips(ctx, builtin, loop):
    a = _nonuniform_asset(builtin)
    h = a.skeleton.height()
    for c in (a.clips[0], a.clips[2]):
        k = c.frame_times()
        t = np.concatenate([np.random.default_rng(4).uniform(-0.3, 2.2 * c.duration, 200), k,
                            (k[1:] + k[:-1]) / 2, [0.0, c.duration]])
        cpu = bake(a, clip=c.name, times=t, loop=loop)
        gpu = bake(a, clip=c.name, times=t, loop=loop, backend="gpu")
        assert np.abs(cpu["world"] - gpu["world"]).max() < 1e-4 * h
        assert np.abs(cpu["skinned"] - gpu["skinned"]).max() < 1e-4 * a.meshes[0].bbox_diagonal()


def test_gpu_crowd_with_non_uniform_clips_equals_cpu(ctx, builtin):
    a = _nonuniform_asset(builtin)
    n = 60
    rng = np.random.default_rng(7)
    kw = dict(clip=rng.integers(0, 3, n), time=rng.uniform(0, 2, n), speed=rng.uniform(0.5, 1.5, n))
    cpu = Crowd(a.skeleton, a.clips, n, **kw)
    gpu = Crowd(a.skeleton, a.clips, n, backend="gpu", **kw)
    for k in range(5):
        if k == 1:
            for c in (cpu, gpu):
                c.crossfade_to(np.arange(n) % 2 == 0, duration=0.3, frozen=False)
        fc, fg = cpu.update(0.07), gpu.update(0.07)
        assert np.abs(fc.world - fg.world).max() < 1e-4 * a.skeleton.height()
