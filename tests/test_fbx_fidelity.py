"""FBX import against ufbx's own evaluation (``scene.evaluate(anim, t)``, run in a child process):
joint world matrices at times off the file's frame grid, skinned / morphed vertices, and ufbx's
three scale-inheritance modes in mixed hierarchies (synthesized from a feature file)."""
import re
import warnings
import zlib

import numpy as np
import pytest

from conftest import ASSETS, asset, gl_context
from skelanim.math import qnormalize
from skelanim.offline.fbx import length_scale, load_fbx, reference_evaluate
from skelanim.package.assets import load_package, save_package
from skelanim.runtime import Pose, pose_to_world, skin_mesh, skinning_matrices
from skelanim.skeleton import Skeleton

FILES = sorted(str(p.relative_to(ASSETS)) for sub in ("fbx", "features/fbx") for p in (ASSETS / sub).glob("*.fbx")) \
    if ASSETS.exists() else []
JOINT_TOL = 1e-4        # of the length scale: joint positions, and joint axes measured at a tenth of it
SKIN_TOL = 1e-3         # of the mesh's bounding-box diagonal
# skelanim keeps the 4 heaviest influences per vertex (renormalized); ufbx skins with all of them.
# On assimp_animation_with_skeleton.fbx (up to 6 influences, 721 of 1058 vertices with more than 4)
# that truncation moves vertices by up to 8.4e-3 of the bbox diagonal; this is the bound we assert.
TRUNCATION_BOUND = 1e-2
AXIS_REACH = 0.1

def imported(rel):
    """The imported file, shared with test_importers (one import of each file per session)."""
    from test_importers import loaded
    return loaded(rel)


def sample_times(a, clip):
    """Times off the source grid: k/30 s for 24 fps files, k/24 for 30 fps ones (else k/(1.37 fps)),
    a few of them spread over the clip, three seeded random times, the clip's start and end."""
    fps = a.meta.get("fps") or clip.fps
    step = 1 / 30 if abs(fps - 24) < 0.5 else 1 / 24 if abs(fps - 30) < 0.5 else 1 / (1.37 * fps)
    d = clip.duration
    grid = np.arange(0, d + 1e-9, step)
    grid = grid[np.linspace(0, len(grid) - 1, min(len(grid), 5)).astype(int)]
    rng = np.random.default_rng(zlib.crc32(clip.name.encode()))
    return np.unique(np.r_[grid, rng.uniform(0, d, 3), 0.0, d])


_refs = {}


def reference(rel, ci, times):
    key = (rel, ci)
    if key not in _refs:
        a = imported(rel)
        _refs[key] = reference_evaluate(asset(rel), ci, a.meta["clip_starts"][ci] + times)
    return _refs[key]


def world_error(ours, ref, scale):
    """Largest deviation of world matrices in units of ``scale``: positions, and axes at AXIS_REACH."""
    ep = np.abs(ours[..., :3, 3] - ref[..., :3, 3]).max() / scale
    m = np.maximum(np.abs(ref[..., :3, :3]).max(axis=(-2, -1)), 1.0)
    er = (np.abs(ours[..., :3, :3] - ref[..., :3, :3]).max(axis=(-2, -1)) / m).max() * AXIS_REACH
    return max(ep, er)


def morph_weights_at(a, clip, times):
    """Morph weights (n, W) at clip-local times: lerp between keys, right-continuous at steps."""
    if clip.morph_weights is None:
        return np.repeat(a.morph_defaults()[None], len(times), 0)
    kt, w = clip.frame_times(), clip.morph_weights.astype(np.float64)
    k1 = np.clip(np.searchsorted(kt, times, side="right"), 1, max(len(kt) - 1, 1))
    k0 = k1 - 1
    if len(kt) == 1:
        return np.repeat(w[:1], len(times), 0)
    span = kt[k1] - kt[k0]
    u = np.clip((times - kt[k0]) / np.where(span > 0, span, 1), 0, 1)[:, None]
    return w[k0] + (w[k1] - w[k0]) * u


