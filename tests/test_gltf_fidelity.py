"""glTF import is faithful at every time: skelanim's joints and skinned vertices against an
independent, spec-exact glTF evaluator (tests/gltf_reference.py), at times off the key grid
(k/30 s for 24 fps files, seeded random times, clip ends), for every shared glTF asset and for
small synthesized files that each exercise one rule of the spec."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import asset, all_assets
from gltf_build import GltfBuilder
from gltf_reference import GltfReference
from skelanim.bake import bake
from skelanim.clip import ClipBank
from skelanim.errors import ImporterError, SkelanimError
from skelanim.io import load
from skelanim.offline.gltf import CURVE_TOLERANCE
from skelanim.math import quat_from_axis_angle, trs_to_mat
from skelanim.runtime import pose_to_world, skinning_matrices, skin_lbs

JOINT_TOL = 1e-4      # of the skeleton size (issue 9)
VERTEX_TOL = 1e-3     # of the mesh's bounding-box diagonal


def _draco_decode(ref, ext):
    """Draco attributes of a primitive for the reference: DracoPy is the decoder (no glTF logic)."""
    import DracoPy
    bv = ref.json["bufferViews"][ext["bufferView"]]
    data = ref.buffer(bv["buffer"])[bv.get("byteOffset", 0): bv.get("byteOffset", 0) + bv["byteLength"]]
    m = DracoPy.decode(bytes(data))
    out = {}
    for name, uid in ext["attributes"].items():
        v = np.asarray(m.get_attribute_by_unique_id(uid)["data"])
        out[name] = v.reshape(len(v), -1)
    return out


def _sample_times(c, n_random=8, seed=0):
    """k/30 s for 24 fps clips (k/24 otherwise), seeded random times and the clip's end."""
    step = 1 / 30 if abs(c.fps - 30) > 1 else 1 / 24
    grid = np.arange(0.0, c.duration, step)
    rnd = np.random.default_rng(seed).uniform(0.0, c.duration, n_random)
    return np.concatenate([grid, rnd, [c.duration]])


def _our_vertices(a, c, tau):
    """Every mesh of ``a`` posed at clip-local time ``tau``, morphs on: list of (V, 3)."""
    sk = a.skeleton
    W = pose_to_world(sk, c.sample(np.array([tau]), loop=False))
    mats = skinning_matrices(sk, W)[0]
    if c.morph_weights is not None:
        f0, f1, al = ClipBank([c]).frame_coords(np.zeros(1, np.int64), np.array([tau]), loop=False)
        w = c.morph_weights[f0[0]] + (c.morph_weights[f1[0]] - c.morph_weights[f0[0]]) * al[0]
    else:
        w = a.morph_defaults()
    out = []
    for m, s, sl in zip(a.meshes, a.skins, a.morph_slices()):
        p = m.positions.astype(np.float64)
        if m.num_morphs:
            p = p + np.einsum("m,mvc->vc", w[sl].astype(np.float64), m.morph_targets)
        out.append(skin_lbs(mats[None], p.astype(np.float32), s.joints, s.weights, backend="numpy")[0])
    return out


def compare(path, n_random=8, vertex_times=3, draco=False):
    """Worst joint (position / size, orientation) and vertex (/ bbox diagonal) errors of every clip."""
    a = load(path)
    ref = GltfReference(path)
    sk = a.skeleton
    h = sk.height()
    nodes = a.meta["source_nodes"]
    worst = {"pos": 0.0, "lin": 0.0, "vert": 0.0}
    runs = [(c, a.meta["clip_animations"][i], a.meta["clip_starts"][i]) for i, c in enumerate(a.clips)]
    if not runs:
        runs = [(a.with_rest_clip().clips[0], None, 0.0)]
    for ci, (c, ai, t0) in enumerate(runs):
        taus = _sample_times(c, n_random, seed=ci) if ai is not None else np.array([0.0])
        ours = pose_to_world(sk, c.sample(taus, loop=False)).astype(np.float64)
        pick = set(np.linspace(0, len(taus) - 1, vertex_times).astype(int)) | {len(taus) - 1}
        for k, tau in enumerate(taus):
            state = ref.world_matrices(ai, t0 + tau)
            R = state[0][nodes]
            worst["pos"] = max(worst["pos"], float(np.abs(ours[k, :, :3, 3] - R[:, :3, 3]).max()) / h)
            worst["lin"] = max(worst["lin"], float(np.abs(ours[k, :, :3, :3] - R[:, :3, :3]).max()))
            if k in pick:
                mine = _our_vertices(a, c, tau)
                for (node, mi, pi), v, m in zip(a.meta["source_meshes"], mine, a.meshes):
                    rv = ref.vertices(ai, t0 + tau, node, pi, _draco_decode if draco else None, state=state)
                    worst["vert"] = max(worst["vert"], float(np.abs(v - rv).max()) / m.bbox_diagonal())
    return a, worst


