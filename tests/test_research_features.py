"""Features, mirroring and topology edits. References: closed forms (polynomial motion, constant
angular velocity, a rotated body), the reflection of independently computed FK, and the unedited
skeleton's FK."""
import numpy as np
import pytest

import skelanim
from conftest import asset
from skelanim import Pose, pose_to_world
from skelanim.features import (angular_velocities, canonicalize_facing, facing_yaw, find_joints, foot_contacts,
                               root_relative, velocities, world_positions, world_rotations)
from skelanim.math import qmul, quat_from_axis_angle, qrotate, qconj
from skelanim.mirror import mirror_clip, symmetry_pairs
from skelanim.topology import keep_joints, remove_joints


def test_velocities_exact_for_quadratic_motion():
    fps = 30.0
    t = np.arange(20) / fps
    a, b, c = np.array([1.0, 2, 3]), np.array([0.5, -1, 2]), np.array([3.0, 0, -1])
    p = (a + b * t[:, None] + c * t[:, None] ** 2)[None, :, None, :].repeat(2, 0)     # (2, F, 1, 3)
    v = velocities(p, fps)
    np.testing.assert_allclose(v[:, 1:-1, 0], np.broadcast_to(b + 2 * c * t[1:-1, None], (2, 18, 3)), atol=1e-4)
    assert v.shape == p.shape


@pytest.mark.parametrize("frame", ["world", "local"])
def test_angular_velocity_of_a_constant_spin(frame):
    fps, F = 60.0, 30
    w = np.array([0.3, -1.2, 2.0])                   # rad/s, world frame
    t = np.arange(F) / fps
    ang = np.linalg.norm(w)
    spin = quat_from_axis_angle(np.broadcast_to(w / ang, (F, 3)), ang * t)
    q0 = quat_from_axis_angle([1, 1, 0], 0.7)
    q = qmul(spin, np.broadcast_to(q0, (F, 4)))[:, None]       # q(t) = exp(w t) q0
    om = angular_velocities(q, fps, frame)
    ref = w if frame == "world" else qrotate(qconj(q0), w)      # local: q0⁻¹ w q0
    np.testing.assert_allclose(om[:, 0], np.broadcast_to(ref, (F, 3)), atol=1e-5)


def test_root_relative_and_world_rotations(builtin):
    c = builtin.clip("walk")
    p = world_positions(builtin.skeleton, c)
    r = root_relative(p)
    assert np.abs(r[:, 0]).max() == 0 and np.allclose(r[:, 5], p[:, 5] - p[:, 0])
    q = world_rotations(builtin.skeleton, c)
    w = pose_to_world(builtin.skeleton, Pose(*c.sample(c.frame_times(), loop=False)))
    np.testing.assert_allclose(qrotate(q, np.array([0.0, 1, 0])), w[..., :3, 1], atol=1e-5)


def test_facing_yaw_of_a_rotated_body():
    a = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"))              # Y up
    p = world_positions(a.skeleton, a.clip())[:50]
    yaw0 = facing_yaw(p, a.skeleton)
    for psi in (0.4, -2.0, 3.0):
        rot = quat_from_axis_angle([0, 1, 0], psi)
        pr = qrotate(np.broadcast_to(rot, p.shape[:-1] + (4,)), p.astype(np.float64))
        d = facing_yaw(pr, a.skeleton) - yaw0
        np.testing.assert_allclose(np.angle(np.exp(1j * (d - psi))), 0, atol=1e-5)
        can, y, off = canonicalize_facing(pr, a.skeleton, frame=10)
        assert abs(facing_yaw(can, a.skeleton)[10]) < 1e-5
        assert np.abs(can[10, 0, [0, 2]]).max() < 1e-3 and abs(can[10, 0, 1] - pr[10, 0, 1]) < 1e-3
        per, _, _ = canonicalize_facing(pr, a.skeleton, frame=None)
        assert np.abs(facing_yaw(per, a.skeleton)).max() < 1e-4
    # the walk goes forward: along the facing direction, the root moves ahead
    can, _, _ = canonicalize_facing(p, a.skeleton, frame=0)
    assert can[49, 0, 2] > can[0, 0, 2]


