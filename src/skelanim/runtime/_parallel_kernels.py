"""Multi-threaded versions of the per-character kernels of ``_numba_kernels`` (see ``skelanim.threads``).

Each wrapper runs one ``prange`` iteration per thread; each thread takes chunks of characters
(``CHUNKS_PER_THREAD`` per thread, contiguous) from a shared atomic counter (``_claim``) and runs
the single-threaded kernel on that chunk's slices, until none is left: a thread that wakes late or
loses its core to another process takes fewer chunks instead of finishing last (a static split
into one block per thread waited for it). The arithmetic per character is the very same code, so
results match the one-thread path bit for bit. Every kernel here, as the one-thread kernels they
run, is compiled without reference counting (``njit(refcounts=False)``: no atomic counter updates
of the sliced arrays, which both threads would write). Skinning and morph targets have their own
kernels (``_skin_kernels``), split over characters × vertices.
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
    t = _threads.get_threads()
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
def _claim(typingctx, counter):
    """Atomically ``counter[0] += 1`` (int64 (1,) array); returns the value before: the index of
    the next chunk of work for the calling thread (dynamic scheduling: a thread that starts late,
    or loses its core to another process, takes fewer chunks instead of finishing last)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1):
        return None
    sig = types.int64(counter)

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        return builder.atomic_rmw("add", ary.data, context.get_constant(types.int64, 1), "monotonic")
    return sig, codegen


CHUNKS_PER_THREAD = 16       # dynamic chunks per thread (1000 characters x 67 joints: ~10 µs each)


@njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
def _chunking(N, nb_, quantum):
    """(characters per chunk, chunks) for N characters over nb_ threads: CHUNKS_PER_THREAD chunks
    per thread, at least 8 characters each, a multiple of ``quantum``."""
    step = max(8, (N + CHUNKS_PER_THREAD * nb_ - 1) // (CHUNKS_PER_THREAD * nb_))
    step = (step + quantum - 1) // quantum * quantum
    return step, (N + step - 1) // step


@_par
def _sample_par(T, R, S, f0, f1, alpha, oT, oR, oS, nb_):
    N = f0.shape[0]
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.sample(T, R, S, f0[lo:hi], f1[lo:hi], alpha[lo:hi], oT[lo:hi], oR[lo:hi], oS[lo:hi])
            c = _claim(counter)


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
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)        # shared by the threads (this frame outlives the loop)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.blend(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                      oT[lo:hi], oR[lo:hi], oS[lo:hi])
            c = _claim(counter)
    return True


@_par
def _blend_nlerp_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_):
    if not _nk.factors_ok(f):
        return False
    N = f.shape[0]
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)        # shared by the threads (this frame outlives the loop)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.blend_nlerp(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                            oT[lo:hi], oR[lo:hi], oS[lo:hi])
            c = _claim(counter)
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
    step, chunks = _chunking(N, nb_, _nk.WORLD_GROUP)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.pose_to_world(T[lo:hi], R[lo:hi], S[lo:hi], parents, out[lo:hi])
            c = _claim(counter)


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
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.pose_to_world_f64(T[lo:hi], R[lo:hi], S[lo:hi], parents, out[lo:hi])


def pose_to_world_f64(T, R, S, parents, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world_f64(T, R, S, parents, out)
    _pose_to_world_f64_par(T, R, S, parents, out, k)


@_par
def _frame_par(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out, q, nb_):
    N = f.shape[0]
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.frame(T, R, S, fa0[lo:hi], fa1[lo:hi], aa[lo:hi], fb0[lo:hi], fb1[lo:hi], ab[lo:hi], f[lo:hi],
                      parents, oT[lo:hi], oR[lo:hi], oS[lo:hi], out[lo:hi], q[b])
            c = _claim(counter)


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
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.pose_to_world_inherit(T[lo:hi], R[lo:hi], S[lo:hi], parents, mode, src, out[lo:hi])
            c = _claim(counter)


def pose_to_world_inherit(T, R, S, parents, mode, src, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world_inherit(T, R, S, parents, mode, src, out)
    _pose_to_world_inherit_par(T, R, S, parents, mode, src, out, k)


@_par
def _affine_mul_par(world, inv_bind, out, nb_):
    N = world.shape[0]
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.affine_mul(world[lo:hi], inv_bind, out[lo:hi])
            c = _claim(counter)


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
    step, chunks = _chunking(N, nb_, 1)
    counter = stack_zeros(1, np.int64)          # the next chunk (dynamic: a late thread takes fewer)
    for b in nb.prange(nb_):
        c = _claim(counter)
        while c < chunks:
            lo = c * step
            hi = min(lo + step, N)
            _nk.blend_layers(LT, LR, LS, rows[lo:hi], weights[lo:hi], masks, mask_idx[lo:hi], modes[lo:hi],
                             restT, restR, restS, threshold, oT[lo:hi], oR[lo:hi], oS[lo:hi])
            c = _claim(counter)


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
