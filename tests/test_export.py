"""Export: glTF 2.0 .glb and BVH writers, checked against independent readers.

- every written .glb passes the Khronos glTF-Validator (npm ``gltf-validator``) with no errors;
- a spec-exact glTF evaluator (tests/gltf_reference.py, no code shared with skelanim) gives the
  source clip's joint world positions and morph weights at random, mid-key and end times;
- the files re-import through skelanim's own importer to the same poses (1e-5 of the skeleton size);
- BVH: read back by skelanim's BVH reader (its Euler convention is the file format's) to the same
  world positions, in every rotation order.
"""
import json
import struct
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import skelanim
from skelanim import Asset, Clip, Mesh, Skin, Skeleton
from skelanim.export import write_glb, write_bvh
from skelanim.export.bvh import quat_to_euler
from skelanim.math import quat_from_euler
from skelanim.runtime import Pose, pose_to_world

from conftest import asset as shared_asset
from gltf_reference import GltfReference

HERE = Path(__file__).parent
TOL = 1e-5


def _validator_dir():
    for d in (os.environ.get("SKELANIM_NODE_CACHE"), str(Path.home() / ".cache" / "skelanim-node")):
        if d and (Path(d) / "node_modules" / "gltf-validator").is_dir():
            return Path(d) / "node_modules"
    return None


