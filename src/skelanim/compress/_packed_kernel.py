"""The packed sampler's kernels: every sample's key interval, segment and factor, its constant tracks
from a row template, then its translation and scale tracks one at a time and its rotation tracks in
blocks (``_rotation_blocks``) or one at a time (``_per_track``); and the same over the threads,
contiguous blocks of the samples each through the one-thread kernel (the same poses bit for bit)."""
from __future__ import annotations

import numba as nb
import numpy as np

from .._jit import njit
from ..runtime import _scratch  # noqa: F401  (in the cache key)
from ..runtime._parallel_kernels import LINE, _span
from ..runtime._scratch import stack_empty, stack_zeros
from . import _dequantize, _intrinsics, _key_search, _per_track, _rotation_blocks  # noqa: F401
from ._dequantize import SMALLEST_THREE
from ._intrinsics import _copy4, _get, _set
from ._key_search import _find_key, _last_at_most
from ._per_track import _rotations_general, _vectors
from ._rotation_blocks import (LANES, _keys_vec, _keys_vec_cross, _read_keys, _read_keys_cross,
                               _slerp_vec)

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")
# no reference counting (``njit(refcounts=False)``): the kernels allocate nothing (scratch on the stack)
_jit = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", refcounts=False)


@_inline
def _bad_inputs(time_bits, rows, N, M):
    """1 when a time is NaN or inf (``time_bits``: the times' bits as int64, a check fast-math
    cannot drop), 2 when a row of ``rows`` (empty: row n for sample n) is outside the M output
    rows, else 0: what both samplers check before writing anything."""
    by_row = rows.shape[0] > 0
    for n in range(N):
        if (_get(time_bits, n) >> 52) & 0x7FF == 0x7FF:
            return 1
        if by_row and (_get(rows, n) < 0 or _get(rows, n) >= M):
            return 2
    if not by_row and N > M:
        return 2
    return 0


@_inline
def _fixed(fixed_j, template, out, row):
    """The constant and identity tracks of one sample: its whole row from ``template`` (every
    joint's value, the animated ones overwritten after), one vector copy instead of a store per
    component; nothing when every track is animated."""
    if fixed_j.shape[0] > 0:
        for i in range(template.shape[0]):
            _set(out, row + i, _get(template, i))


@_jit
def sample_packed(times, time_bits, loop, duration, cursor, rows, J, kt, fps, every_frame, seg_starts, seg_shift,
                  t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl, t_range, t_cr, t_nf,
                  r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr, r_nf,
                  mode, largest_key, r_seg_t, r_clip_t,
                  s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off, s_wl, s_range, s_cr, s_nf,
                  oT, oR, oS):
    """Sample N clip-local times (seconds; wrapped into [0, duration] when ``loop``, else clamped,
    as ``clip.wrap_time``) into oT, oR, oS: flat views of (M, J, 3), (M, J, 4), (M, J, 3) float32
    arrays, sample n into row ``rows[n]`` (``rows`` empty: row n). ``cursor`` (N,) holds each
    slot's last key interval and is updated (playing forward finds the next interval without a
    search). Returns 0, or before writing anything 1 when a time is NaN or inf (``time_bits``:
    the times' bits as int64, a check fast-math cannot drop), 2 when a row is out of range."""
    N = times.shape[0]
    K = kt.shape[0]
    G = seg_starts.shape[0] - 1
    M = oT.shape[0] // max(3 * J, 1)
    by_row = rows.shape[0] > 0
    bad = _bad_inputs(time_bits, rows, N, M)
    if bad:
        return bad
    span = max(duration, 0.0)
    last = max(K - 2, 0)
    nr = r_anim.shape[0]
    tmp = stack_empty(4, np.float32)          # scratch on the stack (runtime._scratch)
    nb_ = r_clip_t.shape[0] // (6 * LANES)   # blocks of LANES rotation tracks (the last one padded)
    Q = stack_zeros(6 * LANES * nb_, np.int32)
    INV = stack_zeros(2 * LANES * nb_, np.float64)
    AB = stack_zeros(9 * LANES * nb_, np.float32)
    Rb = stack_zeros(4 * LANES * nb_, np.float32)
    for m in range(N):
        t = _get(times, m)
        if loop:
            if not (0.0 < t < duration):        # (inside: t % duration is t; no fmod call)
                t = t % duration if duration > 0 else 0.0
        else:
            t = min(max(t, 0.0), span)
        n = _get(rows, m) if by_row else m          # the output row
        if every_frame:                  # no key dropped: the interval is arithmetic
            i0 = min(max(np.int64(t * fps), 0), last)
        else:
            i0 = _find_key(kt, t, cursor[m], last)
        cursor[m] = i0
        i1 = min(i0 + 1, K - 1)
        k0, k1 = _get(kt, i0), _get(kt, i1)
        alpha = 1.0 if K > 1 else 0.0     # two keys at one time (a step): the later key
        if k1 > k0:
            alpha = min(max((t - k0) / (k1 - k0), 0.0), 1.0)
        a32 = np.float32(alpha)
        if seg_shift >= 0:               # segments of 2^shift keys (the last one may be shorter)
            g0 = min(i0 >> seg_shift, G - 1)
        else:
            g0 = _last_at_most(seg_starts, i0, G - 1)
        g1 = g0 if i1 < _get(seg_starts, g0 + 1) else g0 + 1
        same = g1 == g0 and i1 == i0 + 1
        w0, w1 = i0 - _get(seg_starts, g0), i1 - _get(seg_starts, g1)
        row = n * J * 4
        _fixed(t_fixed_j, t_fixed, oT, n * J * 3)       # constant and identity tracks first
        _fixed(s_fixed_j, s_fixed, oS, n * J * 3)
        _fixed(r_fixed_j, r_fixed, oR, row)
        _vectors(t_stream, t_seg_off, t_wl, t_range, t_cr, t_anim, t_nf, g0, w0, g1, w1, same, a32, oT, n * J * 3)
        _vectors(s_stream, s_seg_off, s_wl, s_range, s_cr, s_anim, s_nf, g0, w0, g1, w1, same, a32, oS, n * J * 3)
        if same and mode != SMALLEST_THREE:
            # both keys in one segment, packed alike (the usual case): read every track's
            # quantized components (scalar: a running bit offset), then dequantize, rebuild and
            # slerp them all in vector loops, and put each in its slots
            if (_get(r_seg_off, g0 + 1) >> 3) + 8 <= r_stream.shape[0]:      # no load past the end
                _read_keys(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, nr, nb_, Q, INV, True)
            else:
                _read_keys(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, nr, nb_, Q, INV, False)
            far = 0
            for blk in range(nb_):
                ps, pc, pq = (g0 * nb_ + blk) * 8 * LANES, blk * 6 * LANES, blk * 9 * LANES
                f, over = _keys_vec(r_seg_t, ps, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, False)
                if over:
                    f, over = _keys_vec(r_seg_t, ps, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, True)
                far |= f
            for blk in range(nb_):
                _slerp_vec(AB, blk * 9 * LANES, a32, far == 0, Rb, blk * 4 * LANES, r_seg_t, (g0 * nb_ + blk) * 8 * LANES)
            for a in range(nr):                 # each track's slot-ordered quaternion to its joint
                _copy4(oR, row + 4 * _get(r_anim, a), Rb, 4 * a)
        elif g1 == g0 + 1 and mode != SMALLEST_THREE:
            # keys in two segments (one interval in 16): the same vector loops, each key read and
            # dequantized with its own segment's widths and ranges
            _read_keys_cross(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, g1, w1, nr, nb_, Q, INV)
            far = 0
            for blk in range(nb_):
                ps, pc, pq = (g0 * nb_ + blk) * 8 * LANES, blk * 6 * LANES, blk * 9 * LANES
                far |= _keys_vec_cross(r_seg_t, ps, (g1 * nb_ + blk) * 8 * LANES, r_clip_t, pc, Q, pc, INV,
                                       2 * blk * LANES, AB, pq)
            for blk in range(nb_):
                _slerp_vec(AB, blk * 9 * LANES, a32, far == 0, Rb, blk * 4 * LANES, r_seg_t, (g0 * nb_ + blk) * 8 * LANES)
            for a in range(nr):
                _copy4(oR, row + 4 * _get(r_anim, a), Rb, 4 * a)
        else:
            _rotations_general(r_stream, r_seg_off, r_wl, r_range, r_cr, r_anim, r_nf, mode, largest_key,
                               g0, w0, i0, g1, w1, i1, same, a32, oR, row, tmp)
    return 0


