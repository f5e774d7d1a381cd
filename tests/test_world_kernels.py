"""The world-matrix kernels (issue 16's local_to_world row): ``pose_to_world``'s float32 kernel (local
matrices 16 joints per vector step, 16-lane parent products, characters in interleaved groups),
``pose_to_world_f64`` (compression's error worlds) and the skinning matrices (``affine_mul``), each
against forward kinematics written here in float64 from the formulas (quaternion -> rotation matrix,
T · R · S, parent product), on random trees with several roots, joint counts that change the group
size or end a 16-joint block early and character counts that leave a remainder; the last
character's rows ending at an unreadable page (the masked loads read nothing past J)."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import skelanim
from skelanim.bench import synthetic_skeleton
from skelanim.math import qnormalize
from skelanim.runtime import Pose, pose_to_world, skinning_matrices, _kernels
from skelanim.runtime.local_to_world import pose_to_world_f64
from skelanim.skeleton import Skeleton

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="numba missing: only the NumPy path exists")


def _fk(parents, T, R, S):
    """World matrices (N, J, 4, 4) float64: M = T · R(q) · diag(S), world = world[parent] @ M."""
    T, R, S = (np.asarray(a, np.float64) for a in (T, R, S))
    N, J = T.shape[:2]
    x, y, z, w = (R[..., i] for i in range(4))
    M = np.zeros((N, J, 4, 4))
    M[..., 0, 0], M[..., 0, 1], M[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    M[..., 1, 0], M[..., 1, 1], M[..., 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    M[..., 2, 0], M[..., 2, 1], M[..., 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    M[..., :3, :3] *= S[..., None, :]
    M[..., :3, 3] = T
    M[..., 3, 3] = 1
    W = np.empty_like(M)
    for j in range(J):
        W[:, j] = M[:, j] if parents[j] < 0 else W[:, parents[j]] @ M[:, j]
    return W


def _random_tree(J, rng, inverse_bind=None):
    """Parents-first tree (each joint's parent among the 3 before it) with a second root when J > 3."""
    parents = np.array([-1] + [int(rng.integers(max(0, j - 3), j)) for j in range(1, J)], np.int32)
    if J > 3:
        parents[J // 2] = -1
    names = [f"j{j}" for j in range(J)]
    rest_t = np.zeros((J, 3), np.float32)
    rest_r = np.tile(np.array([0, 0, 0, 1], np.float32), (J, 1))
    return Skeleton.build(names, parents, rest_t, rest_r, inverse_bind=inverse_bind)[0]


def _pose(N, J, rng):
    return Pose(rng.normal(0, 0.5, (N, J, 3)).astype(np.float32),
                qnormalize(rng.normal(size=(N, J, 4))).astype(np.float32),
                rng.uniform(0.6, 1.4, (N, J, 3)).astype(np.float32))


def _close(got, ref, rel):
    np.testing.assert_allclose(got, ref, rtol=0, atol=rel * max(1.0, float(np.abs(ref).max())))


# groups of 4 characters up to J = 75, 150 -> 2, 700 -> 1; N leaves remainders of the group; J = 1, 13,
# 16, 17, 67: a 16-joint block of 1, 13, 16 (full), 1 and 3 joints at the end
@pytest.mark.parametrize("J,N", [(1, 3), (13, 9), (16, 5), (17, 6), (67, 17), (150, 7), (700, 2)])
def test_pose_to_world_matches_float64_fk(J, N):
    rng = np.random.default_rng(J + N)
    sk = synthetic_skeleton(J=J, seed=J) if J == 67 else _random_tree(J, rng)
    pose = _pose(N, J, rng)
    ref = _fk(sk.parents, *pose)
    w = pose_to_world(sk, pose)
    assert w.dtype == np.float32 and w.shape == (N, J, 4, 4)
    _close(w, ref, 3e-6)                          # float32 chain, up to 30 joints deep
    _close(pose_to_world_f64(sk, pose), ref, 3e-6)
    _close(pose_to_world(sk, pose, backend="numpy"), ref, 3e-6)


def test_grouping_and_threads_do_not_change_the_result(monkeypatch):
    """Characters run in interleaved groups (and in blocks per thread): every character's worlds are
    those of a call with that character alone, bit for bit."""
    from skelanim.runtime import _parallel_kernels
    rng = np.random.default_rng(5)
    sk = synthetic_skeleton(J=67, seed=1)
    pose = _pose(21, 67, rng)
    w = pose_to_world(sk, pose)
    w64 = pose_to_world_f64(sk, pose)
    for n in (0, 7, 8, 15, 20):
        one = pose_to_world(sk, Pose(*(x[n:n + 1] for x in pose)))
        assert np.array_equal(one[0], w[n])
    monkeypatch.setattr(_parallel_kernels, "MIN_PER_THREAD", 3)
    prev = skelanim.get_threads()
    skelanim.set_threads(2)
    try:
        two = pose_to_world(sk, pose)
        two64 = pose_to_world_f64(sk, pose)
    finally:
        skelanim.set_threads(prev)
    assert np.array_equal(two, w) and np.array_equal(two64, w64)
    for nb_ in (2, 3, 5):            # the float64 kernel's chunks of frames, over as many blocks as asked
        out = np.full_like(w64, np.nan)
        _parallel_kernels._pose_to_world_f64_par(*pose, sk.parents, out, nb_)
        assert np.array_equal(out, w64)


_GUARDED = textwrap.dedent("""
    import ctypes, mmap
    import numpy as np
    from skelanim.math import qnormalize
    from skelanim.runtime import Pose, pose_to_world
    from skelanim.synthetic import synthetic_skeleton

    keep = []
    def guarded(shape, values):
        # an array whose last byte is the last byte before a PROT_NONE page
        n = int(np.prod(shape)) * 4
        page = mmap.PAGESIZE
        size = -(-n // page) * page
        m = mmap.mmap(-1, size + page)
        base = ctypes.addressof(ctypes.c_char.from_buffer(m))
        assert ctypes.CDLL(None).mprotect(ctypes.c_void_p(base + size), ctypes.c_size_t(page), 0) == 0
        a = np.frombuffer(m, np.float32, count=n // 4, offset=size - n).reshape(shape)
        a[...] = values
        keep.append(m)
        return a

    rng = np.random.default_rng(3)
    for J in (13, 16, 17):
        sk = synthetic_skeleton(J=J, seed=J)
        N = 5
        pose = Pose(guarded((N, J, 3), rng.normal(0, .5, (N, J, 3))),
                    guarded((N, J, 4), qnormalize(rng.normal(size=(N, J, 4)))),
                    guarded((N, J, 3), rng.uniform(.6, 1.4, (N, J, 3))))
        got = pose_to_world(sk, pose)
        ref = pose_to_world(sk, pose, backend="numpy")
        assert np.abs(got - ref).max() < 1e-5
    print("ok")
""")


def test_local_rows_read_nothing_past_the_last_joint():
    """T, R, S ending right before an unreadable page: a load of the last 16-joint block that is not
    masked at J would fault (run in a child process)."""
    if sys.platform != "linux":
        pytest.skip("mprotect guard pages: Linux only")
    r = subprocess.run([sys.executable, "-c", _GUARDED], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", (r.returncode, r.stdout, r.stderr[-2000:])


def test_outputs_strided_float64_and_batched():
    rng = np.random.default_rng(6)
    sk = _random_tree(11, rng)
    pose = _pose(10, 11, rng)
    ref = pose_to_world(sk, pose)
    strided = np.full((10, 11, 4, 4, 2), np.nan, np.float32)[..., 0]
    assert pose_to_world(sk, pose, out=strided) is strided and np.array_equal(strided, ref)
    f64 = np.zeros((10, 11, 4, 4))
    pose_to_world(sk, pose, out=f64)
    assert np.array_equal(f64, ref)
    batched = pose_to_world(sk, Pose(*(x.reshape(2, 5, 11, -1) for x in pose)))
    assert np.array_equal(batched.reshape(10, 11, 4, 4), ref)


def test_frame_worlds_are_pose_to_world_bit_for_bit():
    from skelanim.bench import synthetic_clips
    from skelanim.clip import ClipBank
    from skelanim.runtime.frame import sample_blend_world
    sk = synthetic_skeleton(J=67, seed=2)
    bank = ClipBank(synthetic_clips(sk, n_clips=2, frames=20, seed=2))
    rng = np.random.default_rng(2)
    N = 11
    ca = bank.frame_coords(np.zeros(N, np.int64), rng.uniform(0, bank.durations[0], N))
    cb = bank.frame_coords(np.ones(N, np.int64), rng.uniform(0, bank.durations[1], N))
    pose, world = sample_blend_world(sk, bank, ca, cb, rng.uniform(0, 1, N).astype(np.float32))
    assert np.array_equal(world, pose_to_world(sk, pose))


def test_skinning_matrices_match_float64_and_ignore_row_3():
    rng = np.random.default_rng(7)
    inv = rng.normal(0, 1, (19, 4, 4)).astype(np.float32)
    inv[:, 3] = [0, 0, 0, 1]
    sk = _random_tree(19, rng, inverse_bind=inv)
    inv = sk.inverse_bind                          # in the skeleton's joint order
    world = pose_to_world(sk, _pose(13, 19, rng))
    ref = world.astype(np.float64) @ inv.astype(np.float64)
    got = skinning_matrices(sk, world)
    _close(got, ref, 1e-6)
    # affine inputs: row 3 of either operand is never read, the result's is 0 0 0 1
    w2, inv2 = world.copy(), inv.copy()
    w2[..., 3, :] = np.nan
    inv2[:, 3] = np.nan
    got2 = np.empty_like(got)
    _kernels.affine_mul(w2, inv2, got2)
    assert np.array_equal(got2, got)
    out = np.full((13, 19, 4, 4, 2), np.nan, np.float32)[..., 0]
    assert skinning_matrices(sk, world, out=out) is out and np.array_equal(out, got)
