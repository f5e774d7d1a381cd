"""Renders that look like the asset: floor at the lowest skinned vertex, materials from the file,
bones of used joints only, videos of exactly one cycle."""
import base64
import json
import struct

import numpy as np
import pytest

from conftest import gl_context, asset
from skelanim.asset import Asset, Mesh, Skin
from skelanim.cli import main
from skelanim.clip import Clip
from skelanim.skeleton import Skeleton


@pytest.fixture(scope="module")
def ctx():
    return gl_context()


def _img(p):
    from PIL import Image
    return np.asarray(Image.open(p).convert("RGB")).astype(int)


def _quad_asset(color=None, vertex_colors=None, texture=None, uvs=None, extra_joint=True):
    """A skinned vertical quad (2 x 2 units, facing +Z) on a 3-joint chain; only joint 1 skins it."""
    names = ["root", "hips", "tip"] if extra_joint else ["root", "hips"]
    J = len(names)
    t = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]][:J], np.float32)
    r = np.tile(np.array([0, 0, 0, 1], np.float32), (J, 1))
    sk, _ = Skeleton.build(names, list(range(-1, J - 1)), t, r)
    P = np.array([[-1, 0, 0], [1, 0, 0], [1, 2, 0], [-1, 2, 0]], np.float32)
    tri = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    mesh = Mesh("quad", P, tri, np.tile([0, 0, 1], (4, 1)), uvs, color=color, vertex_colors=vertex_colors,
                texture=texture)
    skin = Skin("quad", np.array([[1, 0, 0, 0]] * 4), np.array([[1, 0, 0, 0]] * 4, np.float32))
    F = 3
    clip = Clip("still", 30.0, np.tile(t, (F, 1, 1)), np.tile(r, (F, 1, 1)), np.ones((F, J, 3), np.float32))
    return Asset(sk, [clip], [mesh], [skin], source="quad")


def _draw(ctx, a, show="skin", all_bones=False):
    from skelanim.render.renderer import Renderer
    from skelanim.runtime import pose_to_world, skinning_matrices, orient_bones
    r = Renderer(a, (96, 96), ctx=ctx, all_bones=all_bones)
    r.camera = None
    world = pose_to_world(a.skeleton, a.clips[0].sample(np.zeros(1)))
    r.frame_bounds(world)
    r.camera.yaw, r.camera.pitch = 0.0, 0.0                     # straight at the quad's front
    r.draw(skinning_matrices(a.skeleton, world)[0], orient_bones(a.skeleton, world)[0], show=show)
    return r, r.read().astype(int)


def test_floor_is_the_lowest_skinned_vertex_over_the_clip(ctx, builtin):
    from skelanim.render.commands import clip_worlds
    from skelanim.render.renderer import Renderer
    from skelanim.runtime import pose_to_world, skinning_matrices, skin_lbs
    c = builtin.clip("walk")
    r = Renderer(builtin, (64, 48), ctx=ctx)
    one = pose_to_world(builtin.skeleton, c.sample(np.array([0.3])))
    r.frame_bounds(one, np.concatenate([one, clip_worlds(builtin, ["walk"])]))
    # reference: every vertex of every skinned mesh, NumPy path, at 200 times over the clip
    t = np.linspace(0, c.duration, 200)
    mats = skinning_matrices(builtin.skeleton, pose_to_world(builtin.skeleton, c.sample(t), backend="numpy"), backend="numpy")
    ref = min(float(skin_lbs(mats, m.positions, s.joints, s.weights, backend="numpy")[..., 1].min())
              for m, s in builtin.skinned_meshes())
    height = float(np.ptp(builtin.meshes[0].positions[:, 1]))
    assert abs(r.floor - ref) < 0.005 * height, (r.floor, ref)
    # the joints alone would put the floor at the ankles: the skin goes lower
    assert r.floor < float(pose_to_world(builtin.skeleton, c.sample(t))[..., 1, 3].min())


