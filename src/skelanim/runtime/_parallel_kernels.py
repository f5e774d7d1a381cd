"""Multi-threaded versions of the per-character kernels of ``_numba_kernels`` (see ``skelanim.threads``).

Each wrapper splits the N characters of a call into contiguous blocks, one ``prange`` iteration per
block, and runs the single-threaded kernel on each block's slices: the arithmetic per character is
the very same code, so results match the one-thread path bit for bit. Skinning and morph
targets have their own kernels (``_skin_kernels``), split over characters × vertices.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import _numba_kernels as _nk
from .. import threads as _threads
from .._jit import njit

_par = njit(fastmath=True, nogil=True, boundscheck=False, parallel=True)   # skelanim._jit: cached in the user cache folder
ONE = np.float32(1.0)
MIN_PER_THREAD = 64          # characters per thread below which one thread is as fast (launch and wake-up
                             # cost ~10 µs idle, ms on an oversubscribed machine; 64 × 67 joints ≈ 70 µs)


def _blocks(N):
    """Number of blocks for N characters (0: run the serial kernel)."""
    t = _threads.get_threads()
    if t <= 1 or N < 2 * MIN_PER_THREAD:
        return 0
    return min(t, N // MIN_PER_THREAD)


@_par
def _sample_par(T, R, S, f0, f1, alpha, oT, oR, oS, nb_):
    N = f0.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.sample(T, R, S, f0[lo:hi], f1[lo:hi], alpha[lo:hi], oT[lo:hi], oR[lo:hi], oS[lo:hi])


def sample(T, R, S, f0, f1, alpha, oT, oR, oS):
    k = _blocks(f0.shape[0])
    if k == 0:
        return _nk.sample(T, R, S, f0, f1, alpha, oT, oR, oS)
    _sample_par(T, R, S, f0, f1, alpha, oT, oR, oS, k)


@_par
def _blend_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_):
    N = f.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.blend(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                  oT[lo:hi], oR[lo:hi], oS[lo:hi])


def blend(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    k = _blocks(f.shape[0])
    if k == 0:
        return _nk.blend(aT, aR, aS, bT, bR, bS, f, oT, oR, oS)
    _blend_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, k)


@_par
def _blend_nlerp_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_):
    N = f.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.blend_nlerp(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                        oT[lo:hi], oR[lo:hi], oS[lo:hi])


def blend_nlerp(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    k = _blocks(f.shape[0])
    if k == 0:
        return _nk.blend_nlerp(aT, aR, aS, bT, bR, bS, f, oT, oR, oS)
    _blend_nlerp_par(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, k)


@_par
def _pose_to_world_par(T, R, S, parents, out, nb_):
    N = T.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.pose_to_world(T[lo:hi], R[lo:hi], S[lo:hi], parents, out[lo:hi])


def pose_to_world(T, R, S, parents, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world(T, R, S, parents, out)
    _pose_to_world_par(T, R, S, parents, out, k)


@_par
def _pose_to_world_inherit_par(T, R, S, parents, mode, src, out, nb_):
    N = T.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.pose_to_world_inherit(T[lo:hi], R[lo:hi], S[lo:hi], parents, mode, src, out[lo:hi])


def pose_to_world_inherit(T, R, S, parents, mode, src, out):
    k = _blocks(T.shape[0])
    if k == 0:
        return _nk.pose_to_world_inherit(T, R, S, parents, mode, src, out)
    _pose_to_world_inherit_par(T, R, S, parents, mode, src, out, k)


@_par
def _affine_mul_par(world, inv_bind, out, nb_):
    N = world.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.affine_mul(world[lo:hi], inv_bind, out[lo:hi])


def affine_mul(world, inv_bind, out):
    k = _blocks(world.shape[0])
    if k == 0:
        return _nk.affine_mul(world, inv_bind, out)
    _affine_mul_par(world, inv_bind, out, k)


@_par
def _blend_layers_par(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                      oT, oR, oS, nb_):
    N = rows.shape[0]
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        _nk.blend_layers(LT, LR, LS, rows[lo:hi], weights[lo:hi], masks, mask_idx[lo:hi], modes[lo:hi],
                         restT, restR, restS, threshold, oT[lo:hi], oR[lo:hi], oS[lo:hi])


def blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold, oT, oR, oS):
    k = _blocks(rows.shape[0])
    if k == 0:
        return _nk.blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                                oT, oR, oS)
    _blend_layers_par(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                      oT, oR, oS, k)