@pytest.mark.skipif(not FILES, reason="../shared/assets not found")
@pytest.mark.parametrize("rel", FILES)
def test_joints_and_vertices_match_ufbx_off_grid(rel):
    a = imported(rel)
    sk = a.skeleton
    scale = a.meta["length_scale"]
    assert scale == pytest.approx(length_scale(sk, [m.positions for m in a.meshes]))
    for ci, clip in enumerate(a.clips):
        t = sample_times(a, clip)
        ref = reference(rel, ci, t)
        names = list(ref["names"])
        rw = ref["world"][:, [names.index(n) for n in sk.names]]
        world = pose_to_world(sk, clip.sample(t, loop=False))
        err = world_error(world.astype(np.float64), rw, scale)
        assert err < JOINT_TOL, f"{clip.name}: joints off ufbx by {err:.2e} of the length scale"
        mats = skinning_matrices(sk, world)
        weights = morph_weights_at(a, clip, t)
        sl = a.morph_slices()
        for k, (mesh, skin) in enumerate(zip(a.meshes, a.skins)):
            assert ref["mesh_names"][k] == mesh.name
            got = np.empty((len(t), mesh.num_vertices, 3))
            for i in range(len(t)):
                p = mesh.positions.astype(np.float64)
                if mesh.num_morphs:
                    p = p + np.einsum("m,mvc->vc", weights[i, sl[k]], mesh.morph_targets)
                got[i] = skin_mesh(mats[i:i + 1], p.astype(np.float32), skin)[0]
            e = np.abs(got - ref[f"skinned{k}"]).max() / mesh.bbox_diagonal()
            bound = TRUNCATION_BOUND if a.meta["source_influences"] > 4 else SKIN_TOL
            assert e < bound, f"{clip.name} / {mesh.name}: vertices off ufbx by {e:.2e} of the bbox diagonal"


def test_truncated_influences_are_the_only_gap():
    """On the 6-influence file the gap to ufbx is the top-4 truncation: real (above SKIN_TOL) and
    within the documented bound; every other joint and vertex matches."""
    rel = "fbx/assimp_animation_with_skeleton.fbx"
    a = imported(rel)
    assert a.meta["source_influences"] == 6
    clip = a.clips[0]
    t = sample_times(a, clip)
    ref = reference(rel, 0, t)
    world = pose_to_world(a.skeleton, clip.sample(t, loop=False))
    mesh, skin = a.meshes[0], a.skins[0]
    e = np.abs(skin_mesh(skinning_matrices(a.skeleton, world), mesh.positions, skin) - ref["skinned0"]).max()
    e /= mesh.bbox_diagonal()
    assert SKIN_TOL < e < TRUNCATION_BOUND


def test_feature_files_keep_what_they_isolate():
    f = "features/fbx/"
    assert imported(f + "maya_dual_quaternion_7500_ascii.fbx").skins[0].method == "dual_quaternion"
    mb = imported(f + "motionbuilder_sausage_rrss_7700_binary.fbx").skeleton
    assert (mb.inherit_mode == 2).sum() >= 3
    cube = imported(f + "maya_blend_shape_cube_7700_binary.fbx")
    assert cube.meshes[0].num_morphs >= 1 and cube.skins[0].weights[:, 0].min() == 1.0
    shapes = imported(f + "blender440_shape_weight_anim_7400_binary.fbx")
    w = shapes.clips[0].morph_weights
    assert w is not None and np.ptp(w, axis=0).max() > 0.5            # animated shape weights
    # Blender's per-offset weights (a shape key's vertex group, in the channel's FullWeights: "Key"
    # 0, 1, 0.25, 0.75 on four offsets of 2, "Side" 0.5, 1, 0.5, 1): offset x weight, as Blender
    # reads them back (they were applied at full strength: vertices 2 m off)
    m = shapes.meshes[0]
    lengths = {n: set(np.round(np.linalg.norm(d, axis=1), 4)) for n, d in zip(m.morph_names, m.morph_targets)}
    assert lengths == {"Key": {0.0, 0.5, 1.5, 2.0}, "Side": {0.0, 1.0, 2.0}}
    interp = imported(f + "maya_anim_interpolation_7700_binary.fbx").clips[0]
    assert (np.diff(interp.times) == 0).any()                          # constant keys became steps
    node = imported(f + "max2009_cube_anim_6100_binary.fbx")
    assert node.skeleton.num_joints >= 1 and len(node.meshes) == 1


