"""The vectorized pose kernels (issue 16): sample, blend, blend nlerp, pose_to_world and the fused
frame kernel behind ``sample_blend_world``, each against the NumPy reference path (trigonometric
slerp, matmul chain level by level), at random times between keys, at clip ends, on a non-uniform
clip with a step key, with joint counts that leave a vector remainder, with strided arrays, and
with the character split into blocks (threads)."""
import numpy as np
import pytest

import skelanim
from skelanim.bench import synthetic_skeleton, synthetic_clips
from skelanim.clip import Clip, ClipBank
from skelanim.math import qnormalize, qangle
from skelanim.runtime import Pose, blend2, pose_to_world, sample_frames, _kernels
from skelanim.runtime.frame import sample_blend_world
from skelanim.skeleton import Skeleton

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="numba missing: only the NumPy path exists")


def _qclose(a, b, tol=5e-5):
    """Rotation angle between a and b under tol radians (q and -q: one rotation). The polynomial
    slerp is within 2e-5 rad of the trigonometric one (test_math)."""
    assert qangle(np.asarray(a, np.float64), np.asarray(b, np.float64)).max() < tol


def _wclose(got, ref):
    """World matrices: the slerp's 2e-5 rad times the lever arm, plus float32 rounding down the chain."""
    np.testing.assert_allclose(got, ref, atol=2e-5 * max(1.0, float(np.abs(ref).max())))


def _pose_close(got, ref, tol=2e-6):
    np.testing.assert_allclose(got.translations, ref.translations, atol=tol)
    np.testing.assert_allclose(got.scales, ref.scales, atol=tol)
    _qclose(got.rotations, ref.rotations)


def _bank(sk, seed=3):
    """A uniform 30 fps clip with scales and a non-uniform clip with a step (two keys at 0.4 s)."""
    rng = np.random.default_rng(seed)
    J = sk.num_joints
    uni = synthetic_clips(sk, n_clips=1, frames=17, seed=seed)[0]
    uni = Clip("uni", 30.0, uni.translations, uni.rotations,
               rng.uniform(0.6, 1.5, uni.scales.shape).astype(np.float32))
    times = np.array([0.0, 0.1, 0.25, 0.4, 0.4, 0.7, 1.3])
    F = len(times)
    nonuni = Clip("keys", 30.0, rng.normal(0, 0.2, (F, J, 3)).astype(np.float32),
                  qnormalize(rng.normal(size=(F, J, 4))).astype(np.float32),
                  rng.uniform(0.7, 1.3, (F, J, 3)).astype(np.float32), times=times)
    return ClipBank([uni, nonuni])


def _case(J, N, seed):
    sk = synthetic_skeleton(J=J, seed=seed)
    bank = _bank(sk, seed)
    rng = np.random.default_rng(seed)
    ids_a = rng.integers(0, 2, N)
    ids_b = 1 - ids_a
    d = bank.durations
    ta = rng.uniform(0, d[ids_a])
    tb = rng.uniform(0, d[ids_b])
    ends = np.array([0.0, d[ids_a[min(1, N - 1)]], 0.4, 0.4 - 1e-9])   # clip start and end, the step, just before it
    ta[:4] = ends[:min(N, 4)]
    tb[:3] = np.array([d[ids_b[0]], 0.0, 0.4])[:min(N, 3)]
    f = rng.uniform(0, 1, N).astype(np.float32)
    f[:2] = np.array([0.0, 1.0], np.float32)[:min(N, 2)]
    return sk, bank, bank.frame_coords(ids_a, ta), bank.frame_coords(ids_b, tb), f


def _reference(sk, bank, ca, cb, f):
    arrs = (bank.translations, bank.rotations, bank.scales)
    a = sample_frames(*arrs, *ca, backend="numpy")
    b = sample_frames(*arrs, *cb, backend="numpy")
    pose = blend2(a, b, f, backend="numpy")
    return a, b, pose, pose_to_world(sk, pose, backend="numpy")


@pytest.mark.parametrize("J,N", [(13, 37), (67, 5), (1, 3), (21, 1)])
def test_fused_frame_matches_numpy_reference(J, N):
    sk, bank, ca, cb, f = _case(J, N, seed=J + N)
    _, _, ref_pose, ref_world = _reference(sk, bank, ca, cb, f)
    pose, world = sample_blend_world(sk, bank, ca, cb, f)
    _pose_close(pose, ref_pose)
    _wclose(world, ref_world)
    # the fused kernel runs the separate kernels' loops: the pose is theirs bit for bit; its world
    # chain is float32 (pose_to_world keeps float64 3x3 products): equal to float32 rounding
    arrs = (bank.translations, bank.rotations, bank.scales)
    sep = blend2(sample_frames(*arrs, *ca), sample_frames(*arrs, *cb), f)
    for a, b in zip(pose, sep):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(world, pose_to_world(sk, sep), rtol=0, atol=3e-7 * max(1.0, float(np.abs(world).max())))


