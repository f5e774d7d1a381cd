import numpy as np
import pytest

from skelanim import Clip, ClipBank, blend2, blend_weighted, Pose
from skelanim.errors import DataError
from skelanim.math import qangle, slerp, qnormalize


def test_sample_hits_frames_and_interpolates(builtin):
    c = builtin.clip("walk")
    ft = c.frame_times()
    T, R, S = c.sample(ft[:5], loop=False)
    np.testing.assert_allclose(T, c.translations[:5], atol=1e-6)
    assert qangle(R, c.rotations[:5]).max() < 1e-3
    mid = (ft[2] + ft[3]) / 2
    T, R, S = c.sample([mid], loop=False)
    np.testing.assert_allclose(T[0], (c.translations[2] + c.translations[3]) / 2, atol=1e-6)
    ref = slerp(c.rotations[2].astype(np.float64), c.rotations[3].astype(np.float64), 0.5)
    assert qangle(R[0], ref).max() < 1e-4


def test_sample_numba_equals_numpy(builtin):
    from skelanim.runtime import sample_frames
    c = builtin.clip("run")
    bank = ClipBank([c])
    t = np.linspace(-1, 3, 97)
    f0, f1, a = bank.frame_coords(np.zeros(97, int), t)
    fast = sample_frames(bank.translations, bank.rotations, bank.scales, f0, f1, a)
    ref = sample_frames(bank.translations, bank.rotations, bank.scales, f0, f1, a, backend="numpy")
    np.testing.assert_allclose(fast.translations, ref.translations, atol=1e-6)
    assert qangle(fast.rotations, ref.rotations).max() < 1e-4


def test_loop_and_clamp(builtin):
    c = builtin.clip("walk")
    d = c.duration
    a = c.sample([0.3], loop=True)
    b = c.sample([0.3 + 2 * d], loop=True)
    np.testing.assert_allclose(a.translations, b.translations, atol=1e-5)
    e = c.sample([d + 5], loop=False)
    np.testing.assert_allclose(e.translations[0], c.translations[-1], atol=1e-6)
    e = c.sample([-5], loop=False)
    np.testing.assert_allclose(e.translations[0], c.translations[0], atol=1e-6)


def test_builtin_clips_loop_seamlessly(builtin):
    for c in builtin.clips:
        np.testing.assert_allclose(c.translations[0], c.translations[-1], atol=1e-5, err_msg=c.name)
        assert qangle(c.rotations[0], c.rotations[-1]).max() < 1e-4, c.name


