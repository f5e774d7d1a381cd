import warnings
from functools import lru_cache

import numpy as np
import pytest

from conftest import asset, all_assets
from skelanim.bake import bake
from skelanim.errors import SkelanimError, ImporterError
from skelanim.io import load
from skelanim.math import trs_to_mat, qnormalize
from skelanim.package.assets import save_package, load_package
from skelanim.runtime import skin_lbs

ALL = all_assets()


@lru_cache(maxsize=None)
def loaded(rel):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load(asset(rel))


@pytest.mark.skipif(not ALL, reason="../shared/assets not found")
@pytest.mark.parametrize("rel", ALL)
def test_imports_converts_and_roundtrips(rel, tmp_path):
    a = loaded(rel)
    sk = a.skeleton
    assert sk.num_joints >= 2 and a.clips
    assert all(-1 <= p < j for j, p in enumerate(sk.parents))
    for s in a.skins:
        np.testing.assert_allclose(s.weights.sum(1), 1, atol=1e-5)
        assert s.joints.max() < sk.num_joints
    out = tmp_path / "x.spu"
    save_package(a, out)
    b = load_package(out)
    assert b.skeleton.names == sk.names and np.array_equal(b.skeleton.inverse_bind, sk.inverse_bind)
    for x, y in zip(a.clips, b.clips):
        assert x.name == y.name
        assert np.array_equal(x.translations, y.translations) and np.array_equal(x.rotations, y.rotations)
        assert np.array_equal(x.scales, y.scales)
    for x, y in zip(a.meshes, b.meshes):
        assert np.array_equal(x.positions, y.positions) and np.array_equal(x.triangles, y.triangles)
    # same bake from the source and from its package
    d1, d2 = bake(a), bake(b)
    assert np.array_equal(d1["world"], d2["world"])
    if "skinned" in d1:
        assert np.array_equal(d1["skinned"], d2["skinned"])


EXPECTED = {  # (joints, frames of clip 0, fps of clip 0), from ../shared/assets/README.md
    "bvh/cmu_01_01_forward_jumps.bvh": (31, 2752, 120.0),
    "bvh/cmu_02_03_run_jog_iclone.bvh": (101, 86, 59.999),        # frame time 0.016667
    "bvh/pybvh_bvh_test1.bvh": (24, 75, 30.0),                     # frame time 0.033333
    # glTF joints = the union of skin.joints (the skeleton adds their ancestor nodes); the README's
    # fps estimate is (max keys - 1) / duration, so Survey's 3.417 s at ~24 fps is 83 keys
    "gltf/Fox.glb": (24, 83, 24.0),
    "fbx/ozz_pab_locomotions.fbx": (67, None, 30.0),
}
FOX_CLIPS = [("Survey", 3.417), ("Walk", 0.708), ("Run", 1.158)]      # README: name, duration (s)


@pytest.mark.parametrize("rel", list(EXPECTED))
def test_counts_match_readme(rel):
    a = loaded(rel)
    J, F, fps = EXPECTED[rel]
    if rel.startswith("gltf/"):
        from gltf_reference import GltfReference
        skin_nodes = {j for s in GltfReference(asset(rel)).json["skins"] for j in s["joints"]}
        assert sum(n in skin_nodes for n in a.meta["source_nodes"]) == J
    elif J:
        assert a.skeleton.num_joints == J
    if F:
        assert a.clips[0].num_frames == F
    if fps:
        assert a.clips[0].fps == pytest.approx(fps, rel=1e-4)


def test_fox_clips_and_vertices_match_readme():
    a = loaded("gltf/Fox.glb")
    assert [(c.name, round(c.duration, 3)) for c in a.clips] == FOX_CLIPS
    assert sum(m.num_vertices for m in a.meshes) == 1728
    assert a.meta["source_influences"] == 4


def test_bvh_mixed_rotation_orders():
    a = loaded("bvh/pybvh_bvh_test1.bvh")
    assert set(a.meta["rotation_orders"]) >= {"XYZ", "XZY", "YZX", "ZYX"}


def test_bvh_frame_count_mismatch_warns_and_bad_bvh_errors(tmp_path):
    from skelanim.offline.bvh import load_bvh
    src = asset("bvh/pybvh_bvh_test1.bvh").read_text()
    p = tmp_path / "m.bvh"
    p.write_text(src.replace("Frames: 75", "Frames: 80"))
    with pytest.warns(UserWarning, match="80 frames"):
        a = load_bvh(p)
    assert a.clips[0].num_frames == 75
    p.write_text(src[:300])
    with pytest.raises(ImporterError) as ei:
        load_bvh(p)
    assert str(p) in str(ei.value)
    p.write_text(src.replace("MOTION", "MOTIONX"))
    with pytest.raises(ImporterError):
        load_bvh(p)
    rows = src.split("Frame Time:")[1].splitlines()
    p.write_text(src.replace(rows[1], " ".join(["nan"] * len(rows[1].split()))))
    with pytest.raises(ImporterError, match="NaN"):
        load_bvh(p)


