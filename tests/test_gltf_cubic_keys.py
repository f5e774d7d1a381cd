"""glTF CUBICSPLINE clips keep the keys lerp / slerp needs to follow the curves within the FBX
importer's tolerance (1e-4 of the length scale, docs/fidelity.md), checked against an evaluator
written here from the glTF 2.0 specification (Appendix C: cubic Hermite spline, tangents scaled by
the key interval, rotations normalized after the spline; a channel holds its first value before
its first key and its last after its last), on the file's own (float32) numbers:

- a small synthesized file (Khronos-validator clean): four nodes, translation, rotation and scale
  CUBICSPLINE channels with non-trivial tangents on different, non-uniform key times, the clip
  starting at 0.4 s; joint world positions and axes at random times, at every source key and
  halfway between, and at both ends, within the tolerance;
- one translation curve in closed form: the key count is within 20 % of the fewest keys any
  interpolating polyline needs for that bound (the old per-channel 1e-5 bound with halving kept
  several times more).
"""
import numpy as np
import pytest

from gltf_build import GltfBuilder
from test_export import validate
from test_fbx_keys import fewest_keys
from skelanim.io import load
from skelanim.offline.fbx import TOLERANCE as FBX_TOLERANCE
from skelanim.offline.gltf import CURVE_TOLERANCE
from skelanim.runtime import pose_to_world

DOCUMENTED = 1e-4           # docs/fidelity.md: joints within 1e-4 of the length scale (FBX's too)
AXIS_REACH = 0.1            # joint axes are measured at a tenth of the length scale, as for FBX
f32 = lambda x: np.asarray(np.asarray(x, np.float32), np.float64)    # what the file holds


def test_the_tolerance_is_the_documented_one_and_fbx_s():
    assert CURVE_TOLERANCE == DOCUMENTED == FBX_TOLERANCE


# ------------------------------------------------------------------ the spec's evaluation
def hermite(times, keys, t, rotation=False):
    """glTF 2.0 Appendix C at time t: ``keys`` (n, 3, C) = in-tangent, value, out-tangent per key."""
    if t <= times[0]:
        v = keys[0, 1]
    elif t >= times[-1]:
        v = keys[-1, 1]
    else:
        k = max(i for i in range(len(times) - 1) if times[i] <= t)
        td = times[k + 1] - times[k]
        s = (t - times[k]) / td
        v = ((2 * s**3 - 3 * s**2 + 1) * keys[k, 1] + td * (s**3 - 2 * s**2 + s) * keys[k, 2]
             + (-2 * s**3 + 3 * s**2) * keys[k + 1, 1] + td * (s**3 - s**2) * keys[k + 1, 0])
    return v / np.linalg.norm(v) if rotation else v