def _assert_faithful(worst):
    assert worst["pos"] < JOINT_TOL, f"joint position error {worst['pos']:.2e} of the skeleton size"
    assert worst["lin"] < JOINT_TOL, f"joint orientation/scale error {worst['lin']:.2e}"
    assert worst["vert"] < VERTEX_TOL, f"skinned vertex error {worst['vert']:.2e} of the bbox diagonal"


@pytest.mark.skipif(not all_assets("gltf"), reason="../shared/assets not found")
@pytest.mark.parametrize("rel", all_assets("gltf"))
def test_shared_assets_match_spec_evaluation_off_grid(rel):
    a, worst = compare(asset(rel), n_random=6, vertex_times=2)
    print(f"{rel}: joints {worst['pos']:.2e} of size, orientation {worst['lin']:.2e}, vertices {worst['vert']:.2e}")
    _assert_faithful(worst)


def test_fox_run_keeps_its_own_key_times():
    """Fox's Run has keys 0.042-0.2 s apart (not a 24 fps grid): the clip keeps exactly those."""
    p = asset("gltf/Fox.glb")
    a = load(p)
    ref = GltfReference(p)
    ci = [c.name for c in a.clips].index("Run")
    an = ref.json["animations"][a.meta["clip_animations"][ci]]
    keys = np.unique(np.concatenate([ref.accessor(s["input"])[:, 0] for s in an["samplers"]]))
    c = a.clips[ci]
    assert not c.uniform
    np.testing.assert_allclose(c.times, keys - keys[0], atol=1e-6)
    assert c.duration == pytest.approx(1.158, abs=5e-4)            # assets README


# ----------------------------------------------------------------------------- synthesized files
def _chain(g, n=3, length=1.0, root_t=(0, 0, 0)):
    """Joints 0..n-1 along +Y; returns node indices."""
    out = [g.node(name="j0", translation=list(root_t))]
    for k in range(1, n):
        out.append(g.node(parent=out[-1], name=f"j{k}", translation=[0, length, 0]))
    return out


def _strip(n_rows=6, height=2.0, width=0.4):
    """A vertical ribbon of quads from y=0 to y=height: positions (V, 3), triangles (T*3,)."""
    ys = np.linspace(0, height, n_rows)
    P = np.array([[x, y, 0.1 * np.sin(3 * y)] for y in ys for x in (-width / 2, width / 2)], np.float32)
    tri = []
    for r in range(n_rows - 1):
        a, b, c, d = 2 * r, 2 * r + 1, 2 * r + 2, 2 * r + 3
        tri += [a, b, c, b, d, c]
    return P, np.array(tri, np.uint16)


def _skin_weights(P, n_joints=3, length=1.0):
    """Two influences per vertex blending the joints below and above it."""
    u = np.clip(P[:, 1] / length, 0, n_joints - 1 - 1e-6)
    j0 = np.floor(u).astype(np.uint16)
    f = (u - j0).astype(np.float32)
    J = np.stack([j0, np.minimum(j0 + 1, n_joints - 1), np.zeros_like(j0), np.zeros_like(j0)], 1)
    W = np.stack([1 - f, f, np.zeros_like(f), np.zeros_like(f)], 1)
    return J.astype(np.uint16), W.astype(np.float32)


def _rest_ibm(ts):
    return np.stack([np.linalg.inv(trs_to_mat(np.array(t, float), np.array([0, 0, 0, 1.0]), np.ones(3))) for t in ts])


