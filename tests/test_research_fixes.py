"""Issue 15's 'silently wrong' fixes: BVH frame rates, clips of another skeleton, batch shapes."""
import numpy as np
import pytest

import skelanim
from conftest import asset
from skelanim import Asset, Clip, ClipBank, Crowd, Pose, Skeleton, pose_to_world
from skelanim.cli import main
from skelanim.errors import DataError, SkelanimError
from skelanim.math import quat_from_axis_angle, trs_to_mat
from skelanim.resample import resample_clip, snap_frame_rate


def _bvh_text(angles_deg, frame_time="0.0083333", end_site=True):
    """Two-joint BVH: root with 6 channels, a child rotating about Z by angles_deg[k] at frame k."""
    rows = "\n".join(f"{k * 0.5:.4f} 1 2 0 0 0 {a:.6f} 0 0" for k, a in enumerate(angles_deg))
    end = "    End Site\n    {\n      OFFSET 0 4 0\n    }\n" if end_site else ""
    return (f"HIERARCHY\nROOT Hips\n{{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
            f"  JOINT Arm\n  {{\n    OFFSET 0 3 0\n    CHANNELS 3 Zrotation Yrotation Xrotation\n{end}  }}\n}}\n"
            f"MOTION\nFrames: {len(angles_deg)}\nFrame Time: {frame_time}\n{rows}\n")


def test_snap_frame_rate_to_the_written_digits():
    assert snap_frame_rate(0.0083333, "0.0083333") == 120.0
    assert snap_frame_rate(0.008333, "0.008333") == 120.0          # AV_8Walk: 120.005 before
    assert snap_frame_rate(0.016667, "0.016667") == 60.0
    assert snap_frame_rate(0.033333, "0.033333") == 30.0
    assert snap_frame_rate(0.0333667, "0.0333667") == pytest.approx(30000 / 1001, abs=1e-12)
    assert snap_frame_rate(0.0123, "0.0123") == pytest.approx(1 / 0.0123)   # no rate rounds to it
    assert snap_frame_rate(0.008, "0.008") == 125.0
    assert snap_frame_rate(0.00833, "0.00833") == 120.0              # 1/120 rounds to 0.00833
    assert snap_frame_rate(0.0083, "0.0083") == pytest.approx(1 / 0.0083)   # 0.4 % off: never snapped


def test_bvh_frame_rate_is_snapped_on_load():
    for f in ("cmu_01_01_forward_jumps.bvh", "AV_8Walk_Meredith_HVHA_Rep1.bvh"):
        a = skelanim.load(asset(f"bvh/{f}"))
        assert a.clip().fps == 120.0
        assert a.meta["frame_time"] in (0.0083333, 0.008333)


def test_bvh_fps_resamples_and_keeps_poses_at_common_times(tmp_path):
    ang = 40 * np.sin(np.arange(121) / 7.0)                     # 121 frames at 120 fps: 1 s
    p = tmp_path / "arm.bvh"
    p.write_text(_bvh_text(ang))
    for fps in (30, 50, 47.3):                                   # integer and non-integer ratios
        c = skelanim.load(p, fps=fps).clip()
        # keys every 1/fps and one at the clip's end (1 s): uniform when 1 s is a whole number of frames
        n = int(np.floor(1.0 * fps + 1e-6))
        want = np.arange(n + 1) / fps if n == fps else np.r_[np.arange(n + 1) / fps, 1.0]
        assert c.fps == fps and c.uniform == (n == fps) and c.duration == pytest.approx(1.0, abs=1e-12)
        t = c.frame_times()
        np.testing.assert_allclose(t, want, rtol=0, atol=1e-12)
        # the file's own numbers: a Z rotation lerped in angle between the two neighbouring rows
        # (slerp about one axis), and the root x = 0.5 * row
        u = t * 120.0
        ref_ang = np.interp(u, np.arange(121), ang)
        ref_q = quat_from_axis_angle([0, 0, 1], np.radians(ref_ang))
        arm = c.rotations[:, 1]
        dots = np.abs(np.sum(arm * ref_q, -1))
        assert dots.min() > 1 - 1e-6
        np.testing.assert_allclose(c.translations[:, 0, 0], 0.5 * u, atol=2e-4)
        if fps == 30:    # every 4th row exactly
            np.testing.assert_allclose(np.abs(np.sum(arm * quat_from_axis_angle([0, 0, 1], np.radians(ang[::4])), -1)), 1, atol=1e-6)


def test_fps_for_every_format_and_refused_when_bad(tmp_path, builtin):
    b = skelanim.load("builtin", fps=12.5)
    assert {c.fps for c in b.clips} == {12.5}
    spu = tmp_path / "b.spu"
    assert main(["convert", "builtin", "-o", str(spu)]) == 0
    assert {c.fps for c in skelanim.load(spu, fps=10).clips} == {10.0}
    walk = builtin.clip("walk")
    r = resample_clip(walk, 10)
    t = r.frame_times()
    np.testing.assert_allclose(r.translations, walk.sample(t, loop=False)[0], atol=1e-6)
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(SkelanimError, match="frame rate"):
            skelanim.load("builtin", fps=bad)
    with pytest.raises(SkelanimError, match="BVH"):
        skelanim.load("builtin", end_sites=True)


def test_convert_bvh_fps(tmp_path):
    out = tmp_path / "w.spu"
    assert main(["convert", str(asset("bvh/cmu_12_01_walk.bvh")), "--fps", "30", "-o", str(out)]) == 0
    c = skelanim.load(out).clip()
    d = 523 / 120                    # 4.358 s: 130.75 frames at 30 fps, so a last key at the end
    assert c.fps == 30.0 and c.num_frames == int(np.floor(d * 30 + 1e-6)) + 2
    assert c.duration == pytest.approx(d, abs=1e-6) and c.frame_times()[-2] == pytest.approx(130 / 30)