def test_bvh_matches_independent_forward_kinematics():
    """Joint positions from a per-joint matrix walk of the raw BVH channels (test-only evaluator)."""
    p = asset("bvh/cmu_12_01_walk.bvh")
    a = loaded("bvh/cmu_12_01_walk.bvh")
    text = p.read_text().split()
    # parse again, naively
    names, parents, offsets, chans, stack, i = [], [], [], [], [], 0
    while text[i] != "MOTION":
        t = text[i]
        if t in ("ROOT", "JOINT"):
            names.append(text[i + 1]); parents.append(stack[-1] if stack else -1); i += 2; pend = True
        elif t == "End":
            names.append(None); parents.append(stack[-1]); i += 2
        elif t == "{":
            stack.append(len(names) - 1); i += 1
        elif t == "}":
            stack.pop(); i += 1
        elif t == "OFFSET":
            offsets.append([float(x) for x in text[i + 1:i + 4]]); i += 4
        elif t == "CHANNELS":
            n = int(text[i + 1]); chans.append((len(names) - 1, text[i + 2:i + 2 + n])); i += 2 + n
        else:
            i += 1
    k = text.index("Time:") + 2
    vals = np.array(text[k:], float).reshape(-1, sum(len(c) for _, c in chans))
    def R(ax, deg):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        m = np.eye(4)
        i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[ax]
        m[i, i] = c; m[j, j] = c; m[i, j] = -s; m[j, i] = s
        return m
    frame = 200
    row = vals[frame]
    local = {}
    col = 0
    chan_of = dict(chans)
    for j in range(len(names)):
        m = np.eye(4); m[:3, 3] = offsets[j]
        for c in chan_of.get(j, []):
            v = row[col]; col += 1
            if c.endswith("position"):
                m[" XYZ".index(c[0]) - 1, 3] = v
        rot = np.eye(4)
        col2 = col - len(chan_of.get(j, []))
        for c in chan_of.get(j, []):
            if c.endswith("rotation"):
                rot = rot @ R(c[0], row[col2])
            col2 += 1
        local[j] = m @ rot
    world = {}
    for j in range(len(names)):
        world[j] = local[j] if parents[j] < 0 else world[parents[j]] @ local[j]
    ref = {names[j]: world[j][:3, 3] for j in range(len(names)) if names[j]}
    d = bake(a, times=[frame / a.clips[0].fps])
    h = a.skeleton.height()
    for j, n in enumerate(a.skeleton.names):
        assert np.linalg.norm(d["world"][0, j, :3, 3] - ref[n]) < 1e-4 * h, n


SKINNED_FBX = ["fbx/assimp_animation_with_skeleton.fbx", "fbx/blender_279_sausage_6100_ascii.fbx",
               "fbx/max7_skin_5000_binary.fbx", "fbx/max_transformed_skin_6100_ascii.fbx",
               "fbx/maya_game_sausage_7500_binary_combined.fbx", "fbx/maya_kenney_character_7700_binary.fbx",
               "fbx/ozz_pab_locomotions.fbx"]


# FBX against ufbx's own evaluation (joints off the frame grid, skinned and morphed vertices, the
# documented top-4 truncation bound): tests/test_fbx_fidelity.py


GLTF = ["gltf/CesiumMan.gltf", "gltf/Fox.glb", "gltf/RiggedSimple.gltf", "gltf/RobotExpressive_raylib.glb",
        "gltf/SimpleSkin.gltf"]


@pytest.mark.parametrize("rel", GLTF)
def test_gltf_matches_independent_evaluation_at_every_key(rel):
    """Every key time of every channel of every clip: full world matrices (positions, orientations,
    scales) of every joint against tests/gltf_reference.py, a glTF evaluator written from the spec
    that decodes the file itself (struct / NumPy, none of the importer's code)."""
    from gltf_reference import GltfReference
    p = asset(rel)
    a = loaded(rel)
    ref = GltfReference(p)
    h = a.skeleton.height()
    nodes = a.meta["source_nodes"]
    assert len(a.clips) == len(ref.json["animations"])
    for ci, clip in enumerate(a.clips):
        ai = a.meta["clip_animations"][ci]
        an = ref.json["animations"][ai]
        keys = np.unique(np.concatenate([ref.accessor(s["input"])[:, 0] for s in an["samplers"]]))
        t0 = keys[0]
        assert a.meta["clip_starts"][ci] == pytest.approx(t0, abs=1e-7)
        assert clip.duration == pytest.approx(keys[-1] - t0, abs=2e-6)
        d = bake(a, clip=clip.name, times=keys - t0)
        for k, t in enumerate(keys):
            R = ref.world_matrices(ai, t)[0][nodes]
            ours = d["world"][k]
            assert np.abs(ours[:, :3, 3] - R[:, :3, 3]).max() < 1e-4 * h, (clip.name, t)
            assert np.abs(ours[:, :3, :3] - R[:, :3, :3]).max() < 1e-4, (clip.name, t)     # orientation, scale


