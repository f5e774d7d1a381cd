"""IK: two-bone and aim, checked by geometry (distances and angles of the solved chain, recomputed
by forward kinematics from the corrected local pose), not by the solver's own numbers."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from skelanim import Skeleton, Pose, pose_to_world
from skelanim.math import qnormalize, qrotate, qangle
from skelanim.runtime.ik import two_bone_ik, aim_ik, apply_corrections


def _chain(rng, n):
    """N random 4-joint chains (root, start, mid, end) with random bone lengths and rotations."""
    sk, _ = Skeleton.build(["root", "start", "mid", "end"], [-1, 0, 1, 2],
                           np.zeros((4, 3), np.float32), np.tile(np.array([0, 0, 0, 1], np.float32), (4, 1)))
    T = np.zeros((n, 4, 3))
    T[:, 1] = rng.normal(0, 0.3, (n, 3))
    T[:, 2] = rng.normal(0, 1, (n, 3)) * rng.uniform(0.2, 1.5, (n, 1))
    T[:, 3] = rng.normal(0, 1, (n, 3)) * rng.uniform(0.2, 1.5, (n, 1))
    R = qnormalize(rng.normal(size=(n, 4, 4)))
    S = np.ones((n, 4, 3))
    return sk, Pose(T.astype(np.float32), R.astype(np.float32), S.astype(np.float32))


def _case(seed, n=8):
    """A generator, n random chains (``_chain``), their world matrices and n random targets."""
    rng = np.random.default_rng(seed)
    sk, pose = _chain(rng, n)
    return rng, sk, pose, pose_to_world(sk, pose), rng.normal(0, 3, (n, 3))


def _solve(sk, pose, target, pole, weight=1.0, soft=1.0):
    w = pose_to_world(sk, pose)
    ks, km, reached = two_bone_ik(w, 1, 2, 3, target, pole, weight=weight, soft=soft)
    r = pose.rotations.copy()
    apply_corrections(r, 1, ks)
    apply_corrections(r, 2, km)
    return w, pose_to_world(sk, Pose(pose.translations, r, pose.scales)), reached


@settings(max_examples=40)
@given(st.integers(0, 2 ** 31 - 1))
def test_two_bone_reaches_every_reachable_target(seed):
    rng = np.random.default_rng(seed)
    n = 16
    sk, pose = _chain(rng, n)
    w = pose_to_world(sk, pose)
    s, m, e = (w[:, j, :3, 3].astype(np.float64) for j in (1, 2, 3))
    a, b = np.linalg.norm(m - s, axis=1), np.linalg.norm(e - m, axis=1)
    # a reachable target: distance in [|a - b|, a + b], random direction
    frac = rng.uniform(0.02, 0.98, n)
    dist = np.abs(a - b) + frac * (a + b - np.abs(a - b))
    dirs = qnormalize(rng.normal(size=(n, 3)))
    target = s + dirs * dist[:, None]
    pole = rng.normal(size=(n, 3))
    w0, w1, reached = _solve(sk, pose, target, pole)
    assert reached.all()
    end = w1[:, 3, :3, 3]
    err = np.linalg.norm(end - target, axis=1)
    assert (err <= 1e-4 * (a + b)).all(), err.max()
    # bone lengths kept, start joint not moved
    np.testing.assert_allclose(np.linalg.norm(w1[:, 2, :3, 3] - w1[:, 1, :3, 3], axis=1), a, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(w1[:, 3, :3, 3] - w1[:, 2, :3, 3], axis=1), b, rtol=1e-4)
    np.testing.assert_allclose(w1[:, 1, :3, 3], w0[:, 1, :3, 3], atol=1e-6)
    # the mid joint bends towards the pole side of the start -> target axis
    u = dirs
    mid = w1[:, 2, :3, 3] - s
    pp = pole - np.sum(pole * u, 1, keepdims=True) * u
    mp = mid - np.sum(mid * u, 1, keepdims=True) * u
    ok = (np.linalg.norm(pp, axis=1) > 1e-3) & (np.linalg.norm(mp, axis=1) > 1e-3 * a)
    assert (np.sum(pp * mp, 1)[ok] > 0).all()


@settings(max_examples=20)
@given(st.integers(0, 2 ** 31 - 1))
def test_two_bone_weight_zero_is_identity_and_unreachable_points_at_target(seed):
    rng, sk, pose, w, target = _case(seed)
    w0, w1, _ = _solve(sk, pose, target, rng.normal(size=(8, 3)), weight=0.0)
    np.testing.assert_allclose(w1, w0, atol=1e-5)
    s = w[:, 1, :3, 3]
    a = np.linalg.norm(w[:, 2, :3, 3] - s, axis=1)
    b = np.linalg.norm(w[:, 3, :3, 3] - w[:, 2, :3, 3], axis=1)
    far = s + qnormalize(rng.normal(size=(8, 3))) * (a + b)[:, None] * 1.5
    _, w2, reached = _solve(sk, pose, far, rng.normal(size=(8, 3)))
    assert not reached.any()
    d_end = w2[:, 3, :3, 3] - s
    np.testing.assert_allclose(np.linalg.norm(d_end, axis=1), a + b, rtol=1e-4)          # straight
    cos = np.sum(d_end * (far - s), 1) / np.linalg.norm(d_end, axis=1) / np.linalg.norm(far - s, axis=1)
    assert (cos > 1 - 1e-6).all()                                                           # towards it


def test_soft_ik_slows_down_near_full_extension():
    rng = np.random.default_rng(3)
    sk, pose = _chain(rng, 1)
    pose.translations[0, 2] = [0, 1.0, 0.1]          # bones of similar length: 0.5 of the reach is valid
    pose.translations[0, 3] = [0, 0.9, 0.2]
    w = pose_to_world(sk, pose)
    s = w[0, 1, :3, 3]
    L = np.linalg.norm(w[0, 2, :3, 3] - s) + np.linalg.norm(w[0, 3, :3, 3] - w[0, 2, :3, 3])
    reach = []
    for d in (0.5, 0.9, 1.0, 1.2):
        t = s + np.array([0, 0, 1.0]) * d * L
        _, w1, _ = _solve(sk, pose, t[None], np.array([[0, 1.0, 0]]), soft=0.8)
        reach.append(np.linalg.norm(w1[0, 3, :3, 3] - s) / L)
    assert reach[0] == pytest.approx(0.5, abs=1e-4)                  # below the soft ratio: exact
    assert 0.8 < reach[1] < 0.9 and reach[1] < reach[2] < reach[3] < 1.0


@settings(max_examples=20)
@given(st.integers(0, 2 ** 31 - 1))
def test_aim_points_the_forward_axis_at_the_target_with_up_towards_pole(seed):
    rng, sk, pose, w, target = _case(seed)
    fwd, up = np.array([0, 0, 1.0]), np.array([0, 1.0, 0])
    pole = np.array([0, 1.0, 0])
    k = aim_ik(w, 3, target, forward=fwd, up=up, pole=pole)
    r = pose.rotations.copy()
    apply_corrections(r, 3, k)
    w1 = pose_to_world(sk, Pose(pose.translations, r, pose.scales))
    R = w1[:, 3, :3, :3].astype(np.float64)
    f = R @ fwd
    to = target - w1[:, 3, :3, 3]
    cos = np.sum(f * to, 1) / np.linalg.norm(f, axis=1) / np.linalg.norm(to, axis=1)
    assert (cos > 1 - 1e-6).all()
    u = R @ up                                                         # up, forward and pole coplanar
    n = np.cross(f, pole)
    ok = np.linalg.norm(n, axis=1) > 1e-2
    assert (np.abs(np.sum(u * n, 1))[ok] / np.linalg.norm(n, axis=1)[ok]).max() < 1e-4
    assert (np.sum(u * pole, 1)[ok] > -1e-6).all()                     # on the pole's side
    np.testing.assert_allclose(w1[:, :3, :3, 3], w[:, :3, :3, 3], atol=1e-6)
    k0 = aim_ik(w, 3, target, forward=fwd, up=up, pole=pole, weight=0.0)
    assert qangle(k0, np.array([0, 0, 0, 1.0])).max() < 1e-6


def test_ik_in_the_animator_legs_and_look_at(builtin):
    """Two-bone IK on the built-in legs and a look-at over spine2 → neck → head, run by the layer
    stack after the pose: the ankles land on their targets, the head's forward (+Z) axis points at
    the target, the bone lengths stay; weight 0 gives back the animated pose."""
    from skelanim import Animator
    sk = builtin.skeleton
    anim = Animator(sk, builtin.clips, clip="walk")
    ref = anim.update(0.3).world.copy()
    legs = [anim.stack.ik.add_two_bone(f"thigh_{s}", f"shin_{s}", f"foot_{s}") for s in "lr"]
    look = anim.stack.ik.add_aim(["spine2", "neck", "head"], [0.2, 0.4, 1.0])
    tl = ref[0, sk.index("foot_l"), :3, 3] + [0.05, 0.12, 0.08]
    tr = ref[0, sk.index("foot_r"), :3, 3] + [-0.03, 0.2, -0.05]
    target = np.array([[1.0, 1.9, 2.0]])
    anim.stack.ik.set(legs[0], target=tl)
    anim.stack.ik.set(legs[1], target=tr)
    anim.stack.ik.set(look, target=target)
    f = anim.evaluate()
    for s, t in (("l", tl), ("r", tr)):
        assert np.linalg.norm(f.world[0, sk.index(f"foot_{s}"), :3, 3] - t) < 1e-4
        for a, b in ((f"thigh_{s}", f"shin_{s}"), (f"shin_{s}", f"foot_{s}")):
            L0 = np.linalg.norm(ref[0, sk.index(a), :3, 3] - ref[0, sk.index(b), :3, 3])
            L1 = np.linalg.norm(f.world[0, sk.index(a), :3, 3] - f.world[0, sk.index(b), :3, 3])
            assert L1 == pytest.approx(L0, rel=1e-4)
    h = f.world[0, sk.index("head")]
    fwd = h[:3, :3] @ np.array([0, 0, 1.0])
    to = target[0] - h[:3, 3]
    assert fwd @ to / np.linalg.norm(fwd) / np.linalg.norm(to) > 1 - 1e-5
    for j in (legs[0], legs[1], look):
        anim.stack.ik.set(j, weight=0.0)
    np.testing.assert_allclose(anim.evaluate().world, ref, atol=1e-5)


def test_feet_follow_a_slope_and_lock_during_contact(builtin):
    """plant_feet on a slope (height 0.2 x): each ankle is at its animated height plus the ground
    under it; with root motion a foot in contact stays put in the world while the body walks on."""
    from skelanim import Animator
    from skelanim.builtin import root_motions
    sk = builtin.skeleton
    anim = Animator(sk, builtin.clips, clip="walk", root_motion="apply", motions=root_motions())
    plain = Animator(sk, builtin.clips, clip="walk", root_motion="apply", motions=root_motions())
    slope = lambda x, z: 0.2 * x
    anim.stack.place(position=(0.5, 0, 0))
    plain.stack.place(position=(0.5, 0, 0))
    anim.stack.ik.plant_feet([("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")], ground=slope)
    j = sk.index("foot_l")
    feet = anim.stack.ik.feet
    drift, held, run, last = [], [], 0, None
    for _ in range(40):
        f, g = anim.update(1 / 30), plain.update(1 / 30)
        p, q = f.world[0, j, :3, 3], g.world[0, j, :3, 3]
        assert p[1] == pytest.approx(q[1] + slope(p[0], p[2]), abs=2e-3)
        if feet["locked"][0, 0]:
            w = feet["where"][0, 0, [0, 2]].copy()
            drift.append(np.linalg.norm(p[[0, 2]] - w))      # the ankle is where it was planted
            run = run + 1 if last is not None and np.allclose(w, last) else 1
            last = w
            held.append(run)
        else:
            last = None
    assert max(held) >= 5 and max(drift) < 1e-3          # held still for several frames


def _kernels_or_skip():
    from skelanim.runtime import _kernels
    if not _kernels.wait():
        pytest.skip("Numba kernels unavailable (SKELANIM_NO_NUMBA or no numba)")


@settings(max_examples=15)
@given(st.integers(0, 2 ** 31 - 1))
def test_compiled_two_bone_and_aim_agree_with_the_numpy_reference(seed):
    """Random chains, reachable and unreachable targets, soft, twist, weights, and the degenerate
    cases (target on the start joint, pole along the axis): the kernels give the reference's
    corrections (as rotations: q and -q alike)."""
    _kernels_or_skip()
    rng = np.random.default_rng(seed)
    n = 24
    sk, pose = _chain(rng, n)
    w = pose_to_world(sk, pose)
    s = w[:, 1, :3, 3].astype(np.float64)
    target = s + rng.normal(0, 1.5, (n, 3))
    target[0] = s[0]                                           # on the start joint
    pole = rng.normal(size=(n, 3))
    pole[1] = target[1] - s[1]                                 # along the start -> target axis
    kw = dict(weight=rng.uniform(0, 1, n), soft=rng.uniform(0.5, 1, n), twist=rng.uniform(-1, 1, n))
    ref = two_bone_ik(w, 1, 2, 3, target, pole, backend="numpy", **kw)
    got = two_bone_ik(w, 1, 2, 3, target, pole, backend="numba", **kw)
    # 1e-5 rad: float64 rounding differences are amplified where a shortest arc is near 180°
    # (worst of 400 seeds 1.6e-6, aim; a wrong formula is off by far more)
    for a, b in zip(ref[:2], got[:2]):
        assert qangle(a, b).max() < 1e-5
    np.testing.assert_array_equal(ref[2], got[2])
    f, u = rng.normal(size=3), rng.normal(size=3)
    for kwargs in (dict(pole=rng.normal(size=(n, 3))), dict(pole=None),
                   dict(pole=None, aim_from=w[:, 3, :3, 3], aim_dir=rng.normal(size=(n, 3)))):
        a = aim_ik(w, 2, target, forward=f, up=u, weight=kw["weight"], backend="numpy", **kwargs)
        b = aim_ik(w, 2, target, forward=f, up=u, weight=kw["weight"], backend="numba", **kwargs)
        assert qangle(a, b).max() < 1e-5


def test_compiled_rig_agrees_with_the_numpy_reference(builtin):
    """A crowd with planted feet, a knee-bending leg target and a spine2 → neck → head look-at, stepped
    with the kernels and with the NumPy reference (a full local-to-world per aim joint): same poses."""
    _kernels_or_skip()
    from skelanim import Crowd
    sk = builtin.skeleton
    rng = np.random.default_rng(7)
    n = 150                                       # above the threaded block size
    t = rng.uniform(0, 1, n)
    crowds = []
    for backend in ("numpy", "auto"):
        c = Crowd(sk, builtin.clips, n, clip="walk", time=t)
        c.ik.plant_feet([("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")])
        look = c.ik.add_aim(["spine2", "neck", "head"], [0.2, 0.4, 1.0])
        c.ik.set(look, target=rng.normal([0, 1.6, 2.0], 0.5, (n, 3)) if backend == "numpy" else crowds[0].ik.jobs[look]["target"])
        c.ik.backend = backend
        crowds.append(c)
    for _ in range(4):
        a, b = (c.update(1 / 30).world.copy() for c in crowds)
        np.testing.assert_allclose(b, a, atol=2e-5)
    # with the look-at off, the feet alone; with everything off, the animated pose
    for c in crowds:
        for j in range(len(c.ik.jobs)):
            c.ik.set(j, weight=0.0)
    a, b = (c.update(1 / 30).world.copy() for c in crowds)
    np.testing.assert_allclose(b, a, atol=2e-5)
