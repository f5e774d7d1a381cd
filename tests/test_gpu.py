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


def _crowds(asset, n, seed, n_clips):
    """The same random crowd (clips, times and speeds) on the CPU and on the GPU."""
    rng = np.random.default_rng(seed)
    kw = dict(clip=rng.integers(0, n_clips, n), time=rng.uniform(0, 2, n), speed=rng.uniform(0.5, 1.5, n))
    return Crowd(asset.skeleton, asset.clips, n, **kw), Crowd(asset.skeleton, asset.clips, n, backend="gpu", **kw)


def test_crowd_backend_gpu_equals_cpu(ctx, builtin):
    n = 64
    cpu, gpu = _crowds(builtin, n, 3, 4)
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
    cpu, gpu = _crowds(a, n, 7, 3)
    for k in range(5):
        if k == 1:
            for c in (cpu, gpu):
                c.crossfade_to(np.arange(n) % 2 == 0, duration=0.3, frozen=False)
        fc, fg = cpu.update(0.07), gpu.update(0.07)
        assert np.abs(fc.world - fg.world).max() < 1e-4 * a.skeleton.height()


from test_fidelity_runtime import morph_asset, ref_weights  # noqa: E402,F401  (shared fixture)


def test_gpu_bake_with_morphs_equals_cpu(ctx, morph_asset):
    a = morph_asset
    diag = a.merged_skin()[0].bbox_diagonal()
    for name in ("walk", "run", "idle"):
        c = a.clip(name)
        t = np.concatenate([np.random.default_rng(2).uniform(0, c.duration, 20), c.frame_times()[:8], [c.duration]])
        cpu, gpu = bake(a, clip=name, times=t), bake(a, clip=name, times=t, backend="gpu")
        assert np.abs(cpu["morph_weights"] - gpu["morph_weights"]).max() < 1e-5
        assert np.abs(cpu["skinned"] - gpu["skinned"]).max() < 1e-4 * diag
        assert np.abs(cpu["world"] - gpu["world"]).max() < 1e-4 * a.skeleton.height()


def test_gpu_crowd_morph_weights_cross_fade_equals_cpu(ctx, morph_asset):
    a = morph_asset
    n = 30
    rng = np.random.default_rng(5)
    kw = dict(clip=rng.integers(0, 3, n), time=rng.uniform(0, 1, n), morph_defaults=a.morph_defaults())
    cpu = Crowd(a.skeleton, a.clips, n, **kw)
    gpu = Crowd(a.skeleton, a.clips, n, backend="gpu", **kw)
    for k in range(4):
        if k == 1:
            for c in (cpu, gpu):
                c.crossfade_to(np.arange(n) % 3 == 0, duration=0.4, frozen=True)
                c.crossfade_to(np.arange(n) % 3 == 1, duration=0.4, frozen=False)
        fc, fg = cpu.update(0.06), gpu.update(0.06)
        assert fc.morph_weights is not None and fc.morph_weights.shape == (n, 6)
        np.testing.assert_allclose(fc.morph_weights, fg.morph_weights, atol=1e-5)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_render_vertex_shaders_apply_morphs(ctx, morph_asset, method):
    """The renderer's LBS / DQS vertex shaders, read back with transform feedback, against the CPU
    morph + skinning of the whole drawn mesh (every mesh, as the renderer draws it)."""
    import moderngl
    from skelanim.render.renderer import SKIN_VS, DQS_VS
    from skelanim.runtime import pose_to_world, skinning_matrices, skin_lbs, skin_dqs
    from skelanim.runtime.morph import apply_morphs, asset_layout
    from skelanim.runtime.skinning import dual_quaternions
    a = morph_asset
    mesh, skin = a.merged_skin(first_only=False)
    lay = asset_layout(a, first_only=False)
    c = a.clip("walk")
    t = [c.duration * 0.43]
    mats = skinning_matrices(a.skeleton, pose_to_world(a.skeleton, c.sample(t)))
    w = c.sample_morph_weights(t, loop=False)
    prog = ctx.program(vertex_shader=SKIN_VS if method == "lbs" else DQS_VS, varyings=["v_pos", "v_nrm"])
    vbo = [ctx.buffer(mesh.positions.tobytes()), ctx.buffer(mesh.normals.tobytes()),
           ctx.buffer(skin.joints.astype(np.int32).tobytes()), ctx.buffer(skin.weights.tobytes())]
    vao = ctx.vertex_array(prog, [(vbo[0], "3f", "in_pos"), (vbo[1], "3f", "in_nrm"), (vbo[2], "4i", "in_joints"),
                                  (vbo[3], "4f", "in_weights")])
    if method == "lbs":
        ctx.buffer(np.ascontiguousarray(mats[0].transpose(0, 2, 1)).tobytes()).bind_to_storage_buffer(0)
    else:
        ctx.buffer(dual_quaternions(mats[0]).astype(np.float32).tobytes()).bind_to_storage_buffer(2)
    v4 = lambda x: np.concatenate([x, np.zeros((len(x), 1), np.float32)], 1).astype(np.float32).tobytes()
    bufs = [ctx.buffer(w[0].astype(np.float32).tobytes()), ctx.buffer(v4(lay.deltas)), ctx.buffer(v4(lay.normal_deltas)),
            ctx.buffer(lay.vinfo.tobytes())]
    for k, b in enumerate(bufs):
        b.bind_to_storage_buffer(3 + k)
    prog["num_weights"].value = lay.num_weights
    prog["view_proj"].write(np.eye(4, dtype=np.float32).tobytes())
    out = ctx.buffer(reserve=mesh.num_vertices * 24)
    ctx.simple_framebuffer((4, 4)).use()         # Mesa drops draws, transform feedback too, without one
    vao.transform(out, mode=moderngl.POINTS, vertices=mesh.num_vertices)
    gpu = np.frombuffer(out.read(), np.float32).reshape(-1, 6)
    pos, nrm = apply_morphs(mesh.positions, mesh.normals, lay, w)
    fn = skin_lbs if method == "lbs" else skin_dqs
    cpu_p, cpu_n = fn(mats, pos, skin.joints, skin.weights, nrm)
    assert np.abs(gpu[:, :3] - cpu_p[0]).max() < 1e-4 * mesh.bbox_diagonal()
    gn = gpu[:, 3:] / np.linalg.norm(gpu[:, 3:], axis=1, keepdims=True)
    cn = cpu_n[0] / np.linalg.norm(cpu_n[0], axis=1, keepdims=True)
    assert np.abs(gn - cn).max() < 1e-3
    plain = fn(mats, mesh.positions, skin.joints, skin.weights)[0]
    assert np.abs(plain - cpu_p[0]).max() > 1e-3 * mesh.bbox_diagonal()     # the morphs do move it