_par = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", parallel=True, refcounts=False)


@_par
def sample_packed_par(nb_, times, time_bits, loop, duration, cursor, rows, J, kt, fps, every_frame, seg_starts,
                      seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl, t_range, t_cr, t_nf,
                      r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr, r_nf,
                      mode, largest_key, r_seg_t, r_clip_t,
                      s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off, s_wl, s_range, s_cr, s_nf,
                      oT, oR, oS):
    """:func:`sample_packed` over ``nb_`` threads, each taking chunks of the samples from its own
    home range first, then from the others' (``_parallel_kernels._span``: chunks that halve as they
    go; the same code per sample, so the same results); the inputs are checked first, nothing is
    written on an error. (One static block per thread was measured faster than chunks of one size
    from a shared counter; the guided chunks of home ranges against that block, 1000 samples of
    cmu_01_01, in-process A/B, seven rounds: 2-thread scaling as good or better in each, 1.21-1.24
    -> 1.51-1.53 in two of them.)"""
    N = times.shape[0]
    M = oT.shape[0] // max(3 * J, 1)
    by_row = rows.shape[0] > 0
    bad = _bad_inputs(time_bits, rows, N, M)
    if bad:
        return bad
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            if by_row:        # each block's rows of the whole output
                sample_packed(times[lo:hi], time_bits[lo:hi], loop, duration, cursor[lo:hi], rows[lo:hi], J, kt, fps,
                              every_frame, seg_starts, seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl,
                              t_range, t_cr, t_nf, r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr,
                              r_nf, mode, largest_key, r_seg_t, r_clip_t, s_fixed_j, s_fixed, s_anim, s_stream,
                              s_seg_off, s_wl, s_range, s_cr, s_nf, oT, oR, oS)
            else:             # each block's slice of the output
                sample_packed(times[lo:hi], time_bits[lo:hi], loop, duration, cursor[lo:hi], rows, J, kt, fps,
                              every_frame, seg_starts, seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl,
                              t_range, t_cr, t_nf, r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr,
                              r_nf, mode, largest_key, r_seg_t, r_clip_t, s_fixed_j, s_fixed, s_anim, s_stream,
                              s_seg_off, s_wl, s_range, s_cr, s_nf, oT[lo * 3 * J:hi * 3 * J],
                              oR[lo * 4 * J:hi * 4 * J], oS[lo * 3 * J:hi * 3 * J])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)
    return 0