def test_builtin_character_contract(builtin):
    sk = builtin.skeleton
    assert sk.num_joints >= 20
    for n in ["hips", "spine1", "spine2", "spine3", "neck", "head", "clavicle_l", "upperarm_r", "forearm_l",
              "hand_r", "thigh_l", "shin_r", "foot_l", "toe_r"]:
        sk.index(n)
    mesh, skin = builtin.meshes[0], builtin.skins[0]
    assert mesh.num_vertices >= 5000
    np.testing.assert_allclose(skin.weights.sum(1), 1, atol=1e-6)
    assert (skin.weights >= 0).all() and skin.joints.max() < sk.num_joints
    assert (skin.weights > 0).sum(1).max() >= 2     # smoothly blended
    # closed mesh: every edge is shared by exactly two triangles
    t = mesh.triangles.astype(np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()
    assert [c.name for c in builtin.clips] == ["idle", "walk", "run", "punch"]
    assert all(c.fps == 30 for c in builtin.clips)


def _joint_pos(asset, clip, times):
    from skelanim import pose_to_world
    w = pose_to_world(asset.skeleton, asset.clip(clip).sample(times))
    return {n: w[:, i, :3, 3] for i, n in enumerate(asset.skeleton.names)}


def test_builtin_clips_look_like_what_they_are(builtin):
    """Limits from the body's own proportions (rest pose), not from the clips' output: height h, arm
    = upper arm + forearm (the rest offsets of forearm_r and hand_r)."""
    sk = builtin.skeleton
    h = sk.height()
    arm = float(np.linalg.norm(sk.rest_translations[[sk.index("forearm_r"), sk.index("hand_r")]], axis=1).sum())
    t = np.linspace(0, 1, 31)
    p = _joint_pos(builtin, "walk", t)
    fl, fr = p["foot_l"][:, 2], p["foot_r"][:, 2]
    assert np.corrcoef(fl, fr)[0, 1] < -0.8                # feet alternate
    hl = p["hand_l"][:, 2]
    assert np.corrcoef(hl, fl)[0, 1] < -0.5                # arms swing opposite the legs
    # a walking foot swings fore-aft by about a step length, ~0.4 h in human gait: at least half that
    assert np.ptp(fl) > 0.2 * h
    run = _joint_pos(builtin, "run", np.linspace(0, 2 / 3, 21))
    assert np.ptp(run["foot_l"][:, 2]) > np.ptp(fl)        # run strides farther
    pu = _joint_pos(builtin, "punch", np.linspace(0, 1, 31))
    reach_r = pu["hand_r"][:, 2] - pu["spine3"][:, 2]
    reach_l = pu["hand_l"][:, 2] - pu["spine3"][:, 2]
    # the striking hand goes out to most of the arm's length in front of the chest and comes back
    assert reach_r.max() > 0.8 * arm and np.ptp(reach_r) > 0.5 * arm
    # the guard hand stays in: well short of the striking one, and moves far less
    assert reach_r.max() > reach_l.max() + 0.3 * arm and np.ptp(reach_l) < 0.6 * np.ptp(reach_r)
    idle = _joint_pos(builtin, "idle", np.linspace(0, 2, 61))
    assert np.ptp(idle["foot_l"], axis=0).max() < 0.01 * h   # idle keeps its feet planted (under 1% of h)


def _poses(seed, N=4, J=6):
    rng = np.random.default_rng(seed)
    return Pose(rng.normal(size=(N, J, 3)).astype(np.float32), qnormalize(rng.normal(size=(N, J, 4))).astype(np.float32),
                rng.uniform(0.5, 2, (N, J, 3)).astype(np.float32))


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_blend2_endpoints_and_mid(backend):
    A, B = _poses(1), _poses(2)
    r0 = blend2(A, B, 0.0, backend=backend)
    r1 = blend2(A, B, 1.0, backend=backend)
    np.testing.assert_allclose(r0.translations, A.translations, atol=1e-6)
    np.testing.assert_allclose(r1.scales, B.scales, atol=1e-6)
    assert qangle(r0.rotations, A.rotations).max() < 1e-3 and qangle(r1.rotations, B.rotations).max() < 1e-3
    f = np.array([0.5, 0.25, 0.75, 0.1], np.float32)
    m = blend2(A, B, f, backend=backend)
    ref = slerp(A.rotations.astype(np.float64), B.rotations.astype(np.float64), f[:, None, None].astype(np.float64))
    assert qangle(m.rotations, ref).max() < 1e-4
    np.testing.assert_allclose(m.translations, A.translations + (B.translations - A.translations) * f[:, None, None], atol=1e-5)


def test_blend_weighted_masks():
    A, B = _poses(3), _poses(4)
    masks = np.array([[1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]], np.float32)
    r = blend_weighted([A, B], [1.0, 1.0], masks)
    np.testing.assert_allclose(r.translations[:, :3], A.translations[:, :3], atol=1e-6)
    np.testing.assert_allclose(r.translations[:, 3:], B.translations[:, 3:], atol=1e-6)
    r = blend_weighted([A, B], [0.5, 0.5])
    mid = blend2(A, B, 0.5)
    np.testing.assert_allclose(r.translations, mid.translations, atol=1e-5)
    assert qangle(r.rotations, mid.rotations).max() < 1e-3   # nlerp vs slerp at the midpoint: same
    with pytest.raises(DataError):
        blend_weighted([A, B], [np.nan, 1])


def test_clip_rejects_nan():
    with pytest.raises(DataError, match="NaN"):
        Clip("x", 30, np.full((2, 1, 3), np.nan), np.tile([0, 0, 0, 1.0], (2, 1, 1)), np.ones((2, 1, 3)))


@pytest.mark.parametrize("case", ["plain", "unnormalized", "flipped", "nan_t", "inf_s", "nan_r", "zero_q", "huge_q",
                                  "near_unit", "orthogonal"])
def test_clip_checks_compiled_pass_agrees_with_numpy(case, monkeypatch):
    """A large clip's rows go through one compiled pass (``clip._rows_plain``) that only says "no
    change, all valid" when that is certain; everything else goes to the NumPy checks. Each case
    builds the same clip with the compiled pass and with the NumPy checks alone: the same arrays
    (bit for bit) or the same error."""
    from skelanim import clip as clip_mod
    from skelanim.errors import DataError
    from skelanim.runtime import _kernels
    if not _kernels.available():
        pytest.skip("numba missing: only the NumPy checks exist")
    rng = np.random.default_rng(3)
    F, J = 120, 40
    T = rng.normal(size=(F, J, 3)).astype(np.float32)
    S = np.ones((F, J, 3), np.float32)
    R = np.cumsum(rng.normal(0, 0.05, (F, J, 4)), 0) + [0, 0, 0, 4]
    R = (R / np.linalg.norm(R, axis=-1, keepdims=True)).astype(np.float32)
    if case == "unnormalized":
        R[7, 3] *= 1.01
    elif case == "flipped":
        R[50:, 5] *= -1
    elif case == "nan_t":
        T[100, 2, 1] = np.nan
    elif case == "inf_s":
        S[3, 39, 2] = np.inf
    elif case == "nan_r":
        R[119, 0, 3] = np.nan
    elif case == "zero_q":
        R[10, 10] = 0
    elif case == "huge_q":
        R[10, 10] = 1e30
    elif case == "near_unit":
        R[20, 20] *= np.float32(1 + 9e-7)        # within the NumPy check's 1e-6, not the pass's 5e-7
    elif case == "orthogonal":
        R[30, 30] = [1, 0, 0, 0]
        R[29, 30] = [0, 1, 0, 0]                 # dot 0 with the next frame: the NumPy sign rule
    assert R.size >= 4096

    def build():
        try:
            c = Clip("c", 30, T.copy(), R.copy(), S.copy())
            return c.translations, c.rotations, c.scales
        except DataError as e:
            return str(e)

    fast = build()
    calls = []
    real = _kernels.clip_rows_plain
    monkeypatch.setattr(clip_mod, "_rows_plain", lambda t, r, s: False)
    slow = build()
    monkeypatch.setattr(clip_mod, "_rows_plain", lambda t, r, s: calls.append(1) or real(t, r, s))
    assert build() is not None and calls          # the compiled pass did run for this size
    if isinstance(slow, str):
        assert fast == slow
    else:
        assert all(np.array_equal(a, b) for a, b in zip(fast, slow))
    assert bool(real(T, R, S)) == (case == "plain")


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_blend2_refuses_poses_of_other_shapes_and_takes_tuples_and_one_character(backend):
    """Poses of different character or joint counts are a DataError on both backends (the compiled
    one read past the smaller pose's end: uninitialised values, a character dropped); a wrong
    number of factors too; 3-tuples, float64 and one character's (J, ...) arrays are taken
    (float32 back)."""
    from skelanim.builtin import character
    from skelanim.errors import DataError
    from skelanim.runtime import Pose, blend2
    a = character()
    walk, run = a.clips[1], a.clips[2]
    pa, pb = Pose(*walk.sample([0.1, 0.2])), Pose(*run.sample([0.3]))
    for x, y in ((pa, pb), (pb, pa), (pa, Pose(*(v[:, :10] for v in pa)))):
        with pytest.raises(DataError, match="differ in shape"):
            blend2(x, y, 0.5, backend=backend)
    with pytest.raises(DataError, match="one per character"):
        blend2(pa, pa, [0.1, 0.2, 0.3], backend=backend)
    with pytest.raises(DataError, match="out must be a pose"):
        blend2(pa, pa, 0.5, out=Pose(*(v[:1] for v in pa)), backend=backend)
    pc = Pose(*walk.sample([0.5, 0.6]))
    ref = blend2(pa, pc, np.float32([0.25, 0.75]), backend=backend)
    tup = blend2(tuple(pa), tuple(pc), [0.25, 0.75], backend=backend)
    f64 = blend2(Pose(*(v.astype(np.float64) for v in pa)), pc, [0.25, 0.75], backend=backend)
    for got in (tup, f64):
        assert isinstance(got, Pose) and all(g.dtype == np.float32 for g in got)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, atol=1e-6)
    one = blend2(Pose(*(v[1] for v in pa)), Pose(*(v[1] for v in pc)), 0.75, backend=backend)
    assert one.translations.shape == (a.skeleton.num_joints, 3)
    for g, r in zip(one, ref):
        np.testing.assert_allclose(g, r[1], atol=1e-6)