def test_foot_contacts_thresholds():
    fps = 30.0
    F = 20
    h = np.where(np.arange(F) < 10, 0.0, 10.0 * (np.arange(F) - 9))   # on the ground, then lifting
    p = np.zeros((F, 2, 3))
    p[:, 0, 1] = h
    p[:, 1, 1] = 0.5
    p[:, 1, 0] = np.arange(F) * 0.1          # sliding slowly at 3 units/s
    c = foot_contacts(p, fps, joints=[0, 1], height=1.0, speed=5.0)
    assert c[:9, 0].all() and not c[10:, 0].any()
    assert c[:, 1].all()
    assert not foot_contacts(p, fps, joints=[0, 1], height=1.0, speed=2.0)[:, 1].any()
    a = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"))
    pw = world_positions(a.skeleton, a.clip())
    cw = foot_contacts(pw, a.clip().fps, skeleton=a.skeleton)
    assert cw.shape == (a.clip().num_frames, 2)
    both, one = (cw.sum(1) == 2).mean(), (cw.sum(1) == 1).mean()
    assert one > 0.3 and cw[:, 0].any() and cw[:, 1].any()           # walking: alternating support


def test_symmetry_pairs_by_name():
    names = ["Hips", "LHipJoint", "RHipJoint", "LeftUpLeg", "RightUpLeg", "CC_Base_L_Thigh", "CC_Base_R_Thigh",
             "l_knee", "r_knee", "foot.L", "foot.R", "toe_l", "toe_r", "LowerBack", "Spine", "RThumb", "LThumb"]
    p = symmetry_pairs(names)
    pairs = {names[i]: names[j] for i, j in enumerate(p) if i != j}
    assert pairs["LHipJoint"] == "RHipJoint" and pairs["LeftUpLeg"] == "RightUpLeg"
    assert pairs["CC_Base_L_Thigh"] == "CC_Base_R_Thigh" and pairs["l_knee"] == "r_knee"
    assert pairs["foot.L"] == "foot.R" and pairs["toe_l"] == "toe_r" and pairs["RThumb"] == "LThumb"
    assert "LowerBack" not in pairs and "Hips" not in pairs and (p[p] == np.arange(len(names))).all()


@pytest.mark.parametrize("src", ["bvh/cmu_01_01_forward_jumps.bvh", "bvh/cmu_02_03_run_jog_iclone.bvh", "builtin"])
def test_mirroring_reflects_world_motion_and_twice_is_identity(src, builtin):
    a = builtin if src == "builtin" else skelanim.load(asset(src))
    sk = a.skeleton
    c = a.clip()
    if c.num_frames > 200:
        c = skelanim.Clip(c.name, c.fps, c.translations[:200], c.rotations[:200], c.scales[:200])
    m = mirror_clip(sk, c)
    mm = mirror_clip(sk, m)
    assert np.array_equal(mm.translations, c.translations) and np.array_equal(mm.scales, c.scales)
    assert np.array_equal(np.abs(mm.rotations), np.abs(c.rotations))             # q and -q: the same rotation
    assert (np.sum(mm.rotations * c.rotations, -1) > 0.999999).all()
    pairs = symmetry_pairs(sk.names)
    assert (pairs != np.arange(sk.num_joints)).sum() >= 8
    w = pose_to_world(sk, Pose(c.translations, c.rotations, c.scales), backend="numpy")
    wm = pose_to_world(sk, Pose(m.translations, m.rotations, m.scales))
    M = np.diag([-1.0, 1, 1, 1])
    ref = M @ w[:, pairs] @ M                                     # the reflected world, sides swapped
    size = sk.height() if src == "builtin" else float(np.abs(w[..., :3, 3]).max())
    assert np.abs(wm - ref).max() < 2e-5 * max(size, 1)


def test_topology_cmu_31_to_24_keeps_world_motion():
    a = skelanim.load(asset("bvh/cmu_01_01_forward_jumps.bvh"))
    drop = ["LHipJoint", "RHipJoint", "LowerBack", "LFingers", "LThumb", "RFingers", "RThumb"]
    b = remove_joints(a, drop)
    assert b.skeleton.num_joints == 24 and not set(drop) & set(b.skeleton.names)
    assert b.skeleton.names[b.skeleton.parents[b.skeleton.index("LeftUpLeg")]] == "Hips"
    c, d = a.clip(), b.clip()
    n = 300
    wa = pose_to_world(a.skeleton, Pose(c.translations[:n], c.rotations[:n], c.scales[:n]), backend="numpy")
    wb = pose_to_world(b.skeleton, Pose(d.translations[:n], d.rotations[:n], d.scales[:n]))
    idx = [a.skeleton.index(x) for x in b.skeleton.names]
    assert np.abs(wb - wa[:, idx]).max() < 1e-5 * np.abs(wa[..., :3, 3]).max()
    np.testing.assert_allclose(b.skeleton.rest_world(), a.skeleton.rest_world()[idx], atol=1e-4)
    k = keep_joints(a.skeleton, b.skeleton.names, [c])
    assert k[0].names == b.skeleton.names and np.allclose(k[1][0].translations, d.translations)


