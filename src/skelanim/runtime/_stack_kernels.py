"""The fused frame of a layer stack: per character, sample every live layer slot, blend the stack,
compose world and skinning matrices, all while the character's rows are in L1 (one kernel call
per update instead of a gather per slot, ``blend_layers``, ``pose_to_world`` and ``affine_mul``).

The pose is that of ``ClipBank.frame_coords`` + ``sample`` + ``blend_layers`` (the same row
helpers in the same order: the first override layer of a full mask is sampled straight into the
pose, which is what ``blend_layers`` does with a factor of exactly 1; equal to float32 rounding,
bit for bit where LLVM vectorizes both alike); the world matrices come from the float32 chain of
the two-clip ``frame`` kernel (``_world_rows``) and the skinning matrices from ``affine16``, as
``pose_to_world`` and ``affine_mul`` compute them. ``stack_frame_par`` splits the characters in contiguous blocks over the
thread pool, each running ``stack_frame`` on its slices (results independent of the thread count).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .._jit import njit
from . import _numba_kernels as _nk
from . import _scratch  # noqa: F401  (in the cache key)
from ._kernel_jit import ZERO, _vinline, _vjitn as _vjit
from ._scratch import stack_empty, stack_zeros
from ._parallel_kernels import _blocks as blocks      # noqa: F401  (how many blocks a call of N characters takes)
from ._parallel_kernels import LINE, _span

_par = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", parallel=True, refcounts=False)
# the layer-stack row helpers, shared with ``blend_layers``
_mix3, _rest, _override_factors, _threshold_factors = _nk._mix3, _nk._rest, _nk._override_factors, _nk._threshold_factors

@_vjit
def _coords(c, tt, frames, offsets, fps, uniform, key_times, durations):
    """(f0, f1, alpha) of clip c at clip-local time tt, clamped onto [0, duration] first
    (``wrap_time(loop=False)``), then ``_numba_kernels.coord1`` (what ``frame_coords`` runs)."""
    tt = min(max(tt, 0.0), max(durations[c], 0.0))
    return _nk.coord1(c, tt, frames, offsets, fps, uniform, key_times)


@_vinline
def _sample_rows(T1, R1, S1, i0, i1, a, J3, J4, t, r, s):
    _nk._lerp_rows(T1[i0 * J3:(i0 + 1) * J3], T1[i1 * J3:(i1 + 1) * J3], a, t)
    _nk._lerp_rows(S1[i0 * J3:(i0 + 1) * J3], S1[i1 * J3:(i1 + 1) * J3], a, s)
    _nk._slerp_rows(R1[i0 * J4:(i0 + 1) * J4], R1[i1 * J4:(i1 + 1) * J4], a, r)


@_vjit
def stack_frame(T, R, S, ids, times, weights, masks, mask_idx, modes, frames, offsets, fps, uniform, key_times,
                durations, restT, restR, restS, threshold, parents, inv_bind, root, has_root,
                oT, oR, oS, world, skin):
    """N characters × L layer slots: ``ids`` (N, L) clip ids (-1: free), ``times`` (N, L) clip-local
    seconds, ``weights`` (N, L) float32 (slots of weight ≤ 0 are skipped), ``masks`` (M, J),
    ``mask_idx`` / ``modes`` (N, L) (0 override, 1 additive); bank rows T (F, J, 3), R (F, J, 4),
    S (F, J, 3) with the bank's key tables; rest pose rows (J, ...); ``inv_bind`` (J, 4, 4);
    ``root`` (N, 4, 4) each character's placement when ``has_root``. Writes the pose oT, oR, oS
    (N, J, ...), world and skinning matrices (N, J, 4, 4)."""
    N, L = ids.shape[0], ids.shape[1]
    J = restT.shape[0]
    J3, J4, J16 = 3 * J, 4 * J, 16 * J
    T1, R1, S1 = T.reshape(-1), R.reshape(-1), S.reshape(-1)
    rT, rR, rS = restT.reshape(-1), restR.reshape(-1), restS.reshape(-1)
    IB = inv_bind.reshape(-1)
    oT1, oR1, oS1, W1, K1 = oT.reshape(-1), oR.reshape(-1), oS.reshape(-1), world.reshape(-1), skin.reshape(-1)
    scratch = stack_empty(12 * J, np.float32)  # one sampled layer's rows, the running totals and factors
    lt, ls, lr = scratch[:J3], scratch[J3:2 * J3], scratch[2 * J3:2 * J3 + J4]
    tot, fac = scratch[2 * J3 + J4:2 * J3 + J4 + J], scratch[2 * J3 + J4 + J:]
    lq = _nk.empty64(_nk.QUADS)                 # local rows of 16 joints (``_world_rows``)
    for n in range(N):
        t = oT1[n * J3:(n + 1) * J3]
        r = oR1[n * J4:(n + 1) * J4]
        s = oS1[n * J3:(n + 1) * J3]
        first = True
        for l in range(L):                      # override layers in slot order (blend_layers)
            c = ids[n, l]
            wl = weights[n, l]
            if c < 0 or modes[n, l] != 0 or not wl > 0:
                continue
            i0, i1, a = _coords(c, times[n, l], frames, offsets, fps, uniform, key_times, durations)
            m = masks[mask_idx[n, l]]
            full = True
            for j in range(J):
                full &= wl * m[j] > ZERO
            if first and full:                  # factor 1 on every joint: the sample itself
                _sample_rows(T1, R1, S1, i0, i1, a, J3, J4, t, r, s)
                for j in range(J):
                    tot[j] = wl * m[j]
                first = False
                continue
            if first:
                _rest(rT, rR, rS, t, r, s, tot, J3, J4, J)
                first = False
            _sample_rows(T1, R1, S1, i0, i1, a, J3, J4, lt, lr, ls)
            _override_factors(wl, m, tot, fac, J)
            _mix3(t, r, s, lt, lr, ls, fac, t, r, s)
        if first:                               # no override layer: the rest pose
            _rest(rT, rR, rS, t, r, s, tot, J3, J4, J)
        if _threshold_factors(tot, threshold, fac, J):
            _mix3(rT, rR, rS, t, r, s, fac, t, r, s)
        for l in range(L):                      # then the additive layers on top
            c = ids[n, l]
            wl = weights[n, l]
            if c < 0 or modes[n, l] != 1 or not wl > 0:
                continue
            i0, i1, a = _coords(c, times[n, l], frames, offsets, fps, uniform, key_times, durations)
            _sample_rows(T1, R1, S1, i0, i1, a, J3, J4, lt, lr, ls)
            _additive(lt, lr, ls, masks[mask_idx[n, l]], wl, t, r, s)
        wm = W1[n * J16:(n + 1) * J16]
        _nk._world_rows(t, r, s, parents, wm, J, lq)
        if has_root:
            _place(root, n, wm, J)
        _skin_rows(wm, IB, K1[n * J16:(n + 1) * J16], J)


@_vjit
def _additive(dt, dr, ds, m, wl, t, r, s):
    _nk._additive_rows(dt, dr, ds, m, wl, t, r, s)


@_vjit
def _place(root, n, wm, J):
    """wm[j] = root[n] @ wm[j] for every joint (rows 0-2; affine, row 3 stays 0, 0, 0, 1)."""
    b00, b01, b02, b03 = root[n, 0, 0], root[n, 0, 1], root[n, 0, 2], root[n, 0, 3]
    b10, b11, b12, b13 = root[n, 1, 0], root[n, 1, 1], root[n, 1, 2], root[n, 1, 3]
    b20, b21, b22, b23 = root[n, 2, 0], root[n, 2, 1], root[n, 2, 2], root[n, 2, 3]
    for j in range(J):
        o = 16 * j
        l00, l01, l02, l03 = wm[o], wm[o + 1], wm[o + 2], wm[o + 3]
        l10, l11, l12, l13 = wm[o + 4], wm[o + 5], wm[o + 6], wm[o + 7]
        l20, l21, l22, l23 = wm[o + 8], wm[o + 9], wm[o + 10], wm[o + 11]
        wm[o] = b00 * l00 + b01 * l10 + b02 * l20
        wm[o + 1] = b00 * l01 + b01 * l11 + b02 * l21
        wm[o + 2] = b00 * l02 + b01 * l12 + b02 * l22
        wm[o + 3] = b00 * l03 + b01 * l13 + b02 * l23 + b03
        wm[o + 4] = b10 * l00 + b11 * l10 + b12 * l20
        wm[o + 5] = b10 * l01 + b11 * l11 + b12 * l21
        wm[o + 6] = b10 * l02 + b11 * l12 + b12 * l22
        wm[o + 7] = b10 * l03 + b11 * l13 + b12 * l23 + b13
        wm[o + 8] = b20 * l00 + b21 * l10 + b22 * l20
        wm[o + 9] = b20 * l01 + b21 * l11 + b22 * l21
        wm[o + 10] = b20 * l02 + b21 * l12 + b22 * l22
        wm[o + 11] = b20 * l03 + b21 * l13 + b22 * l23 + b23


@_vjit
def _skin_rows(wm, ib, out, J):
    """out[j] = wm[j] @ inv_bind[j] (affine 4x4, flat rows of 16 per joint; row 3 = 0, 0, 0, 1):
    one 16-lane product per matrix (``affine16``, as ``affine_mul``)."""
    for j in range(J):
        o = 16 * j
        _nk.affine16(wm, o, ib, o, out, o)


@_par
def stack_frame_par(T, R, S, ids, times, weights, masks, mask_idx, modes, frames, offsets, fps, uniform, key_times,
                    durations, restT, restR, restS, threshold, parents, inv_bind, root, has_root,
                    oT, oR, oS, world, skin, nb_):
    """``stack_frame`` over ``nb_`` threads, each taking the chunks of its home range of characters
    first, then what the others have not reached (``_parallel_kernels._span``)."""
    N = ids.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            stack_frame(T, R, S, ids[lo:hi], times[lo:hi], weights[lo:hi], masks, mask_idx[lo:hi], modes[lo:hi],
                        frames, offsets, fps, uniform, key_times, durations, restT, restR, restS, threshold, parents,
                        inv_bind, root[lo:hi], has_root, oT[lo:hi], oR[lo:hi], oS[lo:hi], world[lo:hi], skin[lo:hi])
            lo, hi, k = _span(counters, b, k, nb_, N, 1)


# -- the layer schedule's per-frame formulas (float64, no fastmath: the bits of the NumPy formulas
#    in playback.schedule / time_controller, one pass over the (N, L) slots instead of ~40 array ops)

_exact = njit(nogil=True, boundscheck=False)
_exact_inline = njit(nogil=True, boundscheck=False, inline="always")
# the same formulas over threads (no fastmath either)
_par_exact = njit(nogil=True, boundscheck=False, parallel=True, refcounts=False, fastmath=False)


@_exact_inline
def _max(a, b):
    """np.maximum's choice, a NaN on either side included (a phase written as NaN must reach the
    checks, not become 0 under a ``once`` clamp); of two equal zeros it keeps ``a`` where NumPy
    keeps ``b`` (the same time either way)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@_exact_inline