def test_gltf_reference_detects_a_w_first_quaternion_reading():
    """The check above is not circular: reading the file's rotations w-first (the bug issue 12's
    review planted) puts Fox's joints far from the reference."""
    from gltf_reference import GltfReference
    p = asset("gltf/Fox.glb")
    a = loaded("gltf/Fox.glb")
    ref = GltfReference(p)
    c = a.clips[0]
    bad = np.ascontiguousarray(c.rotations[..., [3, 0, 1, 2]])
    from skelanim.clip import Clip
    wrong = Clip(c.name, c.fps, c.translations, bad, c.scales, c.times)
    from skelanim.runtime import pose_to_world
    W = pose_to_world(a.skeleton, wrong.sample([0.5], loop=False))[0]
    R = ref.world_matrices(a.meta["clip_animations"][0], a.meta["clip_starts"][0] + 0.5)[0][a.meta["source_nodes"]]
    assert np.abs(W[:, :3, 3] - R[:, :3, 3]).max() > 1e-2 * a.skeleton.height()


@pytest.mark.parametrize("text,err", [("not fbx at all", "FBX"), ("", "FBX")])
def test_corrupt_fbx(tmp_path, text, err):
    p = tmp_path / "bad.fbx"
    p.write_bytes(text.encode() + bytes(range(256)))
    with pytest.raises(ImporterError) as ei:
        load(p)
    assert str(p) in str(ei.value)


def test_corrupt_gltf(tmp_path):
    p = tmp_path / "bad.gltf"
    p.write_text("{ not json")
    with pytest.raises(ImporterError):
        load(p)
    p = tmp_path / "bad.glb"
    p.write_bytes(b"glTF" + b"\x02\x00\x00\x00" + b"\xff" * 20)
    with pytest.raises(SkelanimError):
        load(p)


def test_truncated_fbx(tmp_path):
    src = asset("fbx/maya_kenney_character_7700_binary.fbx").read_bytes()
    p = tmp_path / "t.fbx"
    p.write_bytes(src[: len(src) // 3])
    with pytest.raises(ImporterError):
        load(p)


def test_unsupported_extension(tmp_path):
    p = tmp_path / "x.obj"
    p.write_text("v 0 0 0")
    with pytest.raises(SkelanimError, match="unsupported"):
        load(p)


def test_fbx_clips_are_the_files_takes_not_ufbxs_internal_stack():
    """3ds Max 7's FBX 5000 file lists one take ("Take 001"); ufbx adds a zero-length stack and layer
    named "(internal)" beside it, which was imported and listed as a second, one-key clip."""
    a = load(asset("fbx/max7_skin_5000_binary.fbx"))
    assert [c.name for c in a.clips] == ["Take 001"]
    assert a.clips[0].duration == pytest.approx(2 / 3, abs=1e-6)


def test_an_internal_stack_alone_is_kept_and_a_named_one_always():
    """Only ufbx's own zero-length "(internal)" stack (every layer "(internal)") beside another is left
    out: alone it is the file's only animation, and a stack a user named so, or one with a length, stays."""
    from types import SimpleNamespace as NS
    from skelanim.offline._fbx_scene import authored_stacks
    layer = NS(name="(internal)")
    internal = NS(name="(internal)", time_begin=0.0, time_end=0.0, layers=[layer])
    take = NS(name="Take 001", time_begin=0.0, time_end=0.5, layers=[NS(name="BaseLayer")])
    long_internal = NS(name="(internal)", time_begin=0.0, time_end=1.0, layers=[layer])
    user_layer = NS(name="(internal)", time_begin=0.0, time_end=0.0, layers=[NS(name="BaseLayer")])
    assert authored_stacks([take, internal]) == [take]
    assert authored_stacks([internal]) == [internal]
    assert authored_stacks([take, long_internal]) == [take, long_internal]
    assert authored_stacks([take, user_layer]) == [take, user_layer]
