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


EXPECTED = {  # from ../shared/assets/README.md
    "bvh/cmu_01_01_forward_jumps.bvh": (31, 2752, 120.0),
    "bvh/cmu_02_03_run_jog_iclone.bvh": (101, 86, None),
    "bvh/pybvh_bvh_test1.bvh": (24, 75, None),
    "gltf/Fox.glb": (None, None, None),
    "fbx/ozz_pab_locomotions.fbx": (67, None, 30.0),
}


@pytest.mark.parametrize("rel", list(EXPECTED))
def test_counts_match_readme(rel):
    a = loaded(rel)
    J, F, fps = EXPECTED[rel]
    if J:
        assert a.skeleton.num_joints == J
    if F:
        assert a.clips[0].num_frames == F
    if fps:
        assert a.clips[0].fps == pytest.approx(fps, rel=1e-4)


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
def test_gltf_matches_node_trs_forward_pass(rel):
    """Our bake vs a plain forward pass over the file's nodes with its own channels at key times."""
    import pygltflib
    from skelanim.offline.gltf import _Doc
    p = asset(rel)
    a = loaded(rel)
    doc = _Doc(p)
    g = doc.g
    h = a.skeleton.height()
    for ai, anim in enumerate(g.animations[:3]):
        keysets = {}
        for ch in anim.channels:
            smp = anim.samplers[ch.sampler]
            keysets[(ch.target.node, ch.target.path)] = (doc.accessor(smp.input)[:, 0].astype(float),
                                                          doc.accessor(smp.output).astype(float), smp.interpolation)
        t_all = sorted({float(t) for k, (ts, _, _) in keysets.items() for t in ts})
        t0 = t_all[0]
        key_times = [t for t in t_all if all(np.isclose(ts, t).any() or len(ts) <= 2
                                             for ts, _, it in keysets.values() if it == "LINEAR")][:6]
        clip = a.clips[ai]
        d = bake(a, clip=clip.name, times=np.array(key_times) - t0)
        for fi, t in enumerate(key_times):
            world = {}
            def local(n):
                node = g.nodes[n]
                if node.matrix:
                    m = np.array(node.matrix, float).reshape(4, 4).T
                else:
                    T = np.array(node.translation or [0, 0, 0], float)
                    Rq = np.array(node.rotation or [0, 0, 0, 1], float)
                    S = np.array(node.scale or [1, 1, 1], float)
                    for path in ("translation", "rotation", "scale"):
                        if (n, path) in keysets:
                            ts, vs, interp = keysets[(n, path)]
                            if interp == "CUBICSPLINE":
                                vs = vs.reshape(len(ts), 3, -1)[:, 1]
                            v = np.array([np.interp(t, ts, vs[:, c]) for c in range(vs.shape[1])])
                            if path == "translation": T = v
                            elif path == "rotation": Rq = v / np.linalg.norm(v)
                            else: S = v
                    m = trs_to_mat(T, Rq, S)
                return m
            parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}
            def w(n):
                if n not in world:
                    world[n] = local(n) if n not in parent else w(parent[n]) @ local(n)
                return world[n]
            chain = set()
            for jn in g.skins[0].joints:
                while jn is not None and jn not in chain:
                    chain.add(jn)
                    jn = parent.get(jn)
            names = {}
            for i in sorted(chain):
                names.setdefault(g.nodes[i].name or f"node_{i}", i)
            for j, nm in enumerate(a.skeleton.names):
                n = names.get(nm)
                if n is None:
                    n = int(nm.rsplit("_", 1)[1])
                ref = w(n)
                assert np.abs(d["world"][fi, j, :3, 3] - ref[:3, 3]).max() < 1e-4 * h, (clip.name, t, nm)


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
