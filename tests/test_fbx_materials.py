"""FBX materials and textures against independent references: ufbx's own material values (read here,
in a child process of this test), the texture file's own pixels, the FBX file's own UV and vertex
tables (tests/fbx_build.py writes them), ufbx's skinned vertices at off-grid times; and the glTF
export of materials read back from the glTF 2.0 layout (§3.9 materials, §3.8 textures) and through
the Khronos validator."""
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

import skelanim
from conftest import ASSETS, asset, gl_context
from fbx_build import CORNERS, FACES, MORPH, POSITIONS, UV, UV_INDEX, W2, stripes_png, write_tower
from skelanim.offline.fbx import load_fbx, reference_evaluate
from skelanim.runtime import orient_bones, pose_to_world, skin_mesh, skinning_matrices

UFBX_MATERIALS = r"""
import json, os, sys, ufbx
K = []
def k(x):
    K.append(x); return x
everything = []
for path in sys.argv[1:]:
  s = k(ufbx.load_file(path))
  out = []
  everything.append(out)
  for m in k(list(s.meshes)):
    k(m)
    mats = []
    for mt in k(list(m.materials)):
        k(mt)
        f = k(mt.fbx); dc = k(f.diffuse_color); df = k(f.diffuse_factor)
        pb = k(mt.pbr); bc = k(pb.base_color); bf = k(pb.base_factor)
        v, w = k(dc.value_vec4), k(bc.value_vec4)
        mats.append({"dc": [v.x, v.y, v.z] if dc.has_value else None,
                     "df": k(df.value_vec4).x if df.has_value else None,
                     "bc": [w.x, w.y, w.z] if bc.has_value else None,
                     "bf": k(bf.value_vec4).x if bf.has_value else None,
                     "tex": k(dc.texture) is not None})
    out.append(mats)
print(json.dumps(everything)); sys.stdout.flush(); os._exit(0)
"""