@pytest.mark.parametrize("J,N", [(13, 37), (67, 5)])
def test_each_kernel_matches_numpy_reference(J, N):
    sk, bank, ca, cb, f = _case(J, N, seed=2 * J + N)
    A, B, ref_pose, ref_world = _reference(sk, bank, ca, cb, f)
    arrs = (bank.translations, bank.rotations, bank.scales)
    _pose_close(sample_frames(*arrs, *ca), A)
    _pose_close(sample_frames(*arrs, *cb), B)
    _pose_close(blend2(A, B, f), ref_pose)
    _pose_close(blend2(A, B, f, rotation="nlerp"), blend2(A, B, f, rotation="nlerp", backend="numpy"))
    _wclose(pose_to_world(sk, ref_pose), ref_world)


def test_frame_at_keys_is_the_key_pose():
    """Closed form: at a key time with factor 0 the frame is that key's pose; world = the chain of
    the key's local matrices (NumPy matmul)."""
    sk = synthetic_skeleton(J=9, seed=4)
    bank = _bank(sk, 4)
    kt = bank.clips[1].times
    N = len(kt) - 1
    ca = bank.frame_coords(np.ones(N, np.int64), kt[1:], loop=False)   # keys 1..F-1 (the last: clamped, not wrapped)
    cb = bank.frame_coords(np.zeros(N, np.int64), np.zeros(N))
    pose, world = sample_blend_world(sk, bank, ca, cb, np.zeros(N, np.float32))
    keys = [k + 1 if k + 1 < N and kt[k + 2] == kt[k + 1] else k for k in range(N)]   # at a step: the later key
    rows = bank.offsets[1] + 1 + np.array(keys)
    np.testing.assert_allclose(pose.translations, bank.translations[rows], atol=1e-6)
    np.testing.assert_allclose(pose.scales, bank.scales[rows], atol=1e-6)
    _qclose(pose.rotations, bank.rotations[rows])
    from skelanim.math import trs_to_mat
    local = trs_to_mat(bank.translations[rows], bank.rotations[rows], bank.scales[rows]).astype(np.float64)
    ref = local.copy()
    for j in range(sk.num_joints):                                 # parents first
        p = sk.parents[j]
        if p >= 0:
            ref[:, j] = ref[:, p] @ local[:, j]
    _wclose(world, ref)


def test_fused_frame_in_blocks_matches_one_thread(monkeypatch):
    from skelanim.runtime import _parallel_kernels
    sk, bank, ca, cb, f = _case(13, 40, seed=9)
    one = sample_blend_world(sk, bank, ca, cb, f)
    arrs = (bank.translations, bank.rotations, bank.scales)
    N, J = len(f), sk.num_joints
    out = [np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32), np.empty((N, J, 3), np.float32),
           np.empty((N, J, 4, 4), np.float32)]
    q = np.empty((3, 14 * J + 16), np.float32)                                  # each block's scratch rows
    _parallel_kernels._frame_par(*arrs, *ca, *cb, f, sk.parents, *out, q, 3)   # 3 blocks, whatever the cores
    for a, b in zip(out, (*one[0], one[1])):
        assert np.array_equal(a, b)
    monkeypatch.setattr(_parallel_kernels, "MIN_PER_THREAD", 4)
    prev = skelanim.get_threads()
    skelanim.set_threads(2)
    try:
        two = sample_blend_world(sk, bank, ca, cb, f)
    finally:
        skelanim.set_threads(prev)
    assert np.array_equal(two[1], one[1])


def test_strided_inputs_and_outputs():
    """The kernels walk 1-D views of C-contiguous rows; strided arrays go through contiguous copies
    (inputs) and stand-ins copied back (outputs), with the same results."""
    sk, bank, ca, cb, f = _case(13, 20, seed=11)
    A, B, ref_pose, ref_world = _reference(sk, bank, ca, cb, f)
    As = Pose(*(np.repeat(x, 2, axis=0)[::2] for x in A))            # strided views, same values
    Bs = Pose(*(np.repeat(x, 2, axis=0)[::2] for x in B))
    assert not As.rotations.flags.c_contiguous
    big = Pose(*(np.full((20, 13, k, 2), np.nan, np.float32) for k in (3, 4, 3)))
    out = Pose(*(x[..., 0] for x in big))                              # strided outputs
    blend2(As, Bs, f, out=out)
    _pose_close(out, ref_pose)
    arrs = (bank.translations, bank.rotations, bank.scales)
    sample_frames(*arrs, *ca, out=out)
    _pose_close(out, A)
    w = np.full((20, 13, 4, 4, 2), np.nan, np.float32)[..., 0]
    pose_to_world(sk, Pose(*(np.repeat(x, 2, axis=0)[::2] for x in ref_pose)), out=w)
    _wclose(w, ref_world)
    pw = np.full((20, 13, 4, 4, 2), np.nan, np.float32)[..., 0]
    p, world = sample_blend_world(sk, bank, ca, cb, f, out_pose=out, out_world=pw)
    assert world is pw and p is out
    _pose_close(out, ref_pose)
    _wclose(pw, ref_world)