def validate(path):
    """The Khronos validator's report of ``path`` (skips when node or the package is missing)."""
    mods = _validator_dir()
    if shutil.which("node") is None or mods is None:
        pytest.skip("node and the npm package gltf-validator are needed (.ci/run installs them)")
    r = subprocess.run(["node", str(HERE / "gltf_validate.js"), str(path)], capture_output=True, text=True,
                       env={**os.environ, "NODE_PATH": str(mods)}, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    errors = [m for m in rep["issues"]["messages"] if m["severity"] == 0]
    assert rep["issues"]["numErrors"] == 0, errors[:10]
    return rep


def world_positions(sk, clip, t):
    T, R, S = clip.sample(np.asarray(t, np.float64), loop=False)
    return pose_to_world(sk, Pose(T, R, S))[..., :3, 3].astype(np.float64)


def test_times(clip, n=12, seed=0):
    ft = clip.to_dense().frame_times()
    rng = np.random.default_rng(seed)
    mids = (ft[1:] + ft[:-1]) / 2 if len(ft) > 1 else ft
    return np.unique(np.concatenate([rng.uniform(0, clip.duration, n), mids[:: max(1, len(mids) // 10)],
                                     [0.0, clip.duration]]))


test_times.__test__ = False


# ------------------------------------------------------------------------------- a synthetic asset
def synthetic_asset():
    """3-joint chain with a skinned, morph-targeted mesh; clips: non-uniform keys, a STEP channel
    (piecewise constant), a LINEAR channel that jumps, scale and morph weights."""
    rng = np.random.default_rng(3)
    rest_r = quat_from_euler(np.array([[0, 0, 10], [5, 0, 0], [0, 20, 0]], float), "ZXY")
    sk, _ = Skeleton.build(["root", "mid", "tip"], [-1, 0, 1], [[0, 0.5, 0], [0, 1, 0], [0, 1, 0]], rest_r,
                           [[1, 1, 1], [1, 1, 1], [1, 1, 1]])
    V = 40
    pos = rng.normal(size=(V, 3)) * 0.3 + np.array([0, 1.5, 0])
    tri = rng.integers(0, V, (30, 3))
    j = np.zeros((V, 4), np.uint16); j[:, 0] = rng.integers(0, 3, V); j[:, 1] = (j[:, 0] + 1) % 3
    w = np.zeros((V, 4), np.float32); w[:, 0] = 0.7; w[:, 1] = 0.3
    targets = rng.normal(size=(2, V, 3)).astype(np.float32) * 0.1
    mesh = Mesh("body", pos, tri, uvs=rng.uniform(size=(V, 2)), morph_targets=targets,
                morph_names=("smile", "blink"), morph_defaults=np.array([0.25, 0.0]))
    times = np.array([0.0, 0.1, 0.35, 0.35, 0.6, 1.0, 1.7])
    F = len(times)
    T = np.broadcast_to(sk.rest_translations, (F, 3, 3)).copy()
    T[:, 0] += rng.normal(size=(F, 3)) * 0.2          # root moves, jumps at the step (LINEAR + jump)
    R = quat_from_euler(rng.uniform(-60, 60, (F, 3, 3)), "XYZ").astype(np.float32)
    # the tip's rotation is piecewise constant: one value before the step, another after (STEP)
    R[3:, 2] = R[3, 2]; R[:3, 2] = R[0, 2]
    S = np.ones((F, 3, 3), np.float32); S[:, 1] = 1 + 0.2 * rng.uniform(size=(F, 1))
    W = rng.uniform(size=(F, 2)).astype(np.float32)
    c1 = Clip("steps", 30.0, T, R, S, times=times, morph_weights=W)
    F2 = 9
    c2 = Clip("uniform", 24.0, np.broadcast_to(sk.rest_translations, (F2, 3, 3)),
              quat_from_euler(rng.uniform(-90, 90, (F2, 3, 3)), "ZYX"), np.ones((F2, 3, 3)))
    return Asset(sk, [c1, c2], [mesh], [Skin("body", j, w)], source="synthetic", meta={"unit_cm": 100.0, "up": "Y"})


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    a = synthetic_asset()
    p = tmp_path_factory.mktemp("exp") / "synth.glb"
    write_glb(a, p)
    return a, p


def test_glb_validates_and_matches_a_spec_reader(synth):
    a, p = synth
    validate(p)
    ref = GltfReference(p)
    doc = ref.json
    interps = {s["interpolation"] for an in doc["animations"] for s in an["samplers"]}
    assert interps == {"LINEAR", "STEP"}                    # the piecewise-constant channel is STEP
    assert doc["meshes"][0]["extras"]["targetNames"] == ["smile", "blink"]
    mesh_node = next(i for i, n in enumerate(doc["nodes"]) if "mesh" in n)
    sk = a.skeleton
    h = sk.height()
    for ai, c in enumerate(a.clips):
        assert doc["animations"][ai]["name"] == c.name
        t = test_times(c)
        ours = world_positions(sk, c, t)
        for k, tk in enumerate(t):
            W, ov = ref.world_matrices(ai, float(tk))
            assert np.abs(W[:3, :3, 3] - ours[k]).max() <= TOL * h, (c.name, tk)
            if c.morph_weights is not None:
                np.testing.assert_allclose(ref.morph_weights(mesh_node, ov), c.sample_morph_weights([tk], loop=False)[0], atol=1e-6)
            else:
                np.testing.assert_allclose(ref.morph_weights(mesh_node, ov), [0.25, 0.0])


def test_glb_reimports_to_the_same_poses(synth):
    a, p = synth
    b = skelanim.load(p)
    assert b.skeleton.names == a.skeleton.names
    np.testing.assert_allclose(b.skeleton.inverse_bind, a.skeleton.inverse_bind, atol=1e-6)
    m, n = a.meshes[0], b.meshes[0]
    np.testing.assert_allclose(n.positions, m.positions, atol=1e-6)
    np.testing.assert_allclose(n.uvs, m.uvs, atol=1e-6)
    np.testing.assert_allclose(n.morph_targets, m.morph_targets, atol=1e-6)
    np.testing.assert_allclose(n.morph_defaults, m.morph_defaults)
    assert (b.skins[0].joints[:, :2] == a.skins[0].joints[:, :2]).all()
    h = a.skeleton.height()
    for c in a.clips:
        c2 = b.clip(c.name)
        t = test_times(c, seed=1)
        err = np.abs(world_positions(a.skeleton, c, t) - world_positions(b.skeleton, c2, t)).max()
        assert err <= TOL * h, (c.name, err / h)
        if c.morph_weights is not None:
            np.testing.assert_allclose(c2.sample_morph_weights(t, loop=False), c.sample_morph_weights(t, loop=False), atol=1e-6)
        # exactly at the step the later key wins (right-continuous), as in the source
    c, c2 = a.clips[0], b.clip("steps")
    assert np.abs(world_positions(a.skeleton, c, [0.35]) - world_positions(b.skeleton, c2, [0.35])).max() <= TOL * h


def _roundtrip(a, path, tmp_path, clips=None):
    p = tmp_path / (Path(path).stem + ".glb")
    write_glb(a, p)
    validate(p)
    b = skelanim.load(p)
    h = a.skeleton.height()
    ib = [b.skeleton.names.index(n) for n in a.skeleton.names]
    for c in (clips or a.clips):
        t = test_times(c, n=8)
        err = np.abs(world_positions(a.skeleton, c, t) - world_positions(b.skeleton, b.clip(c.name), t)[:, ib]).max()
        assert err <= TOL * h, (c.name, err / h)
    return b


def test_builtin_character_round_trip(tmp_path, builtin):
    b = _roundtrip(builtin, "builtin", tmp_path)
    assert len(b.clips) == len(builtin.clips) and len(b.meshes) == len(builtin.meshes)


@pytest.mark.parametrize("rel", ["gltf/Fox.glb", "fbx/maya_kenney_character_7700_binary.fbx",
                                 "features/fbx/blender440_shape_weight_anim_7400_binary.fbx",
                                 # segment scale compensation: helper nodes <joint>.ssc
                                 "fbx/maya_game_sausage_7500_binary_combined.fbx"])
def test_imported_assets_round_trip(tmp_path, rel):
    a = skelanim.load(shared_asset(rel))
    b = _roundtrip(a, rel, tmp_path)
    if a.num_morphs:
        for c in a.clips:
            if c.morph_weights is not None:
                t = test_times(c)
                np.testing.assert_allclose(b.clip(c.name).sample_morph_weights(t, loop=False), c.sample_morph_weights(t, loop=False), atol=1e-5)


def test_compressed_clip_exports_as_its_dense_form(tmp_path):
    from skelanim.compress import CompressionSettings, compress_asset
    s = synthetic_asset()
    a = Asset(s.skeleton, [s.clip("uniform")], s.meshes, s.skins, "synthetic", dict(s.meta))
    z, _ = compress_asset(a, CompressionSettings(threshold_deg=2.0, max_error_cm=1.0, budget_includes_keys=False))
    assert not isinstance(z.clips[0], Clip)
    _roundtrip(z, "compressed", tmp_path, clips=[z.clips[0].to_dense()])


# ------------------------------------------------------------------------------------------- BVH
@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_quat_to_euler_inverts_quat_from_euler(order):
    rng = np.random.default_rng(7)
    ang = rng.uniform(-170, 170, (200, 3)); ang[:, 1] = rng.uniform(-89, 89, 200)
    ang[:5, 1] = [90, -90, 90, 0, 0]                      # gimbal lock too
    q = quat_from_euler(ang, order)
    q2 = quat_from_euler(quat_to_euler(q, order), order)
    assert (np.abs(np.abs(np.sum(q * q2, -1)) - 1) < 1e-9).all()


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_bvh_round_trip(tmp_path, builtin, order):
    c = builtin.clips[0]
    p = tmp_path / "b.bvh"
    write_bvh(builtin, p, clip=c.name, order=order, scale=100.0)      # metres -> centimetres
    b = skelanim.load(p)
    assert b.skeleton.names == builtin.skeleton.names
    assert b.meta["rotation_orders"] == [order]
    assert b.clips[0].num_frames == c.num_frames and abs(b.clips[0].fps - c.fps) < 1e-6
    t = test_times(c)
    h = builtin.skeleton.height()
    err = np.abs(100.0 * world_positions(builtin.skeleton, c, t) - world_positions(b.skeleton, b.clips[0], t)).max()
    assert err <= TOL * 100.0 * h, err


def test_bvh_of_a_bvh_round_trip(tmp_path):
    a = skelanim.load(shared_asset("bvh/cmu_12_01_walk.bvh"))
    p = tmp_path / "w.bvh"
    write_bvh(a, p, order="XYZ")
    b = skelanim.load(p)
    t = test_times(a.clips[0])
    err = np.abs(world_positions(a.skeleton, a.clips[0], t) - world_positions(b.skeleton, b.clips[0], t)).max()
    assert err <= TOL * a.skeleton.height()


def test_bvh_of_non_uniform_clip_resamples_with_a_warning(tmp_path):
    a = synthetic_asset()
    with pytest.warns(UserWarning) as record:
        write_bvh(a, tmp_path / "s.bvh", clip="steps")
    said = [str(w.message) for w in record]
    assert any("resampled" in m for m in said), said
    # the synthetic rig's animated scale is uniform: folded into the lengths below it, not dropped
    assert not any("no scale channels" in m for m in said), said
    b = skelanim.load(tmp_path / "s.bvh")
    assert b.clips[0].uniform and b.clips[0].fps == 30.0
    t = b.clips[0].frame_times()
    err = np.abs(world_positions(a.skeleton, a.clip("steps"), t) - world_positions(b.skeleton, b.clips[0], t)).max()
    assert err <= TOL * a.skeleton.height()
    c = a.clip("steps")                               # a non-uniform scale cannot be written: said
    S = c.scales.copy()
    S[:, 1, 0] *= 1.5
    odd = Clip("odd", c.fps, c.translations, c.rotations, S, times=c.times)
    with pytest.warns(UserWarning, match="no scale channels"):
        write_bvh(a, tmp_path / "o.bvh", clip=odd)


# ------------------------------------------------------------------------------------------- CLI
def _cli(*args):
    from skelanim.cli import main
    return main([str(x) for x in args])


def test_cli_export_and_convert_refusals(tmp_path, capsys):
    bvh = shared_asset("bvh/cmu_12_01_walk.bvh")
    out = tmp_path / "w.glb"
    assert _cli("export", bvh, "-o", out) == 0
    validate(out)
    b = skelanim.load(out)
    a = skelanim.load(bvh)
    assert b.meta["unit_cm"] == 100.0 and b.meta["up"] == "Y"
    # cm -> m: the glTF figure is 1/100 of the BVH one
    np.testing.assert_allclose(b.skeleton.height(), a.skeleton.height() / 100, rtol=1e-5)
    assert _cli("export", out, "-o", tmp_path / "w.bvh", "--order", "XYZ") == 0
    c = skelanim.load(tmp_path / "w.bvh")
    np.testing.assert_allclose(c.skeleton.height(), a.skeleton.height(), rtol=1e-5)   # BVH default: cm
    capsys.readouterr()
    before = out.read_bytes()
    assert _cli("convert", out, "-o", out) == 2                 # would overwrite the glTF
    assert _cli("convert", out, "-o", tmp_path / "x.glb") == 2
    err = capsys.readouterr().err
    assert "convert writes .spu" in err and "Traceback" not in err
    assert out.read_bytes() == before
    spu = tmp_path / "w.spu"
    assert _cli("convert", spu.with_suffix(".glb"), "-o", spu) == 0
    assert _cli("convert", spu, "-o", spu) == 2
    assert "overwritten" in capsys.readouterr().err
    assert _cli("export", bvh, "-o", tmp_path / "x.bvh", "--clip", "a", "--clip", "b") == 2


def test_cli_export_root_motion_extract_is_in_place(tmp_path):
    from skelanim.runtime.root_motion import find_root
    from skelanim.units import normalize_asset
    src = shared_asset("bvh/cmu_12_01_walk.bvh")
    out = tmp_path / "w.glb"
    assert _cli("export", src, "--root-motion", "extract", "-o", out) == 0
    validate(out)
    b = skelanim.load(out)
    with pytest.warns(UserWarning):
        a = normalize_asset(skelanim.load(src), "m", "y")
    c, c0 = b.clips[0], a.clips[0]
    t = test_times(c0)
    r = find_root(a.skeleton, c0)
    p, p0 = world_positions(b.skeleton, c, t)[:, r], world_positions(a.skeleton, c0, t)[:, r]
    h = a.skeleton.height()
    assert np.linalg.norm(p0[-1, [0, 2]] - p0[0, [0, 2]]) > 2 * h      # the walk travels ...
    assert np.linalg.norm(p[:, [0, 2]] - p[:1, [0, 2]], axis=-1).max() < 0.2 * h   # ... exported in place
    np.testing.assert_allclose(p[:, 1], p0[:, 1], atol=1e-5 * h)       # at its own height


def test_componentwise_scale_is_refused_with_a_warning(tmp_path):
    a = skelanim.load(shared_asset("features/fbx/motionbuilder_sausage_rrss_7700_binary.fbx"))
    with pytest.warns(UserWarning, match="componentwise"):
        write_glb(a, tmp_path / "m.glb")
    validate(tmp_path / "m.glb")


def test_bvh_numbers_are_written_as_float32_holds_them(tmp_path):
    # a new user saw motion lines full of -0 and 20.9999999 for the source's 21
    from skelanim.cli import main
    out = tmp_path / "w.bvh"
    assert main(["export", "builtin", "--clip", "walk", "-o", str(out), "-q"]) == 0
    nums = out.read_text().split("MOTION", 1)[1].split()[5:]
    assert "-0" not in nums and not any("99999" in n or "00000" in n for n in nums)


def test_bvh_euler_angles_keep_float32_precision_at_gimbal_lock():
    """The middle angle from atan2 on the normalized quaternion: arcsin of a float32 -90 degree
    quaternion (length 1 - 1.7e-8) came out 0.015 degrees off in ZXY; every order recomposes within
    float32 precision, near-lock rotations included."""
    from skelanim.export.bvh import quat_to_euler
    from skelanim.math import quat_to_mat3

    def rot(ax, a):
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[ax]
    rng = np.random.default_rng(3)
    qs = [np.float32([-0.7071081, 0, 0, 0.70710546]), np.float32([0, 0.70710546, 0, 0.7071081])]
    qs += [(v / np.linalg.norm(v)).astype(np.float32) for v in rng.normal(size=(100, 4))]
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        for q in qs:
            e = quat_to_euler(q, order)
            R = rot(order[0], e[0]) @ rot(order[1], e[1]) @ rot(order[2], e[2])
            assert np.abs(R - quat_to_mat3(q.astype(np.float64) / np.linalg.norm(q))).max() < 1e-6, (order, q, e)


@pytest.mark.parametrize("rel,order", [("fbx/maya_kenney_character_7700_binary.fbx", "ZXY"), ("gltf/Fox.glb", "ZXY"),
                                       ("gltf/Fox.glb", "XYZ")])
def test_bvh_export_keeps_world_positions_scales_folded(tmp_path, rel, order):
    """BVH has no scale: Kenney's root scale of 100 (a Maya cm rig) is folded into the lengths below
    it (the export was 100x too small below the root: 3.5 m off on a 3.8 m rig, with a warning);
    Fox's -90 degree root kept its precision. World positions of every joint, re-imported, against
    the source at the BVH's frames: within 1e-5 of the skeleton's height."""
    import re
    import warnings
    from conftest import asset
    from skelanim.export import write_bvh
    from skelanim.runtime import pose_to_world
    a = skelanim.load(asset(rel))
    out = tmp_path / "x.bvh"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        write_bvh(a, out, order=order)
    assert not [x for x in w if "scale" in str(x.message)], [str(x.message) for x in w]
    b = skelanim.load(out)
    t = b.clips[0].frame_times()
    W0 = pose_to_world(a.skeleton, a.clips[0].sample(t, loop=False))[..., :3, 3]
    W1 = pose_to_world(b.skeleton, b.clips[0].sample(t, loop=False))[..., :3, 3]
    idx = [b.skeleton.names.index(re.sub(r"\s+", "_", n) or "joint") for n in a.skeleton.names]
    assert np.abs(W0 - W1[:, idx]).max() < 1e-5 * a.skeleton.height()


def test_glb_keeps_a_clips_nominal_frame_rate(tmp_path):
    """A clip with its own key times keeps its nominal rate through a GLB (animation extras.fps): the
    synthetic 'steps' clip of 30 fps came back at a rate estimated from its keys; a uniform clip
    needs none (its keys give it); the file stays Khronos-validator clean."""
    a = synthetic_asset()
    p = tmp_path / "r.glb"
    write_glb(a, p)
    b = skelanim.load(p)
    for c in a.clips:
        assert b.clip(c.name).fps == c.fps, (c.name, b.clip(c.name).fps, c.fps)
    raw = p.read_bytes()
    doc = json.loads(raw[20:20 + struct.unpack_from("<I", raw, 12)[0]])        # the GLB's JSON chunk
    extras = {an["name"]: an.get("extras") or {} for an in doc["animations"]}
    assert extras["steps"]["fps"] == 30.0 and "fps" not in extras["uniform"]
    report = validate(p)
    assert report["issues"]["numErrors"] == 0


def test_glb_of_keys_holding_their_value_at_their_instant(tmp_path):
    """FBX constant-next keys become the key's value at its instant and the next one a nanosecond
    later (two keys on one float32 time, or three with the left limit): the GLB is validator-clean
    and plays the same away from those instants (three keys on a float32 time once garbled the
    ramps around them: 4 units off)."""
    a = skelanim.load(shared_asset("features/fbx/maya_anim_interpolation_7700_binary.fbx"))
    p = tmp_path / "interp.glb"
    write_glb(a, p)
    validate(p)
    b = skelanim.load(p)
    c0, c1 = a.clips[0], b.clips[0]
    kt = c0.frame_times()
    t = np.random.default_rng(5).uniform(0, c0.duration, 400)
    t = t[np.abs(t[:, None] - kt[None]).min(1) > 1e-4]                  # away from the instants
    ib = [b.skeleton.names.index(n) for n in a.skeleton.names]
    err = np.abs(world_positions(a.skeleton, c0, t) - world_positions(b.skeleton, c1, t)[:, ib]).max()
    assert err <= TOL * a.skeleton.height()
