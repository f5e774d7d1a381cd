"""The budget search's greedy refinement (``budget_search._Search.refine``) compiled whole, for
plans whose segments are independent: every frame of a segment reads only that segment's keys
(every frame kept, as the 0.01 cm budget keeps them), so a trial's answer in one segment never
depends on another segment's widths.

The refinement then decomposes by segment: the passes over the tracks (r, t, s, each in order),
one bit off a track where the segment stays under the budget, give in each segment exactly what
the track-by-track loop over every segment at once gives (``_search.Evaluator.trial_track`` and
``commit_track``, which stay as the reference and for dependent segments). A segment whose pass
took nothing takes nothing in a later pass either (the same trials on the same state), so running
each segment's passes until one takes nothing ends where the global loop, which stops after a pass
where no segment took anything, ends. Segments run in parallel, in chunks of contiguous
segments from per-thread home ranges (``refine_par``, ``_parallel_kernels._span``).

Per segment and track the kernel does what the reference does: the track's keys decoded at one bit
less into the trial keys, its joint's subtree evaluated over the segment's frames
(``_segment_sub``), then the keys, world matrices and pass flags committed, or the keys sent back;
a trial that failed before with nothing changed since on its joint's chain (``ver``) and every
joint passing then and now is answered from that memo, as ``trial_track`` does.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit
from ..runtime._parallel_kernels import LINE, _span
from .bits import MAX_BITS
from ._trial_kernels import _decode_key, _segment_sub

_exact = njit(fastmath=True, nogil=True, boundscheck=False, refcounts=False)


@_exact
def _refine_kind(g, kd, ctx, L):
    """One pass over the animated tracks of one kind in segment g; whether a trial passed (one bit
    taken off, or a track already at 0 bits in a passing segment, as the reference counts it).
    ``kd``: the kind's (X, lo3, es3, cmin, cext, srange, Lsel, anim, base, adjust, widths, keys,
    trial_keys, hot, failed); ``ctx``: the evaluator's state (:func:`refine_one`)."""
    X, lo3, es3, cmin, cext, srange, Ls, anim, base, adjust, widths, keys, tkeys, hot, failed = kd
    (memo, skips, seg_starts, first_frame, i0, i1, alpha, Tt, Rt, St, parents, sub_ptr, sub_idx, insub, chain,
     wr, W, Wt, P, d, unit, budget, seg_pass, ver) = ctx
    any_ok = False
    k0, k1 = seg_starts[g], seg_starts[g + 1]
    f0, f1 = first_frame[g], first_frame[g + 1]
    J = parents.shape[0]
    C = keys.shape[2]
    for a in range(anim.shape[0]):
        j = anim[a]
        col = min(max(base[g, a] + adjust[g, a] - 1, 0), MAX_BITS)
        if col == widths[g, a]:          # clipped at 0 bits: the segment answers as it stands
            failed[g, a] = -1
            if seg_pass[g]:
                adjust[g, a] -= 1
                any_ok = True
            continue
        fp = 0
        for k in range(J):
            if chain[k, j]:
                fp += ver[g, k]
        was = seg_pass[g]
        if memo and was and failed[g, a] == fp:
            skips[g] += 1
            continue                     # failed before on the same inputs: fails again
        for k in range(k0, k1):
            _decode_key(X, lo3, es3, cmin, cext, srange, Ls, g, k, a, col, tkeys, k, j)
        lo, hi = sub_ptr[j], sub_ptr[j + 1]
        if not _segment_sub(g, first_frame, i0, i1, alpha, Tt, Rt, St, parents, sub_idx[lo:hi], insub[j], wr, W, Wt,
                            P, d, unit, budget, seg_pass, hot[a], L):
            failed[g, a] = fp if was else -1
            for k in range(k0, k1):
                for c in range(C):
                    tkeys[k, j, c] = keys[k, j, c]
            continue
        failed[g, a] = -1
        adjust[g, a] -= 1
        any_ok = True
        widths[g, a] = col
        ver[g, j] += 1
        for k in range(k0, k1):
            for c in range(C):
                keys[k, j, c] = tkeys[k, j, c]
        for f in range(f0, f1):
            for n in range(lo, hi):
                s = sub_idx[n]
                for r in range(3):
                    for c in range(4):
                        W[f, s, r, c] = Wt[f, s, r, c]
                P[f, s] = True
        all_pass = True
        for f in range(f0, f1):
            for s in range(J):
                all_pass = all_pass and P[f, s]
        seg_pass[g] = all_pass
    return any_ok