def test_resampling_stays_within_tolerance():
    a = imported("fbx/maya_game_sausage_7500_binary_combined.fbx")
    r = a.meta["resampling"]
    for c in a.clips:
        info = r["clips"][c.name]
        assert info["keys"] == c.num_frames and info["keys"] >= info["curve_keys"]
        assert info["max_error"] <= r["tolerance"] * 1.5


# --------------------------------------------------------------------------- inheritance modes
SRC = "features/fbx/maya_dual_quaternion_7500_ascii.fbx"
J3, J3_BONE = 2256094523648, 2255454040192
FBX_TYPE = {0: 1, 1: 2, 2: 0}   # ufbx inherit mode -> FBX InheritType (RSrs, Rrs, RrSs)


def chain_file(tmp_path, modes, seed):
    """The DQ feature file's joint chain made 5 long, each joint with the given ufbx inherit mode
    and a random non-uniform scale and rotation."""
    txt = asset(SRC).read_text()
    rng = np.random.default_rng(seed)
    i = txt.index(f'Model: {J3}, "Model::joint3"')
    e = txt.index("\t}\n", txt.index("Culling", i)) + 3
    blk, extra, conn, prev = txt[i:e], "", "", J3
    for k in range(len(modes) - 3):
        nid = J3 + 1000 + k
        extra += blk.replace(str(J3), str(nid)).replace("joint3", f"joint{4 + k}")
        conn += f'\tC: "OO",{nid},{prev}\n\tC: "OO",{J3_BONE},{nid}\n'    # a child, sharing joint3's bone attribute
        prev = nid
    txt = txt[:e] + extra + txt[e:]
    txt = txt.replace("Connections:  {\n", "Connections:  {\n" + conn)
    for j, m in enumerate(modes):
        i = txt.index(f'"Model::joint{j + 1}", "LimbNode"')
        e = txt.index("Culling", i)
        b = re.sub(r'\t\t\tP: "Lcl (Rotation|Scaling)".*\n', "", txt[i:e])
        b = re.sub(r'("InheritType", "enum", "", "",)\d', lambda mm: mm.group(1) + str(FBX_TYPE[m]), b)
        r, s = rng.uniform(-90, 90, 3), rng.uniform(0.5, 2.0, 3)
        b = b.replace('\t\t\tP: "lockInfluence',
                      f'\t\t\tP: "Lcl Rotation", "Lcl Rotation", "", "A",{r[0]},{r[1]},{r[2]}\n'
                      f'\t\t\tP: "Lcl Scaling", "Lcl Scaling", "", "A",{s[0]},{s[1]},{s[2]}\n\t\t\tP: "lockInfluence')
        txt = txt[:i] + b + txt[e:]
    p = tmp_path / f"chain_{''.join(map(str, modes))}.fbx"
    p.write_text(txt)
    return p


# every (parent mode, child mode) pair, and ignore-parent-scale chains under componentwise joints
CHAINS = [(0, 2, 1, 1, 0), (0, 1, 2, 0, 1), (0, 2, 2, 1, 2), (0, 0, 1, 2, 1)]


@pytest.mark.parametrize("modes", CHAINS)
def test_mixed_inheritance_matches_ufbx(tmp_path, modes):
    p = chain_file(tmp_path, modes, seed=sum(modes))
    with warnings.catch_warnings():
        warnings.simplefilter("error")         # a differing ufbx inherit_scale_node chain warns
        a = load_fbx(p)
    sk = a.skeleton
    chain = [sk.index(f"joint{k + 1}") for k in range(len(modes))]
    assert sk.inherit_mode[chain].tolist() == list(modes)
    t = np.array([0.0, 1.0])
    ref = reference_evaluate(p, 0, a.meta["clip_starts"][0] + t)
    rw = ref["world"][:, [list(ref["names"]).index(n) for n in sk.names]]
    pose = a.clips[0].sample(t, loop=False)
    for backend in ("auto", "numpy"):
        w = pose_to_world(sk, pose, backend=backend)
        assert world_error(w.astype(np.float64), rw, sk.height()) < 1e-5, backend
    # the package keeps the modes
    out = tmp_path / "c.spu"
    save_package(a, out)
    b = load_package(out)
    assert np.array_equal(b.skeleton.inherit_mode, sk.inherit_mode)
    assert np.array_equal(pose_to_world(b.skeleton, pose), pose_to_world(sk, pose))