def ufbx_materials(*paths):
    """Per file, per mesh, ufbx's values of each material: diffuse colour / factor, PBR base colour /
    factor, whether a texture sits on the diffuse colour (one child process for all the files)."""
    r = subprocess.run([sys.executable, "-c", UFBX_MATERIALS, *map(str, paths)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    return got[0] if len(paths) == 1 else got


def expected_colour(mats, textured=False):
    """The display colour the FBX material gives (skelanim's rule, from ufbx's numbers): diffuse
    colour x diffuse factor (colour white when a texture replaces it), else PBR base colour x
    factor; None without a material."""
    if len(mats) != 1:
        return None
    m = mats[0]
    if m["dc"] is not None or m["df"] is not None:
        c, f = m["dc"] or [1, 1, 1], m["df"] if m["df"] is not None else 1.0
    elif m["bc"] is not None:
        c, f = m["bc"], m["bf"] if m["bf"] is not None else 1.0
    else:
        return None
    c = [1.0, 1.0, 1.0] if textured else c
    return np.clip(np.array(c) * f, 0, 1)


@pytest.fixture(scope="module")
def towers(tmp_path_factory):
    d = tmp_path_factory.mktemp("tower")
    img, png = stripes_png()
    (d / "tower_skin.png").write_bytes(png)
    out = {"img": img, "png": png, "dir": d}
    for kind in ("adjacent", "embedded", None):
        sub = d / (kind or "plain")
        sub.mkdir()
        if kind == "adjacent":
            (sub / "tower_skin.png").write_bytes(png)
        out[kind] = write_tower(sub / "tower.fbx", kind, png, diffuse=(0.2, 0.6, 0.3), factor=0.9)
    return out


def load_quiet(p):
    with warnings.catch_warnings():
        warnings.simplefilter("error")       # a texture that is not loaded warns
        return load_fbx(p)


def corner_table():
    """Per triangle corner (faces fanned from their first corner, the FBX polygon order): the file's
    control point and UV index."""
    cp, uv = [], []
    for f, fu in zip(FACES, UV_INDEX):
        for k in range(1, len(f) - 1):
            cp.append([f[0], f[k], f[k + 1]]); uv.append([fu[0], fu[k], fu[k + 1]])
    return np.array(cp), np.array(uv)


@pytest.mark.parametrize("kind", ["adjacent", "embedded"])
def test_textured_fbx_splits_at_uv_seams_and_keeps_everything(towers, kind):
    a = load_quiet(towers[kind])
    m, skin = a.meshes[0], a.skins[0]
    # the texture is the PNG's own pixels; the colour only the diffuse factor (the texture replaces it)
    np.testing.assert_array_equal(m.texture, towers["img"])
    np.testing.assert_allclose(m.color, [0.9, 0.9, 0.9, 1.0], atol=1e-6)
    cp, uvi = corner_table()
    pairs = {(int(c), int(u)) for c, u in zip(cp.ravel(), uvi.ravel())}
    assert m.num_vertices == len(pairs) == 23                   # one vertex per (control point, UV)
    # the unsplit vertices come first, in the file's order, and the split adds copies only
    np.testing.assert_allclose(m.positions[:12], POSITIONS, atol=1e-6)
    ours = {tuple(p) for p in np.round(m.positions, 5)}
    assert ours == {tuple(p) for p in np.round(POSITIONS, 5)}
    # every triangle corner: the file's control point and its UV (V flipped: FBX stores V up)
    tri = m.triangles.astype(np.int64)
    assert tri.shape == cp.shape
    np.testing.assert_allclose(m.positions[tri], POSITIONS[cp], atol=1e-6)
    want_uv = UV[uvi] * [1, -1] + [0, 1]
    np.testing.assert_allclose(m.uvs[tri], want_uv, atol=1e-6)
    src = np.empty(m.num_vertices, np.int64)
    src[tri.ravel()] = cp.ravel()
    assert (src[tri] == cp).all()                                 # no vertex serves two control points
    # weights, morph targets and normals follow the split
    b2 = a.skeleton.index("Bone2")
    w2 = np.where(skin.joints == b2, skin.weights, 0).sum(1)
    np.testing.assert_allclose(w2, W2[src], atol=1e-6)
    np.testing.assert_allclose(m.morph_targets[0], MORPH[src], atol=1e-6)
    ref_n = np.zeros((12, 3))                                     # area-weighted, of the unsplit mesh
    for f in FACES:
        for k in range(1, len(f) - 1):
            p0, p1, p2 = POSITIONS[[f[0], f[k], f[k + 1]]]
            n = np.cross(p1 - p0, p2 - p0)
            for v in (f[0], f[k], f[k + 1]):
                ref_n[v] += n
    ref_n /= np.linalg.norm(ref_n, axis=1, keepdims=True)
    np.testing.assert_allclose(m.normals, ref_n[src], atol=1e-5)
    # skinned and morphed vertices agree with ufbx's own evaluation at off-grid times
    clip = a.clips[0]
    t = np.array([0.0, 0.137, 0.5, 0.8123, clip.duration])
    ref = reference_evaluate(towers[kind], 0, a.meta["clip_starts"][0] + t)
    assert (ref["corner_cp0"] == cp).all()
    world = pose_to_world(a.skeleton, clip.sample(t, loop=False))
    mats = skinning_matrices(a.skeleton, world)
    wts = clip.sample_morph_weights(t, loop=False)
    assert 0.1 < wts[2, 0] < 0.9                                  # the blend shape is half on at 0.5 s
    for i in range(len(t)):
        p = m.positions + wts[i, 0] * m.morph_targets[0]
        got = skin_mesh(mats[i:i + 1], p.astype(np.float32), skin)[0]
        e = np.abs(got[tri] - ref["skinned0"][i][cp]).max() / m.bbox_diagonal()
        assert e < 1e-5, f"t={t[i]}: corners off ufbx by {e:.2e} of the bbox diagonal"


def test_untextured_fbx_is_not_split_and_keeps_its_colour(towers):
    a = load_quiet(towers[None])
    m = a.meshes[0]
    assert m.num_vertices == 12 and m.uvs is None and m.texture is None
    want = expected_colour(ufbx_materials(towers[None])[0])
    np.testing.assert_allclose(m.color[:3], want, atol=1e-6)
    np.testing.assert_allclose(want, np.array([0.2, 0.6, 0.3]) * 0.9, atol=1e-6)     # the file's numbers


FBX_FILES = sorted(str(p.relative_to(ASSETS)) for sub in ("fbx", "features/fbx") for p in (ASSETS / sub).glob("*.fbx")) \
    if ASSETS.exists() else []


@pytest.mark.skipif(not FBX_FILES, reason="../shared/assets not found")
def test_shared_fbx_colours_are_ufbx_material_values():
    from test_importers import loaded
    seen = 0
    every = ufbx_materials(*[asset(rel) for rel in FBX_FILES])
    for rel, mats in zip(FBX_FILES, every):
        a = loaded(rel)
        for m, ms in zip(a.meshes, mats):
            want = expected_colour(ms)
            if want is None:
                assert m.color is None
                continue
            seen += 1
            np.testing.assert_allclose(m.color[:3], want, atol=1e-6, err_msg=rel)
    assert seen >= 8


def test_texture_lookup_stays_in_the_asset_folder(tmp_path, towers, monkeypatch):
    png = towers["png"]
    out = tmp_path / "outside"
    out.mkdir()
    (out / "skin.png").write_bytes(png)
    home = tmp_path / "asset"
    home.mkdir()
    # a '..' escape: refused with a warning, the mesh keeps its diffuse colour
    p = write_tower(home / "up.fbx", "adjacent", rel_name="../outside/skin.png", diffuse=(0.2, 0.6, 0.3))
    with pytest.warns(UserWarning, match="outside the asset's folder"):
        a = load_fbx(p)
    assert a.meshes[0].texture is None and a.meshes[0].uvs is None
    np.testing.assert_allclose(a.meshes[0].color[:3], [0.2, 0.6, 0.3], atol=1e-6)
    # ... read once the folder is allowed (--allow-dir sets SKELANIM_ALLOW_DIRS)
    monkeypatch.setenv("SKELANIM_ALLOW_DIRS", str(out))
    np.testing.assert_array_equal(load_quiet(p).meshes[0].texture, towers["img"])
    monkeypatch.delenv("SKELANIM_ALLOW_DIRS")
    # a symlink out of the folder is an escape too
    (home / "link.png").symlink_to(out / "skin.png")
    p = write_tower(home / "link.fbx", "adjacent", rel_name="link.png")
    with pytest.warns(UserWarning, match="outside the asset's folder"):
        assert load_fbx(p).meshes[0].texture is None
    # an absolute Windows path is never opened as such: its file name is looked up next to the FBX
    (home / "tower_skin.png").write_bytes(png)
    p = write_tower(home / "abs.fbx", "adjacent", rel_name="", filename="C:\\art\\tower_skin.png")
    np.testing.assert_array_equal(load_quiet(p).meshes[0].texture, towers["img"])
    # missing and broken files cost the texture only
    p = write_tower(home / "missing.fbx", "adjacent", rel_name="nothing.png")
    with pytest.warns(UserWarning, match="not found"):
        assert load_fbx(p).meshes[0].texture is None
    (home / "broken.png").write_bytes(b"\x89PNG not really")
    p = write_tower(home / "broken.fbx", "adjacent", rel_name="broken.png")
    with pytest.warns(UserWarning, match="not a readable image"):
        assert load_fbx(p).meshes[0].texture is None


def test_textured_fbx_renders_with_its_texture(towers):
    """Rendered straight on: the tower's upper half shows the image's top half (red), the lower half
    its bottom (blue), as the FBX UV convention (V up) puts them."""
    ctx = gl_context()
    from skelanim.render.renderer import Renderer
    a = load_quiet(towers["embedded"])
    r = Renderer(a, (96, 96), ctx=ctx)
    world = pose_to_world(a.skeleton, a.clips[0].sample(np.zeros(1)))
    r.frame_bounds(world)
    r.camera.yaw, r.camera.pitch = 0.0, 0.0
    r.draw(skinning_matrices(a.skeleton, world)[0], orient_bones(a.skeleton, world)[0], show="skin")
    img = r.read().astype(int)
    col = img[:, 60]
    fg = np.nonzero(np.abs(col - img[2, 2]).sum(-1) > 40)[0]
    fg = fg[(fg > fg.min() + 3) & (fg < fg.max() - 3)]
    top, bottom = col[fg[: len(fg) // 3]].mean(0), col[fg[-len(fg) // 3:]].mean(0)
    assert top[0] > top[2] + 60 and bottom[2] > bottom[0] + 60, (top, bottom)


def test_package_keeps_the_fbx_texture(tmp_path, towers):
    from skelanim.package.assets import load_package, save_package
    a = load_quiet(towers["embedded"])
    save_package(a, tmp_path / "t.spu")
    b = load_package(tmp_path / "t.spu")
    m, n = a.meshes[0], b.meshes[0]
    np.testing.assert_array_equal(n.texture, towers["img"])
    np.testing.assert_array_equal(n.uvs, m.uvs)
    np.testing.assert_array_equal(n.color, m.color)
    np.testing.assert_array_equal(n.normals, m.normals)


# ------------------------------------------------------------------------------ glTF export
def _image_pixels(ref, image_index):
    import io
    from PIL import Image
    im = ref.json["images"][image_index]
    v = ref.json["bufferViews"][im["bufferView"]]
    data = ref.buffer(v["buffer"])[v.get("byteOffset", 0): v.get("byteOffset", 0) + v["byteLength"]]
    assert im["mimeType"] == "image/png" and data[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def _material_of(ref, mesh_index=0):
    prim = ref.json["meshes"][mesh_index]["primitives"][0]
    return prim, ref.json["materials"][prim["material"]]


def test_glb_export_writes_the_material_by_the_spec(tmp_path):
    """baseColorFactor and COLOR_0 are linear (glTF 2.0 §3.9.2, §3.7.2.1); skelanim keeps display
    values (x ** (1 / 2.2) of them), so the file holds Mesh.color ** 2.2; baseColorTexture is the
    texture's own pixels as a PNG in a buffer view, sampled at TEXCOORD_0 = Mesh.uvs."""
    from gltf_reference import GltfReference
    from test_export import validate
    from test_render_look import _quad_asset
    from skelanim.export import write_glb
    rng = np.random.default_rng(4)
    tex = rng.integers(0, 256, (8, 6, 4), dtype=np.uint8)
    vc = rng.uniform(0.05, 1, (4, 4)).astype(np.float32)
    uv = rng.uniform(size=(4, 2)).astype(np.float32)
    color = np.float32([0.25, 0.5, 0.75, 0.8])
    a = _quad_asset(color=color, vertex_colors=vc, texture=tex, uvs=uv)
    p = tmp_path / "q.glb"
    write_glb(a, p)
    validate(p)
    ref = GltfReference(p)
    prim, mat = _material_of(ref)
    pbr = mat["pbrMetallicRoughness"]
    np.testing.assert_allclose(pbr["baseColorFactor"], np.r_[color[:3].astype(float) ** 2.2, color[3]], atol=1e-6)
    t = pbr["baseColorTexture"]
    assert t.get("texCoord", 0) == 0
    np.testing.assert_array_equal(_image_pixels(ref, ref.json["textures"][t["index"]]["source"]), tex)
    np.testing.assert_allclose(ref.accessor(prim["attributes"]["TEXCOORD_0"]), uv, atol=1e-7)
    np.testing.assert_allclose(ref.accessor(prim["attributes"]["COLOR_0"]),
                               np.c_[vc[:, :3].astype(float) ** 2.2, vc[:, 3]], atol=1e-6)
    # and back through skelanim's importer: the same material values and pixels
    m = skelanim.load(p).meshes[0]
    np.testing.assert_allclose(m.color, color, atol=1e-6)
    np.testing.assert_allclose(m.vertex_colors, vc, atol=1e-6)
    np.testing.assert_array_equal(m.texture, tex)
    np.testing.assert_array_equal(m.uvs, uv)
    # a mesh with no colour, texture or vertex colours gets no material
    write_glb(_quad_asset(), tmp_path / "plain.glb")
    doc = GltfReference(tmp_path / "plain.glb").json
    assert "materials" not in doc and "material" not in doc["meshes"][0]["primitives"][0]


def test_fox_and_textured_fbx_keep_their_look_in_a_glb(tmp_path, towers):
    from gltf_reference import GltfReference
    from test_export import validate
    from skelanim.cli import main
    fox = asset("gltf/Fox.glb")
    src = GltfReference(fox)
    sprim, smat = _material_of(src)
    out = tmp_path / "fox.glb"
    assert main(["-q", "export", str(fox), "-o", str(out)]) == 0
    validate(out)
    ref = GltfReference(out)
    prim, mat = _material_of(ref)
    want = _image_pixels(src, src.json["textures"][smat["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"])
    got = _image_pixels(ref, ref.json["textures"][mat["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"])
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(ref.accessor(prim["attributes"]["TEXCOORD_0"]),
                               src.accessor(sprim["attributes"]["TEXCOORD_0"]), atol=1e-7)
    # the textured FBX (centimetres, so export converts it to metres): pixels, UVs and colour kept
    d = tmp_path / "cm"
    d.mkdir()
    fbx = write_tower(d / "tower_cm.fbx", "embedded", towers["png"], factor=0.9, unit_scale=1)
    out = tmp_path / "tower.glb"
    assert main(["-q", "export", str(fbx), "-o", str(out)]) == 0
    validate(out)
    b = skelanim.load(out)
    m = b.meshes[0]
    np.testing.assert_array_equal(m.texture, towers["img"])
    np.testing.assert_allclose(m.color, [0.9, 0.9, 0.9, 1.0], atol=1e-6)
    cp, uvi = corner_table()
    np.testing.assert_allclose(m.uvs[m.triangles.astype(np.int64)], UV[uvi] * [1, -1] + [0, 1], atol=1e-6)
    np.testing.assert_allclose(m.positions[m.triangles.astype(np.int64)], POSITIONS[cp] / 100, atol=1e-6)


def test_materials_with_different_textures_become_one_mesh_each(tmp_path, towers):
    """Sides (towerMat, the stripes, adjacent) and caps (capMat, a second image, embedded): one Mesh
    per material, each with its own texture and only the vertices its faces use, together in the
    source mesh's group; corners, UVs and skinned poses as the file and ufbx give them."""
    import io
    from PIL import Image
    from gltf_reference import GltfReference
    from test_export import validate
    from skelanim.export import write_glb
    cap = np.zeros((4, 4, 4), np.uint8)
    cap[..., 1] = cap[..., 3] = 255
    cap[::2, ::2, 0] = 255
    buf = io.BytesIO()
    Image.fromarray(cap, "RGBA").save(buf, format="PNG")
    (tmp_path / "tower_skin.png").write_bytes(towers["png"])
    p = write_tower(tmp_path / "two.fbx", "adjacent", caps_png=buf.getvalue(), factor=0.9)
    a = load_quiet(p)
    assert [m.name for m in a.meshes] == ["Tower:towerMat", "Tower:capMat"]
    assert {m.group for m in a.meshes} == {"Tower"} and [s.mesh for s in a.skins] == [m.name for m in a.meshes]
    sides, caps = a.meshes
    np.testing.assert_array_equal(sides.texture, towers["img"])
    np.testing.assert_array_equal(caps.texture, cap)
    np.testing.assert_allclose(sides.color, [0.9, 0.9, 0.9, 1], atol=1e-6)
    cp, uvi = corner_table()
    per_face = np.repeat(np.arange(len(FACES)), [len(f) - 2 for f in FACES])
    t = np.array([0.0, 0.37, 0.9])
    ref = reference_evaluate(p, 0, a.meta["clip_starts"][0] + t)
    world = pose_to_world(a.skeleton, a.clips[0].sample(t, loop=False))
    mats = skinning_matrices(a.skeleton, world)
    wts = a.clips[0].sample_morph_weights(t, loop=False)
    for m, skin, faces, sl in zip(a.meshes, a.skins, (per_face < 8, per_face >= 8), a.morph_slices()):
        tri = m.triangles.astype(np.int64)
        assert tri.shape == cp[faces].shape
        assert m.num_vertices == len({(int(c), int(u)) for c, u in zip(cp[faces].ravel(), uvi[faces].ravel())})
        np.testing.assert_allclose(m.positions[tri], POSITIONS[cp[faces]], atol=1e-6)
        np.testing.assert_allclose(m.uvs[tri], UV[uvi[faces]] * [1, -1] + [0, 1], atol=1e-6)
        for i in range(len(t)):
            q = m.positions + np.einsum("m,mvc->vc", wts[i, sl], m.morph_targets)
            got = skin_mesh(mats[i:i + 1], q.astype(np.float32), skin)[0]
            e = np.abs(got[tri] - ref["skinned0"][i][cp[faces]]).max() / sides.bbox_diagonal()
            assert e < 1e-5, (m.name, t[i], e)
    # both looks survive a .glb: two materials, each with its own image
    out = tmp_path / "two.glb"
    write_glb(a, out)
    validate(out)
    ref = GltfReference(out)
    imgs = [_image_pixels(ref, ref.json["textures"][_material_of(ref, k)[1]["pbrMetallicRoughness"]
                                                    ["baseColorTexture"]["index"]]["source"]) for k in range(2)]
    np.testing.assert_array_equal(imgs[0], towers["img"])
    np.testing.assert_array_equal(imgs[1], cap)


def test_fox_exported_to_glb_renders_like_the_original(tmp_path):
    """The look survives export: Fox.glb and its re-export, rendered the same way, differ by less
    than 0.5 of 255 on average (identical on this machine), where the same Fox without its texture
    differs by more than 1 (2.7 here: the fox covers a fifth of the image)."""
    ctx = gl_context()
    from skelanim.export import write_glb
    from skelanim.render.renderer import Renderer
    src = skelanim.load(asset("gltf/Fox.glb"))
    write_glb(src, tmp_path / "fox.glb")
    imgs = []
    for a in (src, skelanim.load(tmp_path / "fox.glb")):
        r = Renderer(a, (96, 72), ctx=ctx)
        world = pose_to_world(a.skeleton, a.clips[0].sample(np.array([0.4])))
        r.frame_bounds(world)
        r.draw(skinning_matrices(a.skeleton, world)[0], orient_bones(a.skeleton, world)[0], show="skin")
        imgs.append(r.read().astype(float))
    diff = np.abs(imgs[0] - imgs[1]).mean()
    assert diff < 0.5, diff
    plain = [m for m in src.meshes]
    from skelanim.asset import Asset, Mesh
    bare = Asset(src.skeleton, src.clips, [Mesh(m.name, m.positions, m.triangles, m.normals) for m in plain],
                 src.skins, source="bare")
    r = Renderer(bare, (96, 72), ctx=ctx)
    world = pose_to_world(bare.skeleton, bare.clips[0].sample(np.array([0.4])))
    r.frame_bounds(world)
    r.draw(skinning_matrices(bare.skeleton, world)[0], orient_bones(bare.skeleton, world)[0], show="skin")
    tan_diff = np.abs(r.read().astype(float) - imgs[1]).mean()
    assert tan_diff > 1.0, tan_diff
