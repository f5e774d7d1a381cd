import numpy as np
import pytest

from conftest import gl_context, asset, vertex_feedback
from skelanim.cli import main
from skelanim.io import load
from skelanim.runtime import skin_lbs, skin_dqs, skinning_matrices, pose_to_world


@pytest.fixture(scope="module")
def ctx():
    return gl_context()


def _img(p):
    from PIL import Image
    return np.asarray(Image.open(p).convert("RGB")).astype(int)


def test_rendered_frame_shows_character_and_walk_moves(ctx, tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["render", "--clip", "walk", "--time", "0.1", "--skin", "-o", str(a)]) == 0
    assert main(["render", "--clip", "walk", "--time", "0.6", "--skin", "-o", str(b)]) == 0
    ia, ib = _img(a)[19:], _img(b)[19:]                 # below the caption band
    bg = np.median(np.concatenate([ia[-3:, :3], ia[-3:, -3:]]).reshape(-1, 3), 0)   # the image's own corners
    body = np.abs(ia - bg).sum(-1) > 60
    # the camera fits the character's skinned bounds with a 1.6x margin (Renderer.frame_bounds), so a
    # humanoid covers clearly more than a few pixels and far less than the whole frame
    assert 0.02 < body.mean() < 0.6
    # between 0.1 s and 0.6 s of walk the legs swing: a visible share of the pixels change
    assert np.abs(ia - ib).sum(-1).astype(bool).mean() > 0.005


def test_demo_writes_video_of_expected_length(ctx, tmp_path):
    out = tmp_path / "demo.mp4"
    assert main(["demo", "-o", str(out), "--size", "320x240", "--fps", "15"]) == 0
    import imageio.v2 as iio
    r = iio.get_reader(str(out))
    n = r.count_frames()
    # the demo is a showcase of fixed length, not derived from the clips: each of its four clips
    # (README: idle -> walk -> run -> punch) plays for 2 s (render.commands.demo), so 8 s at --fps 15
    assert n == 4 * 2 * 15
    assert abs(r.get_meta_data()["duration"] - 8.0) < 0.2
    assert not list(tmp_path.glob(".*tmp*"))


def test_render_gif_gpu_backend_and_file_inputs(ctx, tmp_path):
    import imageio.v2 as iio
    args = ["render", "--clip", "walk", "--then", "run", "--crossfade", "0.3", "--duration", "1", "--fps", "10",
            "--size", "160x120"]
    assert main([*args, "--backend", "gpu", "-o", str(tmp_path / "g.gif")]) == 0
    assert main([*args, "-o", str(tmp_path / "c.gif")]) == 0
    g, c = (np.stack(iio.mimread(str(tmp_path / f)))[..., :3].astype(int) for f in ("g.gif", "c.gif"))
    assert g.shape == c.shape == (10, 120, 160, 3)                # 1 s at 10 fps, --size 160x120
    # the GPU pipeline's poses draw the same pictures as the CPU's (up to GIF palette rounding)
    assert (np.abs(g - c).sum(-1) > 60).mean() < 0.002
    fox = asset("gltf/Fox.glb")
    assert main(["render", str(fox), "--clip", "nope", "-o", str(tmp_path / "x.png")]) == 2
    assert main(["render", "--clip", "nope", "-o", str(tmp_path / "x.png")]) == 2
    assert main(["render", "-o", str(tmp_path / "x.bmp")]) == 2


def _vertex_shader_output(ctx, vs, mesh, skin, ssbo_data, binding):
    """Skinned positions written by a vertex shader, read back with transform feedback."""
    prog = ctx.program(vertex_shader=vs, varyings=["v_pos", "v_nrm"])
    vbo = [ctx.buffer(mesh.positions.tobytes()), ctx.buffer(mesh.normals.tobytes()),
           ctx.buffer(skin.joints.astype(np.int32).tobytes()), ctx.buffer(skin.weights.tobytes())]
    vao = ctx.vertex_array(prog, [(vbo[0], "3f", "in_pos"), (vbo[1], "3f", "in_nrm"), (vbo[2], "4i", "in_joints"),
                                  (vbo[3], "4f", "in_weights")])
    ctx.buffer(np.ascontiguousarray(ssbo_data).tobytes()).bind_to_storage_buffer(binding)
    prog["view_proj"].write(np.eye(4, dtype=np.float32).tobytes())
    return vertex_feedback(ctx, vao, mesh.num_vertices)[:, :3]