def _skinned_character(g, ibm=True):
    js = _chain(g)
    P, idx = _strip()
    J, W = _skin_weights(P)
    attrs = {"POSITION": g.accessor(P), "JOINTS_0": g.accessor(J, 5123), "WEIGHTS_0": g.accessor(W)}
    prim = {"attributes": attrs, "indices": g.accessor(idx, 5123)}
    ibm = _rest_ibm([[0, 0, 0], [0, 1, 0], [0, 2, 0]]) if ibm else None    # None: identity (spec)
    sk = g.skin(js, ibm)
    return js, P, prim, sk


def _q(axis, deg):
    return quat_from_axis_angle(np.array(axis, float), np.radians(np.asarray(deg, float)))


def test_nonuniform_keys_and_late_first_key(tmp_path):
    g = GltfBuilder()
    js, P, prim, sk = _skinned_character(g)
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    # channels with their own, non-uniform key times; the translation starts late (0.3 s)
    g.animation("wave", [
        (js[1], "rotation", [0.1, 0.17, 0.55, 0.6, 1.4], _q([0, 0, 1], [0, 35, -20, 60, 5]), "LINEAR"),
        (js[2], "rotation", [0.1, 0.9, 1.0], _q([1, 0, 0], [10, -80, 45]), "LINEAR"),
        (js[0], "translation", [0.3, 0.31, 1.2], [[0, 0, 0], [0.2, 0, 0], [0, 0.5, 0.3]], "LINEAR"),
        (js[2], "scale", [0.1, 0.7, 1.4], [[1, 1, 1], [1.5, 0.8, 1], [1, 1, 1]], "LINEAR"),
    ])
    p = g.save(tmp_path / "nonuniform.gltf")
    a, worst = compare(p, n_random=40, vertex_times=6)
    _assert_faithful(worst)
    assert worst["pos"] < 2e-6                     # LINEAR is exact (float32 storage only)
    c = a.clips[0]
    keys = np.unique(np.float32([0.1, 0.17, 0.55, 0.6, 1.4, 0.9, 1.0, 0.3, 0.31, 1.2, 0.7]).astype(float))
    assert not c.uniform and a.meta["clip_starts"][0] == pytest.approx(0.1)
    np.testing.assert_allclose(c.times, keys - keys[0], atol=1e-7)


def test_uniform_keys_keep_the_fast_path(tmp_path):
    g = GltfBuilder()
    js, P, prim, sk = _skinned_character(g)
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    t = np.arange(13) / 24
    g.animation("even", [(js[1], "rotation", t, _q([0, 0, 1], 40 * np.sin(t * 9)), "LINEAR"),
                         (js[0], "translation", t[::4], np.c_[t[::4], 0 * t[::4], 0 * t[::4]], "LINEAR")])
    p = g.save(tmp_path / "uniform.glb", glb=True)
    a, worst = compare(p, n_random=20)
    _assert_faithful(worst)
    c = a.clips[0]
    assert c.uniform and c.fps == 24.0 and c.num_frames == 13


def test_step_is_exact_on_both_sides_of_each_key(tmp_path):
    g = GltfBuilder()
    js, P, prim, sk = _skinned_character(g)
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    st = [0.0, 0.25, 0.8, 1.0]
    g.animation("steps", [
        (js[1], "rotation", st, _q([0, 0, 1], [0, 50, -30, 10]), "STEP"),
        (js[0], "translation", st, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 1]], "STEP"),
        (js[2], "rotation", [0.0, 0.5, 0.9, 1.0], _q([1, 0, 0], [0, 40, 70, 90]), "LINEAR"),
        (js[2], "translation", [0.0, 0.8], [[0, 1, 0], [0, 1.5, 0]], "STEP"),     # evaluated between its keys
    ])
    p = g.save(tmp_path / "step.gltf")
    a, worst = compare(p, n_random=30)
    _assert_faithful(worst)
    c = a.clips[0]
    ref = GltfReference(p)
    sk_ = a.skeleton
    eps = 1e-5
    taus = np.array([k + d for k in st[1:-1] for d in (-eps, 0.0, eps)])
    ours = pose_to_world(sk_, c.sample(taus, loop=False))
    for k, tau in enumerate(taus):
        R = ref.world_matrices(0, tau)[0][a.meta["source_nodes"]]
        assert np.abs(ours[k, :, :3, 3] - R[:, :3, 3]).max() < 1e-4 * sk_.height(), tau
    # a step is two keys at one time, and the later one wins at that instant
    assert (np.diff(c.times) == 0).sum() == 3          # at 0.25, 0.8 and the last key, 1.0
    T = c.sample([0.25 - eps, 0.25], loop=False).translations[:, sk_.names.index("j0")]
    np.testing.assert_allclose(T, [[0, 0, 0], [1, 0, 0]], atol=1e-6)