def test_gpu_layer_stack_equals_cpu(ctx, builtin):
    """User layers on the GPU (layers.comp): an additive sway at weight 0.5 on a third of the crowd, a
    masked upper-body override on another third, a walk/run blend space, a cross-fade, and a base
    faded to 0.04 (under the rest-pose threshold) on a few; poses and world matrices as the CPU's."""
    from skelanim.builtin import lean_clip
    from skelanim.playback import BlendSpace
    from skelanim.runtime import masks
    from skelanim.runtime.additive import make_additive
    sk = builtin.skeleton
    clips = list(builtin.clips) + [make_additive(lean_clip(sk), name="lean")]
    n = 60
    rng = np.random.default_rng(11)
    kw = dict(clip=rng.integers(0, 4, n), time=rng.uniform(0, 2, n), speed=rng.uniform(0.5, 1.5, n))
    crowds = [Crowd(sk, clips, n, **kw), Crowd(sk, clips, n, backend="gpu", **kw)]
    upper = masks.subtree(sk, "spine1")
    speed = rng.uniform(0, 1, 10)
    for c in crowds:
        c.add_layer("lean", which=np.arange(n) % 3 == 0, mode="additive", weight=0.5, time=0.3)
        c.add_layer("punch", which=np.arange(n) % 3 == 1, mask=upper, weight=1.0, fade_in=0.2)
        c.add_blend_space(BlendSpace(["walk", "run"], [0.0, 1.0]), speed, which=np.arange(10))
        c.set_weight(0, 0.04, which=np.arange(50, 55))
    for k in range(5):
        if k == 2:
            for c in crowds:
                c.crossfade_to(np.arange(n) % 4 == 0, duration=0.3, frozen=False)
        fc, fg = (c.update(0.07) for c in crowds)
        np.testing.assert_allclose(fg.pose.translations, fc.pose.translations, atol=1e-5)
        assert np.abs(fc.world - fg.world).max() < 1e-5
        assert np.abs(fc.skinning - fg.skinning).max() < 1e-5


def test_gpu_layer_stack_morph_weights_equal_cpu(ctx, morph_asset):
    from skelanim.runtime import masks
    a = morph_asset
    n = 20
    kw = dict(clip=np.arange(n) % 3, time=np.linspace(0, 1, n), morph_defaults=a.morph_defaults())
    crowds = [Crowd(a.skeleton, a.clips, n, **kw), Crowd(a.skeleton, a.clips, n, backend="gpu", **kw)]
    for c in crowds:
        c.add_layer("run", which=np.arange(n) % 2 == 0, mask=masks.subtree(a.skeleton, "spine1"), weight=0.7)
    for _ in range(3):
        fc, fg = (c.update(0.05) for c in crowds)
        np.testing.assert_allclose(fg.morph_weights, fc.morph_weights, atol=1e-6)
        assert np.abs(fc.world - fg.world).max() < 1e-5


def test_gpu_reweighted_base_without_user_layers_equals_cpu(ctx, builtin):
    """No user layers, but base weights under 1 (under the rest threshold too): the two-clip shaders
    would drop the weight, so such crowds take the layer-stack shader."""
    n = 12
    kw = dict(clip=np.arange(n) % 4, time=np.linspace(0, 1, n))
    crowds = [Crowd(builtin.skeleton, builtin.clips, n, **kw), Crowd(builtin.skeleton, builtin.clips, n, backend="gpu", **kw)]
    for c in crowds:
        c.set_weight(0, 0.04, which=np.arange(4))
        c.set_weight(0, 0.6, which=np.arange(4, 8), duration=0.2)
    for _ in range(3):
        fc, fg = (c.update(0.05) for c in crowds)
        assert np.abs(fc.world - fg.world).max() < 1e-5