@pytest.mark.parametrize("src", ["builtin", "gltf/Fox.glb", "gltf/CesiumMan.gltf"])
def test_gpu_vertex_shader_skinning_matches_cpu(ctx, src):
    """Read the vertex shader's output back with transform feedback."""
    from skelanim.render.renderer import SKIN_VS
    a = load(None if src == "builtin" else asset(src))
    mesh, skin = a.merged_skin()
    c = a.clips[0]
    world = pose_to_world(a.skeleton, c.sample([c.duration * 0.37]))
    mats = skinning_matrices(a.skeleton, world)[0]
    ssbo = np.ascontiguousarray(mats.transpose(0, 2, 1)).astype(np.float32)
    gpu = _vertex_shader_output(ctx, SKIN_VS, mesh, skin, ssbo, 0)
    cpu = skin_lbs(mats[None], mesh.positions, skin.joints, skin.weights)[0]
    assert np.abs(gpu - cpu).max() < 1e-4 * mesh.bbox_diagonal()


def test_lbs_numba_numpy_and_dqs(builtin):
    a = builtin
    mesh, skin = a.meshes[0], a.skins[0]
    world = pose_to_world(a.skeleton, a.clip("run").sample([0.1, 0.3]))
    mats = skinning_matrices(a.skeleton, world)
    p1, n1 = skin_lbs(mats, mesh.positions, skin.joints, skin.weights, mesh.normals)
    p2, n2 = skin_lbs(mats, mesh.positions, skin.joints, skin.weights, mesh.normals, backend="numpy")
    np.testing.assert_allclose(p1, p2, atol=1e-5)
    np.testing.assert_allclose(n1, n2, atol=1e-4)
    # rigid bind pose: identity skinning matrices leave the mesh alone, for LBS and DQS
    eye = np.broadcast_to(np.eye(4, dtype=np.float32), mats.shape[1:])[None]
    np.testing.assert_allclose(skin_lbs(eye, mesh.positions, skin.joints, skin.weights)[0], mesh.positions, atol=1e-6)
    np.testing.assert_allclose(skin_dqs(eye, mesh.positions, skin.joints, skin.weights)[0], mesh.positions, atol=1e-5)
    # DQS and LBS agree where a vertex has a single influence
    d = skin_dqs(mats, mesh.positions, skin.joints, skin.weights)
    single = skin.weights[:, 0] > 0.999
    np.testing.assert_allclose(d[:, single], p1[:, single], atol=1e-4)


def test_dqs_keeps_volume_at_a_twist():
    """A 180° twist collapses LBS (candy wrapper) but not DQS."""
    from skelanim.math import trs_to_mat, quat_from_axis_angle
    ang = np.pi * 0.999
    m = np.stack([np.eye(4), trs_to_mat(np.zeros(3), quat_from_axis_angle([0, 1, 0], ang), np.ones(3))])[None].astype(np.float32)
    p = np.array([[1.0, 0, 0]], np.float32)
    j = np.array([[0, 1, 0, 0]])
    w = np.array([[0.5, 0.5, 0, 0]], np.float32)
    lbs = skin_lbs(m, p, j, w)[0, 0]
    dqs = skin_dqs(m, p, j, w)[0, 0]
    assert np.linalg.norm(lbs) < 0.01 and abs(np.linalg.norm(dqs) - 1) < 1e-3


def test_dqs_vertex_shader_matches_cpu(ctx, builtin):
    from skelanim.render.renderer import DQS_VS
    from skelanim.runtime.skinning import dual_quaternions
    a = builtin
    mesh, skin = a.meshes[0], a.skins[0]
    world = pose_to_world(a.skeleton, a.clip("punch").sample([0.5]))
    mats = skinning_matrices(a.skeleton, world)[0]
    gpu = _vertex_shader_output(ctx, DQS_VS, mesh, skin, dual_quaternions(mats).astype(np.float32), 2)
    cpu = skin_dqs(mats[None], mesh.positions, skin.joints, skin.weights)[0]
    assert np.abs(gpu - cpu).max() < 1e-4 * mesh.bbox_diagonal()