def _cubic_file(tmp_path):
    g = GltfBuilder()
    js, P, prim, sk = _skinned_character(g)
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    tk = np.array([0.0, 0.4, 0.5, 1.3])
    q = _q([0, 0, 1], [0, 70, 20, 110])
    qt = np.array([[0, 0, 2.0, -1.0], [0, 0, -3.0, 0.5], [0, 0, 1.5, 0], [0, 0, 0.4, 0.2]])
    rot = np.stack([qt, q, -0.5 * qt], 1)                        # in-tangent, value, out-tangent
    T = np.array([[0, 0, 0], [0.5, 0.2, 0], [0.1, -0.3, 0.4], [0, 0, 0]])
    Tt = np.array([[2, 0, 0], [-1, 3, 0], [0, 0, -4], [1, 1, 1]], float)
    tra = np.stack([Tt, T, Tt * 0.7], 1)
    S = np.array([[1, 1, 1], [1.4, 1, 0.8], [1, 1, 1], [0.7, 0.7, 0.7]])
    sca = np.stack([np.zeros((4, 3)), S, np.ones((4, 3))], 1)
    g.animation("curves", [(js[1], "rotation", tk, rot, "CUBICSPLINE"),
                           (js[0], "translation", tk + 0.2, tra, "CUBICSPLINE"),
                           (js[2], "scale", tk, sca, "CUBICSPLINE"),
                           (js[2], "rotation", [0, 0.33, 1.1], _q([1, 0, 0], [0, 30, -40]), "LINEAR")])
    return g.save(tmp_path / "cubic.gltf")


def test_cubicspline_tangents_resampled_within_tolerance(tmp_path):
    """Hermite curves with tangents scaled by the key interval: rows are placed until the
    reconstruction is within 1e-4 of the length scale (the FBX importer's rule: joint positions, and
    axes measured at a tenth of the length scale); measured at 120 random times."""
    p = _cubic_file(tmp_path)
    a, worst = compare(p, n_random=120, vertex_times=8)
    print(f"CUBICSPLINE: joints {worst['pos']:.2e} of size, orientation {worst['lin']:.2e}, "
          f"vertices {worst['vert']:.2e}, {a.clips[0].num_frames} rows")
    assert worst["pos"] < 1.05 * CURVE_TOLERANCE             # the stated tolerance (docs/fidelity.md)
    assert 0.1 * worst["lin"] < 1.05 * CURVE_TOLERANCE       # a point at a tenth of the length scale
    assert worst["vert"] < VERTEX_TOL
    assert a.clips[0].num_frames < 400                       # 1413 with the old 1e-5 per-channel bound


def test_cubicspline_tangents_matter(tmp_path):
    """The same keys with zero tangents give a different curve: the tangents are read, scaled by
    the interval (a test that would pass with tangents ignored would be worthless)."""
    p = _cubic_file(tmp_path)
    a = load(p)
    ref = GltfReference(p)
    j = a.skeleton.names.index("j1")
    r = a.clips[0].sample([0.2], loop=False).rotations[0, j].astype(float)
    an = ref.json["animations"][0]
    exact = ref.sampler_value(an, 0, "rotation", 0.2)
    vals = ref.accessor(an["samplers"][0]["output"]).reshape(4, 3, 4)[:, 1]
    s = 0.5
    h = (2 * s**3 - 3 * s**2 + 1) * vals[0] + (-2 * s**3 + 3 * s**2) * vals[1]
    flat = h / np.linalg.norm(h)                 # zero tangents
    angle = lambda x, y: 2 * np.arccos(min(1.0, abs(np.dot(x, y)) / np.linalg.norm(x) / np.linalg.norm(y)))
    assert angle(r, exact) < 1e-5
    assert angle(r, flat) > 1e-2