def test_topology_remaps_skin_influences(builtin):
    b = remove_joints(builtin, ["toe_l", "hand_r"])
    sk2 = b.skeleton
    assert sk2.num_joints == builtin.skeleton.num_joints - 2
    mesh, skin = builtin.merged_skin()
    mesh2, skin2 = b.merged_skin()
    assert skin2.joints.max() < sk2.num_joints
    c, c2 = builtin.clip("walk"), b.clip("walk")
    t = np.linspace(0, c.duration, 5)
    w = skelanim.skinning_matrices(builtin.skeleton, pose_to_world(builtin.skeleton, Pose(*c.sample(t))))
    w2 = skelanim.skinning_matrices(sk2, pose_to_world(sk2, Pose(*c2.sample(t))))
    v = skelanim.skin_lbs(w, mesh.positions, skin.joints, skin.weights)
    v2 = skelanim.skin_lbs(w2, mesh2.positions, skin2.joints, skin2.weights)
    gone = {builtin.skeleton.index("toe_l"), builtin.skeleton.index("hand_r")}
    untouched = ~np.isin(skin.joints, list(gone)).any(1) | (skin.weights[:, 0] == 1) & ~np.isin(skin.joints[:, 0], list(gone))
    assert untouched.sum() > 0.5 * len(untouched)
    assert np.abs(v[:, untouched] - v2[:, untouched]).max() < 1e-4 * mesh.bbox_diagonal()


def test_features_of_a_padded_batch_are_each_sequences_own():
    """``MotionGroup.arrays()`` pads sequences with zeros; velocities, angular velocities and foot
    contacts read the padding at each sequence's last real frame (26 m/s off on CMU at 20 fps) and
    took the ground from the zeros (23 % of real frames' contacts wrong). With ``lengths`` each
    sequence is computed as if alone (against the unpadded sequence, exactly), padding gives 0 /
    no contact, and ``fps`` may be one per sequence."""
    from skelanim.data import load_dir
    g = load_dir(asset("bvh"), "cmu_*.bvh", fps=20, units="m", unit_cm=5.644, group_by="topology").groups[0]
    arr = g.arrays(positions=True)
    P, L, R = arr["positions"], arr["lengths"], arr["rotations"]
    assert len(L) >= 2 and L.min() < P.shape[1]                 # a padded sequence
    fps = np.full(len(L), 20.0)
    V = velocities(P, 20.0, lengths=L)
    V2 = velocities(P, fps, lengths=L)
    W = angular_velocities(R, 20.0, lengths=L)
    C = foot_contacts(P, 20.0, skeleton=g.skeleton, lengths=L)
    for i, n in enumerate(L):
        np.testing.assert_array_equal(V[i, :n], velocities(P[i, :n], 20.0))
        np.testing.assert_array_equal(V2[i, :n], V[i, :n])
        np.testing.assert_array_equal(W[i, :n], angular_velocities(R[i, :n], 20.0))
        np.testing.assert_array_equal(C[i, :n], foot_contacts(P[i, :n], 20.0, skeleton=g.skeleton))
        assert not V[i, n:].any() and not W[i, n:].any() and not C[i, n:].any()
    short = int(np.argmin(L))
    assert np.abs(velocities(P, 20.0)[short, L[short] - 1] - V[short, L[short] - 1]).max() > 1.0    # what padding did
    with pytest.raises(skelanim.errors.DataError, match="lengths must be whole numbers of shape"):
        velocities(P, 20.0, lengths=L[:1])
    with pytest.raises(skelanim.errors.DataError, match="lengths must be in 0"):
        velocities(P, 20.0, lengths=L + P.shape[1])


def test_feature_errors_say_what_is_wrong():
    p = np.zeros((10, 3, 3))
    with pytest.raises(skelanim.errors.DataError, match="need skeleton= to find them"):
        foot_contacts(p, 30.0, joints=["LeftFoot"], height=0.1, speed=0.1)
    with pytest.raises(skelanim.errors.DataError, match="no frame axis"):
        velocities(np.zeros(3), 30.0, axis=-3)
    with pytest.raises(skelanim.errors.DataError, match=r"\(\.\.\., F, J, 4\) quaternions"):
        angular_velocities(np.zeros((10, 3)), 30.0)
    with pytest.raises(skelanim.errors.DataError, match="fps must be > 0"):
        velocities(p, 0.0)