def test_blended_vertex_shader_matches_cpu(ctx, builtin):
    """A "blended" skin (Maya's weight-blended: (1 - b) linear + b dual quaternion per vertex): the
    renderer's vertex shader, read back with transform feedback, against the CPU's skin_mesh (itself
    checked against ufbx's DQ and blended skinning), with b = 0, 1 and values between."""
    from skelanim.asset import Skin
    from skelanim.render.renderer import BLEND_VS
    from skelanim.runtime.skinning import dual_quaternions, skin_mesh
    a = builtin
    mesh, skin = a.meshes[0], a.skins[0]
    b = np.random.default_rng(3).uniform(0, 1, mesh.num_vertices).astype(np.float32)
    b[::5], b[1::5] = 0.0, 1.0
    blended = Skin(skin.mesh, skin.joints, skin.weights, method="blended", dq_weights=b)
    world = pose_to_world(a.skeleton, a.clip("punch").sample([0.5]))
    mats = skinning_matrices(a.skeleton, world)[0]
    prog = ctx.program(vertex_shader=BLEND_VS, varyings=["v_pos", "v_nrm"])
    vbo = [(mesh.positions, "3f", "in_pos"), (mesh.normals, "3f", "in_nrm"), (skin.joints.astype(np.int32), "4i", "in_joints"),
           (skin.weights, "4f", "in_weights"), (b, "f", "in_dqw")]
    vao = ctx.vertex_array(prog, [(ctx.buffer(np.ascontiguousarray(x).tobytes()), f, n) for x, f, n in vbo])
    ctx.buffer(np.ascontiguousarray(mats.transpose(0, 2, 1)).astype(np.float32).tobytes()).bind_to_storage_buffer(0)
    ctx.buffer(dual_quaternions(mats).astype(np.float32).tobytes()).bind_to_storage_buffer(2)
    prog["view_proj"].write(np.eye(4, dtype=np.float32).tobytes())
    gpu = vertex_feedback(ctx, vao, mesh.num_vertices)
    cpu_p, cpu_n = skin_mesh(mats[None], mesh.positions, blended, normals=mesh.normals)
    lin = skin_lbs(mats[None], mesh.positions, skin.joints, skin.weights)[0]
    assert np.abs(cpu_p[0] - lin).max() > 1e-3 * mesh.bbox_diagonal()      # the pose tells the methods apart
    assert np.abs(gpu[:, :3] - cpu_p[0]).max() < 1e-4 * mesh.bbox_diagonal()
    n = gpu[:, 3:] / np.linalg.norm(gpu[:, 3:], axis=1, keepdims=True)
    assert np.abs(n - cpu_n[0]).max() < 1e-3


def test_render_skins_as_the_file_asks(ctx, tmp_path):
    """render's default --skinning auto draws a skin that asks for dual quaternions (ufbx
    skinning_method 2) with the DQ shader: the same picture as --skinning dqs; lbs forces linear."""
    from skelanim.render.renderer import Renderer
    src = asset("features/fbx/maya_dual_quaternion_7500_ascii.fbx")
    a = load(src)
    assert {s.method for s in a.skins} == {"dual_quaternion"}
    assert [p["kind"] for p in Renderer(a, (64, 48), ctx=ctx).parts] == ["dqs"] * len(a.skins)
    assert [p["kind"] for p in Renderer(a, (64, 48), ctx=ctx, skinning="lbs").parts] == ["lbs"] * len(a.skins)
    imgs = {}
    for mode in ("auto", "dqs", "lbs"):
        out = tmp_path / f"{mode}.png"
        args = ["render", str(src), "--time", "2.5", "--skin", "--size", "160x120", "-o", str(out)]
        assert main(args + ([] if mode == "auto" else ["--skinning", mode])) == 0
        imgs[mode] = _img(out)
    assert np.array_equal(imgs["auto"], imgs["dqs"])
    assert (np.abs(imgs["lbs"] - imgs["dqs"]).sum(-1) > 30).mean() > 0.005     # the methods differ here (3 %)