def _morph_file(tmp_path, interp="LINEAR"):
    g = GltfBuilder()
    js, P, prim, sk = _skinned_character(g)
    V = len(P)
    d0 = np.zeros((V, 3), np.float32); d0[:, 2] = 0.3 * P[:, 1]          # bulge along z
    n0 = np.zeros((V, 3), np.float32); n0[:, 0] = 0.1
    idx = [1, 4, 7]
    d1 = np.array([[0.0, 0.2, 0.0]] * 3, np.float32)                      # sparse: three vertices move up
    targets = [{"POSITION": g.accessor(d0), "NORMAL": g.accessor(n0)},
               {"POSITION": g.accessor(np.zeros((V, 3), np.float32), sparse=(idx, d1))}]
    prim2 = dict(prim, targets=targets)
    P2 = P + np.float32([0.5, 0, 0])
    prim_b = {"attributes": dict(prim["attributes"], POSITION=g.accessor(P2)), "indices": prim["indices"],
              "targets": [{"POSITION": g.accessor(d0 * 0.5)}, {"POSITION": g.accessor(-d0)}]}
    m = g.mesh([prim2, prim_b], weights=[0.25, 0.0], extras={"targetNames": ["bulge", "lift"]})
    node = g.node(name="body", mesh=m, skin=sk, weights=[0.5, 0.1])
    tw = [0.0, 0.3, 0.7, 1.0]
    w = np.array([[0, 0], [1, 0.2], [0.3, 1.0], [0, 0]], float)
    if interp == "CUBICSPLINE":
        wt = np.stack([np.full((4, 2), 1.5), w, np.full((4, 2), -2.0)], 1)
        ch = (node, "weights", tw, wt, interp)
    else:
        ch = (node, "weights", tw, w, interp)
    g.animation("morph", [ch, (js[1], "rotation", [0.0, 1.0], _q([0, 0, 1], [0, 45]), "LINEAR")])
    g.animation("bones only", [(js[1], "rotation", [0.0, 0.5], _q([0, 0, 1], [0, -30]), "LINEAR")])
    return g.save(tmp_path / f"morph_{interp}.gltf")


@pytest.mark.parametrize("interp", ["LINEAR", "STEP", "CUBICSPLINE"])
def test_morph_targets_and_animated_weights(tmp_path, interp):
    p = _morph_file(tmp_path, interp)
    a, worst = compare(p, n_random=25, vertex_times=10)
    _assert_faithful(worst)
    if interp != "CUBICSPLINE":
        assert worst["vert"] < 1e-5                # LINEAR / STEP weights are exact
    assert [m.num_morphs for m in a.meshes] == [2, 2] and a.num_morphs == 4
    assert a.meshes[0].morph_names == ("bulge", "lift")
    np.testing.assert_allclose(a.morph_defaults(), [0.5, 0.1, 0.5, 0.1])        # node weights win over mesh
    assert a.meshes[0].morph_normals is not None and a.meshes[1].morph_normals is None
    morph, bones = a.clips
    assert morph.morph_weights.shape == (morph.num_frames, 4) and bones.morph_weights is None
    # the sparse target moved exactly its three vertices
    d = a.meshes[0].morph_targets[1]
    assert set(np.nonzero(np.abs(d).sum(1))[0]) == {1, 4, 7}
    # and the runtime's own morph + skinning (bake) shows the same vertices as the reference
    ref = GltfReference(p)
    taus = np.array([0.0, 0.21, 0.5, 0.83, 1.0])
    baked = bake(a, clip="morph", times=taus)
    node = a.meta["source_meshes"][0][0]
    for k, tau in enumerate(taus):
        state = ref.world_matrices(0, tau)
        rv = np.concatenate([ref.vertices(0, tau, node, pi, state=state) for pi in (0, 1)])
        assert np.abs(baked["skinned"][k] - rv).max() < VERTEX_TOL * a.meshes[0].bbox_diagonal(), tau