def test_materials_colour_vertex_colours_and_texture(ctx):
    tan = np.array([0.78, 0.62, 0.48])
    _, img = _draw(ctx, _quad_asset())
    mid = img[40:56, 40:56].reshape(-1, 3).mean(0)
    assert np.corrcoef(mid, tan * 255)[0, 1] > 0.95 and mid[0] > mid[2] + 30        # the tan default
    _, img = _draw(ctx, _quad_asset(color=[0.1, 0.2, 0.9, 1]))
    mid = img[40:56, 40:56].reshape(-1, 3).mean(0)
    assert mid[2] > 2 * mid[0] and mid[2] > 1.5 * mid[1]                             # blue factor
    vc = np.array([[1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1], [0, 1, 0, 1]], np.float32)   # red bottom, green top
    _, img = _draw(ctx, _quad_asset(vertex_colors=vc))
    col = img[:, 48]
    ys = np.nonzero(np.abs(col - img[0, 0]).sum(-1) > 30)[0]
    run = ys[: np.argmax(np.diff(np.append(ys, 10**6)) > 1) + 1]       # the quad: the first contiguous run
    top, bot = col[run[2]], col[run[-3]]
    assert top[1] > top[0] + 40 and bot[0] > bot[1] + 40, (top, bot)
    tex = np.zeros((8, 8, 4), np.uint8)
    tex[..., 3] = 255
    tex[:, :4, 0] = 255                                          # left half red, right half blue
    tex[:, 4:, 2] = 255
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    _, img = _draw(ctx, _quad_asset(texture=tex, uvs=uv))
    row = img[48]
    fgx = np.nonzero(np.abs(row - img[0, 0]).sum(-1) > 30)[0]
    left, right = row[fgx[: len(fgx) // 3]].mean(0), row[fgx[-len(fgx) // 3:]].mean(0)
    assert left[0] > left[2] + 60 and right[2] > right[0] + 60, (left, right)


def test_package_keeps_materials(tmp_path):
    from skelanim.package.assets import save_package, load_package
    tex = (np.arange(6 * 5 * 4) % 256).astype(np.uint8).reshape(6, 5, 4)
    vc = np.random.default_rng(0).random((4, 4)).astype(np.float32)
    a = _quad_asset(color=[0.25, 0.5, 0.75, 1], vertex_colors=vc, texture=tex,
                    uvs=np.zeros((4, 2), np.float32))
    save_package(a, tmp_path / "q.spu")
    m = load_package(tmp_path / "q.spu").meshes[0]
    np.testing.assert_array_equal(m.texture, tex)
    np.testing.assert_array_equal(m.vertex_colors, vc)
    np.testing.assert_array_equal(m.color, np.float32([0.25, 0.5, 0.75, 1]))


def _glb(path):
    """The JSON and BIN chunks of a GLB, read from the spec's layout (not through the importer)."""
    b = path.read_bytes()
    magic, _, _ = struct.unpack_from("<4sII", b, 0)
    assert magic == b"glTF"
    off, chunks = 12, {}
    while off < len(b):
        n, kind = struct.unpack_from("<I4s", b, off)
        chunks[kind] = b[off + 8: off + 8 + n]
        off += 8 + n
    return json.loads(chunks[b"JSON"]), chunks.get(b"BIN\0")


def test_gltf_material_read_from_the_file():
    from PIL import Image
    import io
    import skelanim
    p = asset("gltf/Fox.glb")
    doc, bin_ = _glb(p)
    mat = doc["materials"][doc["meshes"][0]["primitives"][0]["material"]]
    img = doc["images"][doc["textures"][mat["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"]]
    bv = doc["bufferViews"][img["bufferView"]]
    ref = np.asarray(Image.open(io.BytesIO(bin_[bv.get("byteOffset", 0): bv.get("byteOffset", 0) + bv["byteLength"]]))
                     .convert("RGBA"))
    m = skelanim.load(p).meshes[0]
    assert m.texture.shape == ref.shape
    np.testing.assert_array_equal(m.texture, ref)
    robot = asset("gltf/RobotExpressive_raylib.glb")
    doc, _ = _glb(robot)
    a = skelanim.load(robot)
    factors = {tuple(np.round(np.asarray(mt["pbrMetallicRoughness"]["baseColorFactor"][:3]) ** (1 / 2.2), 4))
               for mt in doc["materials"] if "baseColorFactor" in mt.get("pbrMetallicRoughness", {})}
    got = {tuple(np.round(m.color[:3].astype(float), 4)) for m in a.meshes}
    assert got <= factors and len(got) >= 3


def test_bones_of_unused_joints_hidden_unless_all(ctx):
    a = _quad_asset()
    r, _ = _draw(ctx, a, show="bones")
    assert r.bone_ids.tolist() == [1]                 # root (the scene-root cone) and the tip end hidden
    r, _ = _draw(ctx, a, show="bones", all_bones=True)
    assert r.bone_ids.tolist() == [0, 1, 2]
    p = build_bones_parse()
    assert p.parse_args(["render", "x.glb", "--bones", "all", "-o", "a.png"]).all_bones
    assert not p.parse_args(["render", "--bones", "-o", "a.png"]).all_bones


def build_bones_parse():
    from skelanim.cli import build_parser
    return build_parser()


def test_gif_holds_exactly_one_cycle_at_the_clip_rate(ctx, tmp_path):
    from PIL import Image
    out = tmp_path / "w.gif"
    assert main(["-q", "render", "--clip", "walk", "--size", "96x72", "--skin", "-o", str(out)]) == 0
    im = Image.open(out)
    n, total = 0, 0
    while True:
        n += 1
        total += im.info["duration"]
        try:
            im.seek(im.tell() + 1)
        except EOFError:
            break
    walk = [c for c in __import__("skelanim").load(None).clips if c.name == "walk"][0]
    assert n == round(walk.duration * walk.fps) == 30          # 1.000 s at 30 fps, the end frame = the start
    assert abs(total / 1000 - walk.duration) < 0.05
    out2 = tmp_path / "w2.gif"
    assert main(["-q", "render", "--clip", "walk", "--loops", "2", "--size", "96x72", "--skin", "-o", str(out2)]) == 0
    im = Image.open(out2)
    frames = []
    try:
        while True:
            frames.append(np.asarray(im.convert("RGB")).astype(int))
            im.seek(im.tell() + 1)
    except EOFError:
        pass
    assert len(frames) == 60
    assert np.abs(frames[0] - frames[30]).mean() < 1.0          # one cycle later: the same pose
    assert np.abs(frames[0] - frames[15]).mean() > 1.0


def test_cycle_frames_rates():
    from skelanim.render.commands import cycle_frames
    assert cycle_frames(0.708, None, 24.0) == (17, pytest.approx(17 / 0.708))   # Fox Walk: 17 frames, one cycle
    n, fps = cycle_frames(0.708, 30.0, 24.0, loops=3)
    assert n == 3 * 21 and fps == 30.0