def test_inherit_skeleton_takes_the_inherit_kernel():
    sk, bank, ca, cb, f = _case(13, 12, seed=12)
    mode = np.zeros(13, np.uint8)
    mode[2::3] = 1                                                     # ufbx "ignore parent scale"
    sk2 = Skeleton.build(list(sk.names), sk.parents, sk.rest_translations, sk.rest_rotations,
                         inherit_mode=mode)[0]
    assert sk2.compensates_scale
    _, _, ref_pose, _ = _reference(sk, bank, ca, cb, f)
    pose, world = sample_blend_world(sk2, bank, ca, cb, f)
    _pose_close(pose, ref_pose)
    _wclose(world, pose_to_world(sk2, ref_pose, backend="numpy"))
    with pytest.raises(skelanim.SkelanimError, match="NaN or inf"):
        sample_blend_world(sk, bank, ca, cb, np.full(12, np.nan, np.float32))


def test_layer_stack_kernel_matches_reference_with_masked_joints():
    """blend_layers' vectorized passes: joints a mask zeroes keep exactly what they had, the first
    override layer is an exact copy, the rest pose fills in under the threshold, additive on top;
    all against the NumPy reference at 1 and at 2 threads (forced blocks)."""
    from skelanim.runtime.blending import blend_layers
    rng = np.random.default_rng(21)
    L, N, J = 3, 30, 19
    lay = Pose(rng.normal(0, 0.3, (L, N, J, 3)).astype(np.float32),
               qnormalize(rng.normal(size=(L, N, J, 4))).astype(np.float32),
               rng.uniform(0.5, 1.5, (L, N, J, 3)).astype(np.float32))
    rest = Pose(rng.normal(0, 0.3, (J, 3)).astype(np.float32), qnormalize(rng.normal(size=(J, 4))).astype(np.float32),
                np.ones((J, 3), np.float32))
    rows = np.where(rng.random((N, L)) < 0.8, np.arange(N)[:, None], -1)
    w = rng.uniform(0, 1, (N, L)).astype(np.float32)
    w[::5, 0] = 0.0
    w[1::7, 1] = 0.03                                   # under the 0.1 threshold: the rest pose fills in
    masks = rng.uniform(0, 1, (3, J)).astype(np.float32)
    masks[:, ::3] = 0.0                                  # joints these layers never touch
    masks[2] = 1.0
    mi = rng.integers(0, 3, (N, L))
    modes = np.zeros((N, L), np.int8)
    modes[:, 2] = 1                                      # the last slot additive
    args = (lay, rows, w, masks, mi, modes, rest)
    ref = blend_layers(*args, backend="numpy")
    from skelanim.runtime import _parallel_kernels
    for threads in (1, 2):
        prev = skelanim.get_threads()
        skelanim.set_threads(threads)
        old = _parallel_kernels.MIN_PER_THREAD
        _parallel_kernels.MIN_PER_THREAD = 4
        try:
            got = blend_layers(*args)
        finally:
            _parallel_kernels.MIN_PER_THREAD = old
            skelanim.set_threads(prev)
        np.testing.assert_allclose(got.translations, ref.translations, atol=2e-6)
        np.testing.assert_allclose(got.scales, ref.scales, atol=2e-6)
        _qclose(got.rotations, ref.rotations)
    # exact bits: one override layer at full weight on all joints and no other layer = a copy of it
    solo = blend_layers(lay, np.where(np.arange(L) == 0, np.arange(N)[:, None], -1), np.ones((N, L), np.float32),
                        np.ones((1, J), np.float32), 0, 0, rest)
    for a, b in zip(solo, (x[0] for x in lay)):
        assert np.array_equal(a, b)


def test_world_and_skinning_outputs_start_on_a_cache_line():
    """The arrays the library allocates for world and skinning matrices (and the Crowd's own
    buffers) start on 64-byte lines, so each (4, 4) float32 matrix is one line; they are ordinary
    writeable C-contiguous float32 arrays."""
    from skelanim.runtime import skinning_matrices
    from skelanim.runtime.buffers import empty_aligned
    from skelanim.playback import Crowd
    for shape, dt in (((3, 5, 4, 4), np.float32), ((7,), np.float64), ((0, 4), np.float32)):
        a = empty_aligned(shape, dt)
        assert a.shape == shape and a.dtype == dt and a.flags.c_contiguous and a.flags.writeable
        assert a.size == 0 or a.ctypes.data % 64 == 0
    sk = synthetic_skeleton(J=9)
    bank_clips = synthetic_clips(sk, frames=6)
    pose = bank_clips[0].sample(np.linspace(0, 0.1, 300))
    w = pose_to_world(sk, pose)
    m = skinning_matrices(sk, w)
    assert w.ctypes.data % 64 == 0 and m.ctypes.data % 64 == 0 and w.dtype == np.float32
    np.testing.assert_allclose(m, w @ sk.inverse_bind, atol=1e-5)
    c = Crowd(sk, bank_clips, 130)
    f = c.update(1 / 60)
    assert f.world.ctypes.data % 64 == 0 and f.skinning.ctypes.data % 64 == 0