@_exact
def _refine_segment(g, passes, kinds, ctx, L):
    """Segment g's passes (r, t, s tracks in order each), until one takes nothing; the passes run."""
    kr, kt, ks = kinds
    for p in range(passes):
        took = _refine_kind(g, kr, ctx, L)
        took |= _refine_kind(g, kt, ctx, L)
        took |= _refine_kind(g, ks, ctx, L)
        if not took:
            return p + 1
    return passes


@_exact
def refine_one(todo, passes, kinds, ctx, L, runs):
    """The segments with ``todo`` in the calling thread; runs[g]: the passes segment g ran.
    ``kinds``: the r, t and s kinds' arrays (:func:`_refine_kind`); ``ctx``: (memo: whether a
    repeated failure is answered from the memo, skips (G,): trials so answered, seg_starts,
    first_frame, i0, i1, alpha, the trial keys T, R, S, parents, the subtrees (CSR pointers,
    joints, (J, J) masks), chain (J, J), the raw world matrices, W, Wt, P, d, unit, budget,
    seg_pass, ver); L (G, J, 16) scratch."""
    for g in range(runs.shape[0]):
        if todo[g]:
            runs[g] = _refine_segment(g, passes, kinds, ctx, L[g])


@_exact
def refine_share(todo, passes, kinds, ctx, L, runs, counters, b, nb_):
    """Thread b's share of :func:`refine_one` over nb_ threads: the chunks of contiguous segments
    of its own home range first, then those of the others' ranges not yet taken
    (``_parallel_kernels._span`` on ``counters``, nb_ * LINE zeros); neighbouring segments, whose
    per-segment entries (pass flags, memo rows) share cache lines, are then mostly in one thread."""
    G = runs.shape[0]
    lo, hi, k = _span(counters, b, 0, nb_, G, 1)
    while lo < hi:
        for g in range(lo, hi):
            if todo[g]:
                runs[g] = _refine_segment(g, passes, kinds, ctx, L[g])
        lo, hi, k = _span(counters, b, k, nb_, G, 1)


_pool, _pool_size, _pool_pid = None, 0, None


def _workers(n):
    """A pool of at least n threads, made again in a forked child (whose copy of the parent's pool
    has no threads: work queued there would never run)."""
    global _pool, _pool_size, _pool_pid
    import os
    from concurrent.futures import ThreadPoolExecutor
    if _pool is None or _pool_size < n or _pool_pid != os.getpid():
        _pool, _pool_size, _pool_pid = ThreadPoolExecutor(n, thread_name_prefix="skelanim-refine"), n, os.getpid()
    return _pool


def refine_par(todo, passes, kinds, ctx, L, runs, nb_):
    """:func:`refine_one` over nb_ threads: the calling thread and nb_ - 1 of a pool, each running
    :func:`refine_share` (which releases the GIL). Python threads rather than a ``prange``: Numba's
    parallel loops cannot take the tuples of arrays the kernel is given. A pool thread that starts
    late (or is busy with another call's share) finds its range taken and returns at once."""
    pool = _workers(nb_ - 1)
    counters = np.zeros(nb_ * LINE, np.int64)
    futs = [pool.submit(refine_share, todo, passes, kinds, ctx, L, runs, counters, b, nb_) for b in range(1, nb_)]
    refine_share(todo, passes, kinds, ctx, L, runs, counters, 0, nb_)
    for f in futs:
        f.result()