def quat_mat(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def spec_world(nodes, channels, t):
    """World matrices {node: (4, 4)} at source time t: local = T · R · S, world = parent · local."""
    out = {}
    for i, nd in enumerate(nodes):
        trs = {"translation": np.array(nd.get("translation", [0, 0, 0]), float),
               "rotation": np.array(nd.get("rotation", [0, 0, 0, 1]), float),
               "scale": np.array(nd.get("scale", [1, 1, 1]), float)}
        for node, path, times, keys in channels:
            if node == i:
                trs[path] = hermite(times, keys, t, path == "rotation")
        L = np.eye(4)
        L[:3, :3] = quat_mat(trs["rotation"]) * trs["scale"][None, :]
        L[:3, 3] = trs["translation"]
        out[i] = L if nd["parent"] < 0 else out[nd["parent"]] @ L
    return out


def world_error(ours, ref, size):
    """Per time: joint distance and axis-tip displacement at AXIS_REACH · size, in units of size."""
    ep = np.linalg.norm(ours[..., :3, 3] - ref[..., :3, 3], axis=-1).max(-1) / size
    m = np.maximum(np.linalg.norm(ref[..., :3, :3], axis=-2).max(-1), 1.0)
    er = AXIS_REACH * (np.linalg.norm(ours[..., :3, :3] - ref[..., :3, :3], axis=-2).max(-1) / m).max(-1)
    return np.maximum(ep, er)


# ------------------------------------------------------------------ the synthesized file
NODES = [{"name": "root", "parent": -1, "translation": [0.0, 0.9, 0.0]},
         {"name": "spine", "parent": 0, "translation": [0.0, 0.5, 0.0]},
         {"name": "arm", "parent": 1, "translation": [0.4, 0.1, 0.0], "rotation": [0, 0, 0.2588190451, 0.9659258263]},
         {"name": "hand", "parent": 2, "translation": [0.35, 0.0, 0.05]}]


def _axis(axis, deg):
    a = np.radians(deg) / 2
    return np.concatenate([np.asarray(axis, float) / np.linalg.norm(axis) * np.sin(a), [np.cos(a)]])


def cubic_channels():
    """(node, path, key times, keys (n, 3, C)) with tangents that bend each curve between keys."""
    tt = f32([0.5, 0.62, 1.1, 1.3, 2.05])                        # translation of root
    vt = np.array([[0, 0.9, 0], [0.1, 0.95, 0.02], [0.25, 0.85, -0.05], [0.2, 0.92, 0.0], [0, 0.9, 0]])
    at = np.array([[0.5, 0, 0], [1.2, 0.6, 0.3], [-0.4, -0.8, 0.2], [0.3, 0.5, -0.6], [-0.2, 0, 0.1]])
    tr = np.stack([at, vt, -0.7 * at], 1)
    tq = f32([0.4, 0.9, 1.0, 1.75])                               # rotation of spine (a late first key)
    vq = np.array([_axis([0, 0, 1], 0), _axis([1, 0, 1], 35), _axis([0, 1, 0.3], -20), _axis([0, 0, 1], 10)])
    aq = np.array([[0.3, 0, 0.5, 0], [0.8, -0.4, 1.1, -0.2], [-1.5, 0.6, 0.2, 0.1], [0, 0.2, -0.4, 0]])
    rq = np.stack([aq, vq, 0.6 * aq + 0.1], 1)
    tq2 = f32([0.45, 0.8, 1.6, 2.2])                              # rotation of arm, ends last
    vq2 = np.array([_axis([0, 0, 1], 30), _axis([0, 1, 1], 80), _axis([1, 0, 0], 45), _axis([0, 0, 1], 30)])
    aq2 = np.array([[0, 0, 1.0, 0], [1.0, 2.0, -0.5, 0.3], [0.4, -1.2, 0.9, 0], [0.2, 0, 0, 0]])
    rq2 = np.stack([aq2, vq2, -aq2], 1)
    ts = f32([0.7, 1.2, 1.9, 2.2])                                # scale of hand
    vs = np.array([[1, 1, 1], [1.3, 0.8, 1.1], [0.9, 1.2, 1.0], [1, 1, 1]])
    as_ = np.array([[0.5, -0.5, 0.0], [1.5, 0.4, -0.8], [-0.6, 0.9, 0.3], [0, 0, 0]])
    sc = np.stack([as_, vs, 0.5 * as_], 1)
    return [(0, "translation", tt, f32(tr)), (1, "rotation", tq, f32(rq)), (2, "rotation", tq2, f32(rq2)),
            (3, "scale", ts, f32(sc))]


def write_file(path, channels, nodes=NODES):
    g = GltfBuilder()
    ids = []
    for nd in nodes:
        kw = {k: v for k, v in nd.items() if k != "parent"}
        ids.append(g.node(parent=None if nd["parent"] < 0 else ids[nd["parent"]], **kw))
    g.animation("curves", [(ids[n], p, t, k, "CUBICSPLINE") for n, p, t, k in channels])
    return g.save(path, glb=True)


def size_of(nodes):
    p = np.array([spec_world(nodes, [], 0.0)[i][:3, 3] for i in range(len(nodes))])
    return float(np.linalg.norm(p.max(0) - p.min(0)))


def test_synthesized_cubic_clip_within_tolerance_at_any_time(tmp_path):
    ch = cubic_channels()
    p = write_file(tmp_path / "cubic.glb", ch)
    rep = validate(p)                                              # Khronos glTF-Validator: no errors
    assert rep["info"]["animationCount"] == 1
    a = load(p)
    c, t0 = a.clips[0], a.meta["clip_starts"][0]
    assert t0 == pytest.approx(0.4) and c.duration == pytest.approx(2.2 - 0.4, abs=1e-6)
    size = size_of(NODES)
    nodes = a.meta["source_nodes"]
    assert sorted(nodes) == [0, 1, 2, 3]
    keys = np.unique(np.concatenate([t for _, _, t, _ in ch]))
    rng = np.random.default_rng(7)
    tt = np.concatenate([rng.uniform(0, c.duration, 300), keys - t0, (keys[1:] + keys[:-1]) / 2 - t0,
                         [0.0, c.duration]])
    tt = np.clip(tt, 0, c.duration)
    ours = pose_to_world(a.skeleton, c.sample(tt, loop=False)).astype(np.float64)
    ref = np.array([[spec_world(NODES, ch, t0 + t)[n] for n in nodes] for t in tt])
    e = world_error(ours, ref, size)
    print(f"CUBICSPLINE file: {c.num_frames} keys, worst {e.max():.2e} of the length scale at t = {tt[e.argmax()]:.4f}")
    assert e.max() <= 1.05 * DOCUMENTED, f"{e.max():.2e} of the length scale at t = {tt[e.argmax()]:.5f}"
    # both ends exactly: the first and the last pose of the curves
    assert e[-2] <= DOCUMENTED and e[-1] <= DOCUMENTED
    # the curves are followed, not just their keys: lerp between the source keys alone misses
    between = np.array([[spec_world(NODES, ch, t)[n] for n in nodes] for t in (keys[1:] + keys[:-1]) / 2])
    keyed = np.array([[spec_world(NODES, ch, t)[n] for n in nodes] for t in keys])
    assert world_error(0.5 * (keyed[1:] + keyed[:-1]), between, size).max() > 30 * DOCUMENTED
    assert c.num_frames < 300                    # 230 (1290 with the old per-channel 1e-5 bound)
    # the import's own report of it (meta["resampling"], as FBX's): the keys, the file's own, and
    # the deviation it measured, within the tolerance and not above what the spec's evaluator finds
    # at 300 random times (plus keys and midpoints) by more than the check points' share
    r = a.meta["resampling"]
    info = r["clips"][c.name]
    assert r["tolerance"] == CURVE_TOLERANCE and info["method"] == "cubic"
    assert info["keys"] == c.num_frames and info["curve_keys"] == len(keys)
    assert 0 < info["max_error"] <= 1.05 * DOCUMENTED and info["max_error"] <= 1.5 * e.max()
    # no channel steps in this file: no doubled key (a float32 rotation key a few ulps off unit
    # length, held after its curve's last key, once read as a step there)
    assert (np.diff(c.frame_times()) > 0).all()


# ------------------------------------------------------------------ one curve in closed form
B0, A1, RISE = 1.5, -0.8, 0.5      # out-tangent at the first key, in-tangent at the second (units / s)


def closed_form(u):
    """The bone's y on [0, 1] s of clip time: Hermite from 0 to RISE, tangents B0 and A1 (td = 1)."""
    return (-2 * u**3 + 3 * u**2) * RISE + (u**3 - 2 * u**2 + u) * B0 + (u**3 - u**2) * A1


def test_one_curve_gets_the_keys_it_needs(tmp_path):
    nodes = [{"name": "root", "parent": -1}, {"name": "bone", "parent": 0, "translation": [1.0, 0.0, 0.0]}]
    keys = np.zeros((2, 3, 3))
    keys[:, 1] = [[1, 0, 0], [1, RISE, 0]]
    keys[0, 2] = [0, B0, 0]
    keys[1, 0] = [0, A1, 0]
    ch = [(1, "translation", f32([0.3, 1.3]), keys)]
    p = write_file(tmp_path / "one.glb", ch, nodes)
    validate(p)
    a = load(p)
    c = a.clips[0]
    size = size_of(nodes)
    assert size == pytest.approx(1.0)
    u = np.linspace(0, 1, 41)
    np.testing.assert_allclose([hermite(ch[0][2], keys, 0.3 + x)[1] for x in u], closed_form(u), atol=1e-6)
    fewest = fewest_keys(closed_form, DOCUMENTED * size)
    n = c.num_frames
    print(f"one curve: {n} keys, the bound needs {fewest}")
    assert fewest <= n <= int(1.2 * fewest), f"{n} keys, the bound needs {fewest}"
    tt = np.r_[c.frame_times(), np.random.default_rng(1).uniform(0, 1, 300), 0.0, 1.0]
    y = c.sample(tt, loop=False).translations[:, a.skeleton.names.index("bone"), 1].astype(np.float64)
    assert np.abs(y - closed_form(tt)).max() <= DOCUMENTED * size


def test_linear_and_fps_clips_say_how_their_keys_relate_to_the_file(tmp_path):
    """meta["resampling"] of LINEAR clips (CesiumMan): the file's own keys, exact (0); with --fps:
    the file's values at the grid, the deviation between them not measured (None)."""
    from conftest import asset
    a = load(asset("gltf/CesiumMan.gltf"))
    for c in a.clips:
        info = a.meta["resampling"]["clips"][c.name]
        assert info == {"keys": c.num_frames, "curve_keys": c.num_frames, "max_error": 0.0, "method": "exact"}
    b = load(write_file(tmp_path / "cubic.glb", cubic_channels()), fps=30)
    info = b.meta["resampling"]["clips"][b.clips[0].name]
    assert info["method"] == "fps" and info["max_error"] is None and info["keys"] == b.clips[0].num_frames
