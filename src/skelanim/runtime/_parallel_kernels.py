"""Multi-threaded versions of the per-character kernels of ``_numba_kernels`` (see ``skelanim.threads``).

Each wrapper runs one ``prange`` iteration per thread. Each thread has a home range of the
characters, the same every call, and takes it in chunks from its own counter (``_span``), so a
character's rows are read and written by the same core call after call and stay in that core's
cache; then it takes the chunks of the other threads' ranges that they have not reached: a thread
that wakes late or loses its core to another process gets its range finished for it instead of
finishing last (a static split into one block per thread waited for it; one shared counter, where
any thread took any chunk, moved the rows between the cores' caches every call: 1000 characters x
67 joints, quiet machine, 2-thread scaling of blend 1.62-1.65 -> 1.78-1.91, local_to_world
1.51-1.69 -> 1.89-1.92, frame 1.67-1.72 -> 1.84-1.89). A range's chunks shrink as they go (half of
what is left, down to ``MIN_CHUNK`` characters: guided scheduling), so the thread that finishes
first waits at most for the other's small last chunk; with four equal chunks per range it waited
for up to a quarter of a range (blend, 1000 characters, 2 threads, interleaved: 1.78-1.91 ->
1.85-1.98). The arithmetic per character is the very same code, so results
match the one-thread path bit for bit. Every kernel here, as the one-thread kernels they run, is
compiled without reference counting (``njit(refcounts=False)``: no atomic counter updates of the
sliced arrays, which both threads would write). Skinning and morph targets have their own kernels
(``_skin_kernels``), split over characters × vertices.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.core import types
from numba.core.extending import intrinsic

from . import _numba_kernels as _nk
from .. import threads as _threads
from .._jit import njit
from . import _scratch  # noqa: F401  (in the cache key)
from ._scratch import stack_zeros

# skelanim._jit: cached in the user cache folder; no reference counting (``njit(refcounts=False)``):
# with it, the slices handed to the one-thread kernel cost atomic increments and decrements of
# the arrays' shared counters, which both threads write (one cache line per array)
_par = njit(fastmath=True, nogil=True, boundscheck=False, parallel=True, refcounts=False)
ONE = np.float32(1.0)
MIN_PER_THREAD = 64          # characters per thread below which one thread is as fast (launch and wake-up
                             # cost ~10 µs idle, ms on an oversubscribed machine; 64 × 67 joints ≈ 70 µs)


def _blocks(N):
    """Number of blocks for N characters (0: run the serial kernel)."""
    t = _threads.kernel_threads()
    if t <= 1 or N < 2 * MIN_PER_THREAD:
        return 0
    return min(t, N // MIN_PER_THREAD)


def _c(x):
    """C-contiguous input, dtype kept (the pose kernels walk 1-D views of each character's rows;
    float64 frames get the kernel's float64 specialization, as before)."""
    return x if x.flags.c_contiguous else np.ascontiguousarray(x)


def _strided(*outs):
    for o in outs:
        if not o.flags.c_contiguous:
            return True
    return False


def _outs(fn, outs):
    """Run fn on C-contiguous stand-ins for the strided output arrays, then copy them back."""
    tmp = [o if o.flags.c_contiguous else np.empty(o.shape, o.dtype) for o in outs]
    fn(*tmp)
    for o, t in zip(outs, tmp):
        if t is not o:
            o[...] = t


@intrinsic
def _claim_at(typingctx, counters, i):
    """Atomically ``counters[i] += 1`` (int64 array); returns the value before: the index of the next
    chunk of a thread's home range (``_span``)."""
    if not (isinstance(counters, types.Array) and counters.dtype == types.int64 and counters.ndim == 1
            and isinstance(i, types.Integer)):
        return None
    sig = types.int64(counters, i)

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], sig.args[1], types.intp)
        ptr = builder.gep(ary.data, [idx])
        return builder.atomic_rmw("add", ptr, context.get_constant(types.int64, 1), "monotonic")
    return sig, codegen


LINE = 8                     # int64 counters per 64-byte cache line: one line per thread's counter


MIN_CHUNK = 8                # characters: the smallest chunk, at the end of a home range


@njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
def _bounds(v, i, N, nb_, q):
    """Characters [lo, hi) of chunk i of thread v's home range (lo == hi: past its last chunk).
    The range is thread v's share of the N characters in whole groups of q (the last group may be
    short); its chunks take half of what is left each (guided scheduling), at least MIN_CHUNK
    characters: 1000 characters over 2 threads give chunks of 250, 125, 63, 31, 16, 8, 7."""
    U = (N + q - 1) // q
    u_lo, u_hi = v * U // nb_, (v + 1) * U // nb_
    least = max(1, (MIN_CHUNK + q - 1) // q)
    left = u_hi - u_lo
    for _ in range(i):
        left -= max((left + 1) // 2, least)
        if left <= 0:
            return 0, 0
    a = u_hi - left
    b = min(a + max((left + 1) // 2, least), u_hi)
    return min(a * q, N), min(b * q, N)


@njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
def _span(counters, b, k, nb_, N, q):
    """(lo, hi, k): the next characters for thread b, or lo == hi when none are left. Thread b takes
    the chunks of its own home range first (the same characters every call, so their rows stay in
    its core's cache from one call to the next), then those of the other threads' ranges that they
    have not reached (a thread that wakes late or loses its core gets its range finished for it).
    The chunks of a range shrink as they go (:func:`_bounds`), so a thread that runs out of work
    waits at most for the small chunk the other thread is on, instead of one of a fixed quarter
    of its range. ``counters`` (nb_ * LINE) int64 zeros: per thread, its range's next chunk (its
    own cache line); ``k``: how many ranges past its own thread b takes from now (0 at first, then
    as returned); ``q``: characters per group (chunks are whole groups)."""
    while k < nb_:
        v = b + k
        v = v - nb_ if v >= nb_ else v
        lo, hi = _bounds(v, _claim_at(counters, v * LINE), N, nb_, q)
        if lo < hi:
            return lo, hi, k
        k += 1
    return 0, 0, k


@_par
def _sample_par(T, R, S, f0, f1, alpha, oT, oR, oS, nb_):
    N = f0.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.sample(T, R, S, f0[lo:hi], f1[lo:hi], alpha[lo:hi], oT[lo:hi], oR[lo:hi], oS[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def sample(T, R, S, f0, f1, alpha, oT, oR, oS):
    T, R, S = _c(T), _c(R), _c(S)
    if _strided(oT, oR, oS):
        return _outs(lambda *o: sample(T, R, S, f0, f1, alpha, *o), (oT, oR, oS))
    k = _blocks(f0.shape[0])
    if k == 0:
        return _nk.sample(T, R, S, f0, f1, alpha, oT, oR, oS)
    _sample_par(T, R, S, f0, f1, alpha, oT, oR, oS, k)




@_par
def _blend_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_):
    """``_nk.blend`` over nb_ threads taking chunks of characters dynamically. False: a factor is
    not finite (nothing written)."""
    if not _nk.factors_ok(f):
        return False
    N = f.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.blend(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                      oT[lo:hi], oR[lo:hi], oS[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)
    return True


@_par
def _blend_nlerp_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_):
    if not _nk.factors_ok(f):
        return False
    N = f.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.blend_nlerp(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                            oT[lo:hi], oR[lo:hi], oS[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)
    return True


def blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nlerp):
    """Two-pose blend, one factor per character (f (N,) float32, C-contiguous): slerp (nlerp when
    ``nlerp``). Returns False when a factor is NaN or inf (nothing written). One Python call and one
    compiled call on the common path (C-contiguous arrays): its overhead is part of every frame."""
    if not (aT.flags.c_contiguous and aR.flags.c_contiguous and aS.flags.c_contiguous and bT.flags.c_contiguous
            and bR.flags.c_contiguous and bS.flags.c_contiguous):
        aT, aR, aS, bT, bR, bS = _c(aT), _c(aR), _c(aS), _c(bT), _c(bR), _c(bS)
    if not (oT.flags.c_contiguous and oR.flags.c_contiguous and oS.flags.c_contiguous):
        outs = (oT, oR, oS)
        tmp = [o if o.flags.c_contiguous else np.empty(o.shape, o.dtype) for o in outs]
        if not blend2(aT, aR, aS, bT, bR, bS, f, *tmp, nlerp):
            return False                     # nothing written
        for o, t in zip(outs, tmp):
            if t is not o:
                o[...] = t
        return True
    k = _blocks(f.shape[0])
    if k == 0:
        return (_nk.blend_nlerp if nlerp else _nk.blend)(aT, aR, aS, bT, bR, bS, f, oT, oR, oS)
    return (_blend_nlerp_par if nlerp else _blend_par)(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, k)


def blend(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    return blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, False)


def blend_nlerp(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    return blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, True)


@_par
def _pose_to_world_par(T, R, S, parents, out, nb_):
    N = T.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, _nk.WORLD_GROUP)
        while lo < hi:
            _nk.pose_to_world(T[lo:hi], R[lo:hi], S[lo:hi], parents, out[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, _nk.WORLD_GROUP)


def pose_to_world(T, R, S, parents, out):
    T, R, S = _c(T), _c(R), _c(S)
    if _strided(out) or out.dtype != np.float32:
        tmp = np.empty(out.shape, np.float32)
        pose_to_world(T, R, S, parents, tmp)
        out[...] = tmp
        return
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world(T, R, S, parents, out)
    _pose_to_world_par(T, R, S, parents, out, k)


@_par
def _pose_to_world_f64_par(T, R, S, parents, out, nb_):
    N = T.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.pose_to_world_f64(T[lo:hi], R[lo:hi], S[lo:hi], parents, out[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def pose_to_world_f64(T, R, S, parents, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world_f64(T, R, S, parents, out)
    _pose_to_world_f64_par(T, R, S, parents, out, k)


@_par
def _frame_par(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out, q, nb_):
    N = f.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.frame(T, R, S, fa0[lo:hi], fa1[lo:hi], aa[lo:hi], fb0[lo:hi], fb1[lo:hi], ab[lo:hi], f[lo:hi],
                      parents, oT[lo:hi], oR[lo:hi], oS[lo:hi], out[lo:hi], q[b])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def frame(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out):
    T, R, S = _c(T), _c(R), _c(S)
    if _strided(oT, oR, oS, out):
        return _outs(lambda *o: frame(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, *o), (oT, oR, oS, out))
    k = _blocks(f.shape[0])
    q = np.empty((max(k, 1), 14 * T.shape[1] + 16), np.float32)    # each block's scratch rows (own lines)
    if k == 0:
        return _nk.frame(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out, q[0])
    _frame_par(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out, q, k)


@_par
def _pose_to_world_inherit_par(T, R, S, parents, mode, src, out, nb_):
    N = T.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.pose_to_world_inherit(T[lo:hi], R[lo:hi], S[lo:hi], parents, mode, src, out[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def pose_to_world_inherit(T, R, S, parents, mode, src, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world_inherit(T, R, S, parents, mode, src, out)
    _pose_to_world_inherit_par(T, R, S, parents, mode, src, out, k)


@_par
def _affine_mul_par(world, inv_bind, out, nb_):
    N = world.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.affine_mul(world[lo:hi], inv_bind, out[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def affine_mul(world, inv_bind, out):
    world, inv_bind = np.ascontiguousarray(world, np.float32), np.ascontiguousarray(inv_bind, np.float32)
    if _strided(out) or out.dtype != np.float32:
        tmp = np.empty(out.shape, np.float32)
        affine_mul(world, inv_bind, tmp)
        out[...] = tmp
        return
    k = _blocks(world.shape[0])
    if k == 0:
        return _nk.affine_mul(world, inv_bind, out)
    _affine_mul_par(world, inv_bind, out, k)


@_par
def _blend_layers_par(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                      oT, oR, oS, nb_):
    N = rows.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.blend_layers(LT, LR, LS, rows[lo:hi], weights[lo:hi], masks, mask_idx[lo:hi], modes[lo:hi],
                             restT, restR, restS, threshold, oT[lo:hi], oR[lo:hi], oS[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


def blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold, oT, oR, oS):
    LT, LR, LS, restT, restR, restS, masks = (_c(LT), _c(LR), _c(LS), _c(restT), _c(restR), _c(restS), _c(masks))
    if _strided(oT, oR, oS):
        return _outs(lambda *o: blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS,
                                             threshold, *o), (oT, oR, oS))
    k = _blocks(rows.shape[0])
    if k == 0:
        return _nk.blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                                oT, oR, oS)
    _blend_layers_par(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                      oT, oR, oS, k)