def test_end_sites_as_joints(tmp_path):
    ang = np.linspace(0, 90, 5)
    p = tmp_path / "arm.bvh"
    p.write_text(_bvh_text(ang, "0.033333"))
    plain = skelanim.load(p)
    a = skelanim.load(p, end_sites=True)
    assert plain.skeleton.names == ("Hips", "Arm") and a.skeleton.names == ("Hips", "Arm", "Arm_End")
    assert plain.meta["end_sites"] == {"Arm": [0.0, 4.0, 0.0]}
    w = pose_to_world(a.skeleton, Pose(*a.clip().sample(a.clip().frame_times(), loop=False)))
    # the tip: root at (0.5 k, 1, 2), arm 3 up, then the End Site 4 along the arm rotated by ang about Z
    th = np.radians(ang)
    ref = np.stack([0.5 * np.arange(5) - 4 * np.sin(th), 1 + 3 + 4 * np.cos(th), np.full(5, 2.0)], 1)
    np.testing.assert_allclose(w[:, 2, :3, 3], ref, atol=1e-5)
    np.testing.assert_allclose(w[:, :2], pose_to_world(plain.skeleton, Pose(*plain.clip().sample(plain.clip().frame_times(), loop=False))), atol=1e-6)
    cmu = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"), end_sites=True)
    assert cmu.skeleton.num_joints == 31 + 7 and "LeftToeBase_End" in cmu.skeleton.names


def _sk(names):
    sk, _ = Skeleton.build(names, [-1, 0, 1], np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)))
    return sk


def test_clip_of_another_skeleton_is_refused():
    F = 3
    clip = lambda n: Clip(n, 30, np.zeros((F, 3, 3)), np.tile([0, 0, 0, 1.0], (F, 3, 1)), np.ones((F, 3, 3)))
    a = Asset(_sk(["a", "b", "c"]), [clip("A")])
    b = Asset(_sk(["a", "b", "d"]), [clip("B")])
    with pytest.raises(DataError, match="another skeleton.*'d' vs 'c'"):
        ClipBank([a.clips[0], b.clips[0]])
    with pytest.raises(DataError, match="another skeleton"):
        Asset(a.skeleton, [b.clips[0]])
    with pytest.raises(DataError, match="another skeleton"):
        Crowd(a.skeleton, [b.clips[0]], 2)
    sk2, _ = Skeleton.build(["a", "b", "c"], [-1, 0, 0], np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)))
    with pytest.raises(DataError, match="parent"):
        ClipBank([a.clips[0]], sk2)
    ClipBank([a.clips[0], clip("fresh")], a.skeleton)       # unstamped clips are accepted
    # the issue's case: two CMU 31-joint files with different joint names
    x, y = skelanim.load(asset("bvh/cmu_01_01_forward_jumps.bvh")), skelanim.load(asset("bvh/cmu_12_01_walk.bvh"))
    assert x.skeleton.num_joints == y.skeleton.num_joints == 31
    with pytest.raises(DataError, match="another skeleton"):
        ClipBank(x.clips + y.clips)


def test_runtime_takes_any_leading_batch_shape(builtin):
    sk = builtin.skeleton
    bank = ClipBank(builtin.clips)
    rng = np.random.default_rng(1)
    ids = rng.integers(0, len(bank), (2, 3, 4))
    t = rng.random((2, 3, 4)) * 2
    p = bank.sample(ids, t)
    assert p.translations.shape == (2, 3, 4, sk.num_joints, 3)
    w = pose_to_world(sk, p)
    assert w.shape == (2, 3, 4, sk.num_joints, 4, 4)
    # an independent per-joint loop on the flattened pose
    L = trs_to_mat(*[np.asarray(x, np.float64).reshape(24, sk.num_joints, -1) for x in p])
    ref = np.empty_like(L)
    for j, q in enumerate(sk.parents):
        ref[:, j] = L[:, j] if q < 0 else ref[:, q] @ L[:, j]
    np.testing.assert_allclose(w.reshape(ref.shape), ref, atol=2e-5)
    m = skelanim.skinning_matrices(sk, w)
    mesh, skin = builtin.merged_skin()
    v = skelanim.skin_lbs(m, mesh.positions, skin.joints, skin.weights)
    assert v.shape == (2, 3, 4, mesh.num_vertices, 3)
    np.testing.assert_allclose(v[1, 2, 3], skelanim.skin_lbs(m[1, 2, 3][None], mesh.positions, skin.joints, skin.weights)[0], atol=1e-5)
    d = skelanim.skin_dqs(m, mesh.positions, skin.joints, skin.weights)
    assert d.shape == v.shape
    with pytest.raises(DataError, match=r"expected translations \(\.\.\., 22, 3\)"):
        pose_to_world(sk, Pose(p.translations[..., :5, :], p.rotations, p.scales))
    with pytest.raises(DataError, match="expected"):
        skelanim.local_to_world(sk, np.zeros((3, 4, 4), np.float32))


def test_load_dir_units_keep_the_inheritance_modes():
    """A unit conversion rebuilt the skeleton without its inheritance modes (componentwise scale in
    blender's sausage FBX became normal), which changes FK wherever a parent scales non-uniformly."""
    import skelanim
    import skelanim.data as sd
    from conftest import asset
    p = asset("fbx/blender_279_sausage_6100_ascii.fbx")
    mode = skelanim.load(p).skeleton.inherit_mode
    assert (mode != 0).any()
    g = sd.load_dir(p.parent, p.name, units="m")
    assert np.array_equal(g[0].skeleton.inherit_mode, mode)