def test_two_skins_each_with_its_own_joints_and_binds(tmp_path):
    """Two meshes, each skinned to its own skin; the skins share joint j1 with different inverse binds."""
    g = GltfBuilder()
    js = _chain(g, 4)
    P, idx = _strip(8, 3.0)
    J, W = _skin_weights(P, 4)
    # skin A: joints j0, j1 (remapped indices 0..1), rest binds
    ja = np.minimum(J, 1)
    prim_a = {"attributes": {"POSITION": g.accessor(P[:8]), "JOINTS_0": g.accessor(ja[:8], 5123),
                             "WEIGHTS_0": g.accessor(W[:8])}, "indices": g.accessor(np.array([0, 1, 2, 1, 3, 2, 2, 3, 4], np.uint16), 5123)}
    ska = g.skin([js[0], js[1]], _rest_ibm([[0, 0, 0], [0, 1, 0]]))
    # skin B: joints j3, j1, j2 in that order, j1 bound at a different place (bind pose moved by 0.5 in x)
    remap = {1: 1, 2: 2, 3: 0, 0: 1}
    jb = np.vectorize(remap.get)(J).astype(np.uint16)
    ibm_b = _rest_ibm([[0, 3, 0], [0.5, 1, 0], [0, 2, 0]])
    skb = g.skin([js[3], js[1], js[2]], ibm_b)
    prim_b = {"attributes": {"POSITION": g.accessor(P + np.float32([0.5, 0, 0])), "JOINTS_0": g.accessor(jb, 5123),
                             "WEIGHTS_0": g.accessor(W)}, "indices": g.accessor(idx, 5123)}
    g.node(name="a", mesh=g.mesh([prim_a]), skin=ska)
    g.node(name="b", mesh=g.mesh([prim_b]), skin=skb)
    g.animation("bend", [(js[1], "rotation", [0, 0.5, 1], _q([0, 0, 1], [0, 40, -25]), "LINEAR"),
                         (js[2], "rotation", [0, 0.6, 1], _q([1, 0, 0], [0, 30, 60]), "LINEAR"),
                         (js[3], "translation", [0, 1], [[0, 1, 0], [0.3, 1.2, 0]], "LINEAR")])
    p = g.save(tmp_path / "two_skins.gltf")
    a, worst = compare(p, n_random=20, vertex_times=6)
    _assert_faithful(worst)
    assert "j1@skin1" in a.skeleton.names          # the second bind of j1
    sb = a.skins[1]
    used = {a.skeleton.names[j] for j in np.unique(sb.joints[sb.weights > 0])}
    assert used <= {"j1@skin1", "j2", "j3"}


def _robot_arm(g, animate=True):
    """A base, two arm segments and a tool: meshes on nodes, no skin."""
    box, bidx = _strip(2, 0.5, 0.3)
    mesh = lambda: g.mesh([{"attributes": {"POSITION": g.accessor(box)}, "indices": g.accessor(bidx, 5123)}])
    base = g.node(name="base", mesh=mesh(), translation=[0, 0, 0], scale=[2, 1, 1])
    arm1 = g.node(parent=base, name="arm1", mesh=mesh(), translation=[0, 0.5, 0])
    arm2 = g.node(parent=arm1, name="arm2", mesh=mesh(), translation=[0, 0.5, 0], rotation=_q([0, 0, 1], 10).tolist())
    g.node(parent=arm2, name="tool", mesh=mesh(),
           matrix=trs_to_mat(np.array([0.1, 0.5, 0]), _q([1, 0, 0], 30), np.array([0.5, 0.5, 0.5])).T.ravel().tolist())
    g.node(name="unrelated empty")
    if animate:
        g.animation("swing", [(arm1, "rotation", [0, 0.5, 1.5], _q([0, 0, 1], [0, 60, -30]), "LINEAR"),
                              (arm2, "translation", [0, 0.7, 1.0], [[0, 0.5, 0], [0.2, 0.6, 0], [0, 0.5, 0]], "STEP"),
                              (base, "rotation", [0.2, 1.2], _q([0, 1, 0], [0, 90]), "LINEAR")])