def random_skeleton(rng, J=14):
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, J)]
    modes = rng.integers(0, 3, J)
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], parents, rng.normal(size=(J, 3)),
                           qnormalize(rng.normal(size=(J, 4))), rng.uniform(0.5, 2, (J, 3)), inherit_mode=modes)
    return sk


def random_pose(rng, N, J):
    return Pose(rng.normal(size=(N, J, 3)).astype(np.float32), qnormalize(rng.normal(size=(N, J, 4))).astype(np.float32),
                rng.uniform(0.3, 2.5, (N, J, 3)).astype(np.float32))


def test_inherit_kernel_matches_numpy_reference():
    rng = np.random.default_rng(5)
    sk = random_skeleton(rng)
    assert sk.compensates_scale and set(sk.inherit_mode.tolist()) == {0, 1, 2}
    pose = random_pose(rng, 6, sk.num_joints)
    ref = pose_to_world(sk, Pose(*(np.asarray(x, np.float64) for x in pose)), backend="numpy")
    np.testing.assert_allclose(pose_to_world(sk, pose), ref, atol=2e-4 * np.abs(ref).max())


def test_old_scale_compensate_packages_still_load(tmp_path):
    rng = np.random.default_rng(2)
    J = 6
    ssc = np.array([0, 1, 0, 1, 1, 0], bool)
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], [-1, 0, 1, 2, 0, 4], rng.normal(size=(J, 3)),
                           qnormalize(rng.normal(size=(J, 4))), scale_compensate=ssc)
    from skelanim.asset import Asset
    from skelanim.package.assets import skeleton_to_chunk
    _, _, payload = skeleton_to_chunk(sk)
    assert b"scale_compensate" in bytes(payload) and b"inherit_mode" not in bytes(payload)
    save_package(Asset(sk), tmp_path / "s.spu")
    b = load_package(tmp_path / "s.spu").skeleton
    assert b.inherit_mode.tolist() == [0, 1, 0, 1, 1, 0]


def test_gpu_inheritance_matches_cpu():
    ctx = gl_context()
    from skelanim.gpu.pipeline import GpuPipeline
    from skelanim.clip import Clip
    rng = np.random.default_rng(9)
    sk = random_skeleton(rng, 12)
    F = 4
    pose = random_pose(rng, F, sk.num_joints)
    clip = Clip("c", 1.0, pose.translations, pose.rotations, pose.scales)
    gp = GpuPipeline(sk, [clip], ctx=ctx)
    gp.upload_state(np.zeros(F, np.int32), np.arange(F, dtype=np.float32))
    gp.dispatch(orient=False)
    gp.finish()
    cpu = pose_to_world(sk, clip.sample(np.arange(F, dtype=np.float64), loop=False))
    assert np.abs(gp.read_world() - cpu).max() < 1e-4 * max(1.0, np.abs(cpu).max())


# --------------------------------------------------------------------------- skin variants
JOINT1, JOINT2, MESH_NODE = 2256094537568, 2256094532928, 2256094539888