def _min(a, b):
    """np.minimum's choice (NaN and zeros as :func:`_max`)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


@_exact_inline
def _mod(a, b):
    """np.mod for floats (sign of the divisor)."""
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = np.copysign(0.0, b)
    return m


@_exact_inline
def _time(p, d, mode):
    """``time_controller.phase_to_time`` of one slot."""
    if not d > 0.0:
        return 0.0
    if mode == 0:
        return _mod(p, d)
    if mode == 1:
        return _min(_max(p, 0.0), _max(d, 0.0))
    m2 = _mod(p, 2 * d)
    return m2 if m2 <= d else 2 * d - m2


@_exact_inline
def _progress(clock, span):
    if span > 0.0:
        return _min(_max(clock / span, 0.0), 1.0)
    return 1.0


@_exact
def advance_slots(dt, phases, w_clock, clip_ids, frozen, playing, speed, direction, time_scale, loops, durations,
                  release, w_span, out_phases, out_clock):
    """``LayerSchedule.advance`` without blend spaces: new phases and fade clocks (N, L) into
    ``out_phases`` / ``out_clock``; returns the number of ``release`` slots whose fade has ended, or
    -1 where a character's speed is not finite or its direction not ±1 (what an in-place write of
    ``Crowd.speed`` / ``direction`` can leave: the caller says which; its state is unchanged, the
    outputs are fresh arrays)."""
    N, L = phases.shape[0], phases.shape[1]
    C = durations.shape[0]
    gone = 0
    for n in range(N):
        sp, di = speed[n], direction[n]
        if not (sp - sp == 0.0) or not (di == 1.0 or di == -1.0):      # NaN or inf; not +1 / -1
            return -1
        rate = sp * di if playing[n] else 0.0
        dr = dt * rate
        for l in range(L):
            c = clip_ids[n, l]
            live = c >= 0
            step = dr * time_scale[n, l] if (live and not frozen[n, l]) else 0.0
            p = phases[n, l] + step
            if loops[n, l] == 1:
                p = _min(_max(p, 0.0), _max(durations[min(max(c, 0), C - 1)], 0.0))
            out_phases[n, l] = p
            k = w_clock[n, l] + dt if (live and playing[n]) else w_clock[n, l]
            out_clock[n, l] = k
            if release[n, l] and _progress(k, w_span[n, l]) >= 1.0:
                gone += 1
    return gone


@_exact
def snapshot(phases, clip_ids, loops, durations, w_from, w_to, w_clock, w_span, w_scale, weights, times, w32):
    """``LayerSchedule._snapshot``: layer weights (N, L) (float64 and float32) and clip-local times.
    Returns False where a slot holds a clip id past the bank or a time that is not finite (what
    the general path's sampling reports as an error; the fused frame must not read such a slot)."""
    return _snapshot_rows(0, phases.shape[0], phases, clip_ids, loops, durations, w_from, w_to, w_clock, w_span,
                          w_scale, weights, times, w32)


@_exact_inline
def _none_set(flags, nb_):
    """Whether no thread set its flag (flags[b * LINE]: one cache line per thread)."""
    bad = 0
    for b in range(nb_):
        bad += flags[b * LINE]
    return bad == 0


@_par_exact
def snapshot_par(phases, clip_ids, loops, durations, w_from, w_to, w_clock, w_span, w_scale, weights, times, w32,
                 nb_):
    """:func:`snapshot` over ``nb_`` threads (home ranges, guided chunks), the same arithmetic per
    slot: for the paths that do not take the fused frame (IK, compressed clips sampled from their
    streams, a caller of ``sample_pose``), which run the snapshot alone (the fused frame runs it
    within its own call, :func:`snapshot_frame_par`)."""
    N = phases.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    oks = stack_zeros(nb_ * LINE, np.int64)        # per thread: 1 where a slot was not valid
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            if not _snapshot_rows(lo, hi, phases, clip_ids, loops, durations, w_from, w_to, w_clock, w_span, w_scale,
                                  weights, times, w32):
                oks[b * LINE] = 1
            lo, hi, k = _span(counters, b, k, nb_, N, 1)
    return _none_set(oks, nb_)


@_par_exact
def snapshot_frame_par(phases, clip_ids, loops, sdur, w_from, w_to, w_clock, w_span, w_scale, weights, times, w32,
                       T, R, S, masks, mask_idx, modes, frames, offsets, fps, uniform, key_times, durations, restT,
                       restR, restS, threshold, parents, inv_bind, root, has_root, oT, oR, oS, world, skin, nb_):
    """:func:`snapshot_par` and :func:`stack_frame_par` in one parallel call: per chunk of characters
    (the same home ranges and chunks), its slots' weights and clip times, then the fused frame of
    those characters, which reads them (``clip_ids``, ``times``, ``w32``) straight from the core that
    wrote them. One call instead of two: a worker that was asleep (a game's frame after its 16 ms
    wait: ~0.3 ms to wake on this VM) is waited for once, while the calling thread already works
    through the chunks, instead of holding the first call's end while nothing is left to do. The
    same arithmetic per slot (no fastmath here: the schedule's formulas are those of NumPy, bit for
    bit; ``stack_frame`` keeps its own flags). False: a slot is not valid (a clip id past the bank, a
    time not finite); the frames of the chunks holding one are not written, and the caller takes
    the general path, which reports it."""
    N = phases.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)   # per thread, the next chunk of its home range
    oks = stack_zeros(nb_ * LINE, np.int64)        # per thread: 1 where a slot was not valid
    for b in nb.prange(nb_):
        lo, hi, k = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            if _snapshot_rows(lo, hi, phases, clip_ids, loops, sdur, w_from, w_to, w_clock, w_span, w_scale,
                              weights, times, w32):
                stack_frame(T, R, S, clip_ids[lo:hi], times[lo:hi], w32[lo:hi], masks, mask_idx[lo:hi],
                            modes[lo:hi], frames, offsets, fps, uniform, key_times, durations, restT, restR, restS,
                            threshold, parents, inv_bind, root[lo:hi], has_root, oT[lo:hi], oR[lo:hi], oS[lo:hi],
                            world[lo:hi], skin[lo:hi])
            else:
                oks[b * LINE] = 1
            lo, hi, k = _span(counters, b, k, nb_, N, 1)
    return _none_set(oks, nb_)


@_exact_inline
def _snapshot_rows(n0, n1, phases, clip_ids, loops, durations, w_from, w_to, w_clock, w_span, w_scale, weights,
                   times, w32):
    L = phases.shape[1]
    C = durations.shape[0]
    ok = True
    for n in range(n0, n1):
        for l in range(L):
            c = clip_ids[n, l]
            if c >= C:
                ok = False
            d = durations[min(max(c, 0), C - 1)]
            tt = _time(phases[n, l], d, loops[n, l])
            ok &= np.isfinite(tt)
            times[n, l] = tt
            a = w_from[n, l]
            w = (a + (w_to[n, l] - a) * _progress(w_clock[n, l], w_span[n, l])) * w_scale[n, l]
            w = w if c >= 0 else 0.0
            weights[n, l] = w
            w32[n, l] = np.float32(w)
    return ok