def test_node_animation_without_a_skin(tmp_path):
    g = GltfBuilder()
    _robot_arm(g)
    p = g.save(tmp_path / "arm.glb", glb=True)
    a, worst = compare(p, n_random=20, vertex_times=6)
    _assert_faithful(worst)
    assert set(a.skeleton.names) == {"base", "arm1", "arm2", "tool"}
    assert len(a.meshes) == 4 and all((s.weights[:, 0] == 1).all() for s in a.skins)
    d = bake(a, times=[0.0, 0.9])                  # every command works on it
    assert d["world"].shape == (2, 4, 4, 4)


def test_static_model_is_valid_and_bakes_its_rest_pose(tmp_path):
    g = GltfBuilder()
    _robot_arm(g, animate=False)
    js, P, prim, sk = _skinned_character(g, ibm=False)
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    p = g.save(tmp_path / "static.gltf")
    a, worst = compare(p)
    _assert_faithful(worst)
    assert a.clips == []
    ref = GltfReference(p)
    d = bake(a)
    np.testing.assert_allclose(d["world"][0], ref.world_matrices(None, 0.0)[0][a.meta["source_nodes"]], atol=1e-5)
    out = tmp_path / "static.npz"
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "bake", p, "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert np.load(out)["world"].shape[0] == 1


def test_draco_compressed_mesh_is_decoded(tmp_path):
    DracoPy = pytest.importorskip("DracoPy", reason="DracoPy is a dependency (pip install DracoPy)")
    g = GltfBuilder()
    js = _chain(g)
    P, idx = _strip(10)
    J, W = _skin_weights(P)
    buf = DracoPy.encode(P, idx.reshape(-1, 3).astype(np.uint32), quantization_bits=16, preserve_order=True,
                         generic_attributes={5: J.astype(np.uint16), 6: W})
    dec = DracoPy.decode(buf)
    uid = {a["attribute_type"]: a["unique_id"] for a in dec.attributes if a["attribute_type"] == 0}
    V = len(dec.points)
    view = g.view(buf)
    acc = lambda ct, typ: (g.doc["accessors"].append({"componentType": ct, "count": V, "type": typ}),
                           len(g.doc["accessors"]) - 1)[1]
    prim = {"attributes": {"POSITION": acc(5126, "VEC3"), "JOINTS_0": acc(5123, "VEC4"), "WEIGHTS_0": acc(5126, "VEC4")},
            "indices": (g.doc["accessors"].append({"componentType": 5125, "count": len(idx), "type": "SCALAR"}),
                        len(g.doc["accessors"]) - 1)[1],
            "extensions": {"KHR_draco_mesh_compression": {"bufferView": view, "attributes": {
                "POSITION": uid[0], "JOINTS_0": 5, "WEIGHTS_0": 6}}}}
    sk = g.skin(js, _rest_ibm([[0, 0, 0], [0, 1, 0], [0, 2, 0]]))
    g.node(name="body", mesh=g.mesh([prim]), skin=sk)
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    g.animation("bend", [(js[1], "rotation", [0, 1], _q([0, 0, 1], [0, 60]), "LINEAR")])
    p = g.save(tmp_path / "draco.glb", glb=True)
    a, worst = compare(p, draco=True)
    _assert_faithful(worst)
    m = a.meshes[0]
    assert m.bbox_diagonal() == pytest.approx(np.linalg.norm(P.max(0) - P.min(0)), rel=1e-3)   # not one point
    np.testing.assert_allclose(m.positions, P, atol=1e-4)                # preserve_order: same vertices


def test_unsupported_required_extension_is_refused(tmp_path):
    g = GltfBuilder()
    _robot_arm(g)
    g.doc["extensionsUsed"] = ["KHR_texture_transform", "EXT_future_geometry"]
    g.doc["extensionsRequired"] = ["KHR_texture_transform", "EXT_future_geometry"]
    p = g.save(tmp_path / "ext.gltf")
    with pytest.raises(ImporterError, match="EXT_future_geometry.*does not support") as ei:
        load(p)
    assert str(p) in str(ei.value) and "KHR_texture_transform," not in str(ei.value).split("(supported")[0]
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "info", p], capture_output=True, text=True)
    assert r.returncode == 2 and "skelanim: error:" in r.stderr and "EXT_future_geometry" in r.stderr
    assert "Traceback" not in r.stderr