def skin_variant(tmp_path, name, unweighted=0, no_bind_pose=False, move_mesh=False, cluster_on_null=False,
                 blended=False):
    """The DQ feature file with: its first vertices taken out of every cluster, the BindPose object
    removed, the mesh node moved after binding, joint2 made a plain (non-bone) node, or a
    per-vertex blend of linear and DQ skinning (dq weights 0 .. 1 over the vertices)."""
    txt = asset(SRC).read_text()
    if unweighted:
        def drop(m):
            vals = m.group(2).split(",")[unweighted:]
            return f"{m.group(1)}*{len(vals)} {{\n\t\t\ta: {','.join(vals)}"
        txt = re.sub(r"(Indexes: |Weights: )\*44 \{\n\t\t\ta: ([^\n]*)", drop, txt)
    if no_bind_pose:
        i = txt.index('\tPose: 2256168414880')
        e = txt.index("\n\t}\n", txt.index("NbPoseNodes", i)) + 4
        while txt[e:].startswith("\t\t") or txt.count("{", i, e) != txt.count("}", i, e):
            e = txt.index("\n\t}\n", e - 1) + 4
        txt = txt[:i] + txt[e:]
    if move_mesh:
        txt = txt.replace('P: "Lcl Translation", "Lcl Translation", "", "AL7",0,0,0',
                          'P: "Lcl Translation", "Lcl Translation", "", "AL7",0.7,-0.4,1.3', 1)
    if cluster_on_null:
        txt = txt.replace('C: "OO",2255454043840,2256094532928\n', "")     # joint2 loses its bone attribute
    if blended:
        b = np.linspace(0, 1, 44)
        txt = txt.replace('SkinningType: "DualQuaternion"',
                          'SkinningType: "Blend"\n\t\tIndexes: *44 {\n\t\t\ta: ' + ",".join(map(str, range(44)))
                          + '\n\t\t}\n\t\tBlendWeights: *44 {\n\t\t\ta: '
                          + ",".join(f"{x:.6f}" for x in b) + "\n\t\t}")
    p = tmp_path / f"{name}.fbx"
    p.write_text(txt)
    return p


SKIN_VARIANTS = {
    "unweighted_moved": dict(unweighted=3, move_mesh=True),
    "no_bind_pose_null_cluster": dict(no_bind_pose=True, cluster_on_null=True),
    "blended": dict(blended=True),
}


@pytest.mark.parametrize("name", list(SKIN_VARIANTS))
def test_skin_variants_match_ufbx(tmp_path, name):
    p = skin_variant(tmp_path, name, **SKIN_VARIANTS[name])
    a = load_fbx(p)
    mesh, skin = a.meshes[0], a.skins[0]
    opts = SKIN_VARIANTS[name]
    if opts.get("unweighted"):
        j = a.skeleton.index(mesh.name)                  # the mesh node became a joint
        assert (skin.joints[:opts["unweighted"], 0] == j).all() and (skin.weights[:opts["unweighted"], 0] == 1).all()
    if opts.get("cluster_on_null"):
        assert "joint2" in a.skeleton.names and (skin.joints == a.skeleton.index("joint2")).any()
    if opts.get("blended"):
        assert skin.method == "blended" and np.ptp(skin.dq_weights) > 0.9
    t = np.array([0.0, 2.5])
    ref = reference_evaluate(p, 0, a.meta["clip_starts"][0] + t)
    world = pose_to_world(a.skeleton, a.clips[0].sample(t, loop=False))
    got = skin_mesh(skinning_matrices(a.skeleton, world), mesh.positions, skin)
    e = np.abs(got - ref["skinned0"]).max() / mesh.bbox_diagonal()
    assert e < SKIN_TOL, f"{name}: vertices off ufbx by {e:.2e} of the bbox diagonal"


@pytest.mark.parametrize("name", ["dq", "blended"])
def test_gpu_skins_dq_and_blended_as_cpu(tmp_path, name):
    """The GPU skin shader honours Skin.method (DQ, per-vertex blend) and matches the CPU."""
    gl_context()
    from skelanim.bake import bake
    p = asset(SRC) if name == "dq" else skin_variant(tmp_path, name, blended=True)
    a = load_fbx(p)
    assert a.skins[0].method == {"dq": "dual_quaternion", "blended": "blended"}[name]
    t = np.array([0.0, 1.0, 2.5])
    cpu, gpu = bake(a, times=t), bake(a, times=t, backend="gpu")
    ref = reference_evaluate(p, 0, a.meta["clip_starts"][0] + t)["skinned0"]
    d = a.meshes[0].bbox_diagonal()
    assert np.abs(gpu["skinned"] - cpu["skinned"]).max() < 1e-5 * d
    assert np.abs(gpu["skinned"] - ref).max() < SKIN_TOL * d