def test_velocities_at_a_clips_own_key_times():
    """``load(fps=30)`` keeps the clip's end as its last key, so the last interval of cmu_12_01 is
    0.025 s, not 1/30: ``velocities(P, c.fps)`` was 4.1 and 7.4 units/s off there (speeds ~12.9).
    With ``times=clip.frame_times()`` the derivative is taken at the real spacing: exact for
    quadratic motion on uneven times, and np.gradient's own on the clip."""
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.52])
    a, b, c = np.array([1.0, 2, 3]), np.array([0.5, -1, 2]), np.array([3.0, 0, -1])
    p = (a + b * t[:, None] + c * t[:, None] ** 2)[:, None, :]            # (F, 1, 3)
    v = velocities(p, times=t)
    np.testing.assert_allclose(v[1:-1, 0], b + 2 * c * t[1:-1, None], atol=1e-5)
    clip_asset = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"), fps=30)
    cl = clip_asset.clips[0]
    assert not cl.uniform and np.diff(cl.frame_times())[-1] < 1 / 30 - 1e-3
    P = world_positions(clip_asset.skeleton, cl).astype(np.float64)
    np.testing.assert_allclose(velocities(P, times=cl.frame_times()), np.gradient(P, cl.frame_times(), axis=0),
                               atol=1e-3)
    with pytest.raises(skelanim.errors.DataError, match="increasing seconds"):
        velocities(P, times=cl.frame_times()[::-1])
    with pytest.raises(skelanim.errors.DataError, match="give fps"):
        velocities(P)


def test_world_rotations_of_a_clip_are_continuous_along_its_frames():
    """Per-frame conversion from matrices gives w >= 0, which flipped sign between 264 consecutive
    frames of cmu_01_01 (the same rotations; a network target sees jumps). A clip's world rotations
    now keep the sign nearer the previous frame's: the same rotations (as matrices), no flips; a
    batch of poses is converted per pose, as before."""
    from skelanim.math import quat_to_mat3
    a = skelanim.load(asset("bvh/cmu_01_01_forward_jumps.bvh"))
    c = a.clips[0]
    q = world_rotations(a.skeleton, c)
    raw = world_rotations(a.skeleton, c, continuous=False)
    assert (np.sum(raw[1:] * raw[:-1], -1) < 0).sum() > 100
    assert (np.sum(q[1:] * q[:-1], -1) < 0).sum() == 0
    np.testing.assert_allclose(quat_to_mat3(q.astype(np.float64)), quat_to_mat3(raw.astype(np.float64)), atol=1e-6)
    pose = Pose(*c.sample(c.frame_times()[:50]))
    np.testing.assert_array_equal(world_rotations(a.skeleton, pose), raw[:50])


def test_research_helpers_name_what_they_were_given():
    """A clip's name where a clip is wanted gave 'Pose.__new__() takes 4 positional arguments but 24
    were given'; a mirror axis 'w' a bare KeyError."""
    from skelanim.builtin import character
    b = character()
    with pytest.raises(skelanim.errors.DataError, match="the string 'walk' \\(a clip's name"):
        world_positions(b.skeleton, "walk")
    with pytest.raises(skelanim.errors.DataError, match="mirror axis must be one of"):
        mirror_clip(b.skeleton, b.clip("walk"), axis="w")


def test_load_dir_says_when_it_assumes_a_bvh_unit_and_keeps_stated_units(tmp_path):
    """``load_dir(units="m")`` without ``unit_cm`` assumed 1 cm per BVH unit silently (CMU's hips at
    0.16 m); it now warns, naming the variable. ``unit_cm`` applies to files that state no unit
    (BVH), not to a glTF in metres beside them."""
    import shutil
    import warnings
    from skelanim.data import load_dir
    shutil.copy(asset("bvh/cmu_12_01_walk.bvh"), tmp_path / "walk.bvh")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        load_dir(tmp_path, "*.bvh", units="m")
    assert any("state no unit" in str(w.message) and "unit_cm=" in str(w.message) for w in seen)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        ds = load_dir(tmp_path, "*.bvh", units="m", unit_cm=5.644)
    assert not any("state no unit" in str(w.message) for w in seen)
    hips = ds.groups[0].arrays()["positions"][0, :, 0, 1]
    assert 0.8 < np.median(hips) < 1.1                      # CMU's hips in metres
    gl = skelanim.load(asset("gltf/RiggedSimple.gltf"))
    ds2 = load_dir(asset("gltf"), "RiggedSimple.gltf", units="m", unit_cm=5.644)
    assert ds2._scale(gl) == 1.0                             # metres stay metres: unit_cm is for BVH