def test_quantized_positions(tmp_path):
    """KHR_mesh_quantization: normalized int16 positions, dequantized by the node's scale."""
    g = GltfBuilder()
    P, idx = _strip(4, 1.0)
    q = np.round(P / 2.0 * 32767).astype(np.int16)
    node = g.node(name="part", scale=[2, 2, 2], translation=[0, 1, 0],
                  mesh=g.mesh([{"attributes": {"POSITION": g.accessor(q, 5122, normalized=True)},
                                "indices": g.accessor(idx, 5123)}]))
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    g.animation("spin", [(node, "rotation", [0, 1], _q([0, 1, 0], [0, 90]), "LINEAR")])
    p = g.save(tmp_path / "quant.gltf")
    a, worst = compare(p)
    _assert_faithful(worst)


def _bad(tmp_path, mutate):
    g = GltfBuilder()
    _robot_arm(g)
    mutate(g)
    return g.save(tmp_path / "bad.gltf")


def test_sampler_count_errors_are_clear(tmp_path):
    def short_output(g):
        s = g.doc["animations"][0]["samplers"][0]
        g.doc["accessors"][s["output"]]["count"] -= 1
    with pytest.raises(ImporterError, match=r"3 key times need 3 output values"):
        load(_bad(tmp_path, short_output))

    def cubic_wrong(g):
        g.doc["animations"][0]["samplers"][0]["interpolation"] = "CUBICSPLINE"
    with pytest.raises(ImporterError, match=r"need 9 output values .*in-tangent, value, out-tangent"):
        load(_bad(tmp_path, cubic_wrong))

    def unknown(g):
        g.doc["animations"][0]["samplers"][0]["interpolation"] = "BEZIER"
    with pytest.raises(ImporterError, match="unknown interpolation 'BEZIER'"):
        load(_bad(tmp_path, unknown))


def test_texture_transform_from_the_extension_readme(tmp_path):
    """KHR_texture_transform's own example: offset [0, 1], rotation pi/2, scale [0.5, 0.5] "utilizes
    only the lower left quadrant of the source image, rotated clockwise 90 degrees" (UV origin at the
    top-left): the unit square's corners land on that quadrant's corners."""
    g = GltfBuilder()
    P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    prim = {"attributes": {"POSITION": g.accessor(P), "TEXCOORD_1": g.accessor(uv)},
            "indices": g.accessor(np.array([0, 1, 2, 1, 3, 2], np.uint16), 5123), "material": 0}
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 1, "extensions": {
        "KHR_texture_transform": {"offset": [0, 1], "rotation": 1.57079632679, "scale": [0.5, 0.5]}}}}}]
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_texture_transform"]
    g.node(name="quad", mesh=g.mesh([prim]))
    a = load(g.save(tmp_path / "tt.gltf"))
    np.testing.assert_allclose(a.meshes[0].uvs, [[0, 1], [0, 0.5], [0.5, 1], [0.5, 0.5]], atol=1e-6)


def test_node_cycle_is_refused(tmp_path):
    def cycle(g):
        g.doc["nodes"][3].setdefault("children", []).append(1)     # tool -> arm1 -> arm2 -> tool
        g.doc["nodes"][0]["children"].remove(1)
    with pytest.raises(SkelanimError, match="cycle|two parents"):
        load(_bad(tmp_path, cycle))


def test_fps_resampling_keeps_the_clip_end():
    # --fps gives keys every 1/fps and a last key at the clip's end (as for BVH and FBX): never a
    # pose held past the end (a 0.708 s walk at 10 fps was 0.8 s) nor a clip cut short (it was 0.7 s)
    a = load(asset("gltf/Fox.glb"))
    r = load(asset("gltf/Fox.glb"), fps=10)
    for c, d in zip(a.clips, r.clips):
        assert d.fps == 10 and d.duration == pytest.approx(c.duration, abs=1e-6)
        t = d.frame_times()
        n = int(np.floor(c.duration * 10 + 1e-6))
        np.testing.assert_allclose(t[:n + 1], np.arange(n + 1) / 10, atol=1e-9)
        assert d.uniform == (len(t) == n + 1)
        for x, y in zip(c.sample(t, loop=False), d.sample(t, loop=False)):
            np.testing.assert_allclose(y, x, atol=1e-6)
