"""The Numba kernels of the encoder's incremental trial evaluator (``_search.Evaluator``, where the
method is described): decoding the plan's keys at given widths, the sampler's interpolation and
forward kinematics per joint and frame, the error bound, and the per-segment evaluations (all
joints, the joints below changed tracks, one track's subtree, the refinement's commits). The encoder's lever arms (``max_reach``) are in ``_reach``."""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit
from ..runtime._numba_kernels import _slerp, rot_scale3x3
from ..runtime._world_kernels import store_rows3
from .error import joint_error
from ._reach import max_reach  # noqa: F401  (importable from here as before)

_exact = njit(fastmath=True, nogil=True, boundscheck=False, refcounts=False)
_fast = njit(fastmath=True, nogil=True, boundscheck=False, inline="always", refcounts=False)
_par = njit(fastmath=True, nogil=True, boundscheck=False, parallel=True, refcounts=False)

INV255 = 1.0 / 255.0
INV_LEVELS = np.array([0.0] + [1.0 / ((1 << w) - 1) for w in range(1, 25)])
OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.int64)
ONE = np.float32(1.0)


@_fast
def _quantize(x, lo, es, w):
    """The encoder's integer for one value (``_Plan.encode``: round half to even, clipped)."""
    if w == 0:
        return 0
    levels = (1 << w) - 1
    q = np.rint((x - lo) / es * levels)
    return np.int64(min(max(q, 0.0), float(levels)))


@_fast
def _dequant(q, w, cmin, cext, smin, sext):
    """The decoder's value (``_sampler._range`` and ``_value``)."""
    lo = cmin + cext * (smin * INV255)
    ext = cext * (sext * INV255)
    if w == 0:
        return lo + 0.5 * ext
    return lo + ext * (np.float64(q) * INV_LEVELS[w])


@_fast
def _decode_key(X, lo_q, es_q, cmin, cext, srange, L, g, k, a, w, out, kk, j):
    """Key k of animated track a (segment g, ``w`` bits) into out[kk, j]: three components, or a
    rotation rebuilt at component L[k, a] (L < 0: a vector track)."""
    q0 = _quantize(X[k, a, 0], lo_q[g, a, 0], es_q[g, a, 0], w)
    q1 = _quantize(X[k, a, 1], lo_q[g, a, 1], es_q[g, a, 1], w)
    q2 = _quantize(X[k, a, 2], lo_q[g, a, 2], es_q[g, a, 2], w)
    v0 = _dequant(q0, w, cmin[a, 0], cext[a, 0], np.float64(srange[g, a, 0]), np.float64(srange[g, a, 3]))
    v1 = _dequant(q1, w, cmin[a, 1], cext[a, 1], np.float64(srange[g, a, 1]), np.float64(srange[g, a, 4]))
    v2 = _dequant(q2, w, cmin[a, 2], cext[a, 2], np.float64(srange[g, a, 2]), np.float64(srange[g, a, 5]))
    m = L[k, a]
    if m < 0:
        out[kk, j, 0], out[kk, j, 1], out[kk, j, 2] = v0, v1, v2
        return
    ss = v0 * v0 + v1 * v1 + v2 * v2          # _sampler._rebuild
    big = math.sqrt(max(0.0, 1.0 - ss))
    inv_n = 1.0 / math.sqrt(ss) if ss > 1.0 else 1.0
    out[kk, j, OTHERS[m, 0]] = v0 * inv_n
    out[kk, j, OTHERS[m, 1]] = v1 * inv_n
    out[kk, j, OTHERS[m, 2]] = v2 * inv_n
    out[kk, j, m] = big * inv_n


@_exact
def _decode_segment(g, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, widths, anim, out, have):
    """The tracks of segment g whose keys in ``out`` are not already at their width (``have``)."""
    for a in range(anim.shape[0]):
        w = np.int64(widths[g, a])
        if have[g, a] == w:
            continue
        have[g, a] = w
        for k in range(seg_starts[g], seg_starts[g + 1]):
            _decode_key(X, lo_q, es_q, cmin, cext, srange, L, g, k, a, w, out, k, anim[a])


@_exact
def _decode_track_segment(g, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, col, a, out, j):
    for k in range(seg_starts[g], seg_starts[g + 1]):
        _decode_key(X, lo_q, es_q, cmin, cext, srange, L, g, k, a, np.int64(col[g]), out, k, j)


# Each kernel below runs over the segments with ``todo``: ``*_par`` spreads them over the threads,
# ``*_one`` runs them in the calling thread (small trials: a parallel launch costs more than them;
# the kernels run once per search, or on a single segment's keys, have only the one-thread form).

@_par
def decode_segments_par(todo, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, widths, anim, out, have):
    """Every key of every animated track of one kind, in the segments with ``todo``, into out (K, J, C)."""
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            _decode_segment(g, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, widths, anim, out, have)


@_exact
def decode_segments_one(todo, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, widths, anim, out, have):
    for g in range(todo.shape[0]):
        if todo[g]:
            _decode_segment(g, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, widths, anim, out, have)


@_exact
def decode_track_one(todo, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, col, a, out, j):
    for g in range(todo.shape[0]):
        if todo[g]:
            _decode_track_segment(g, seg_starts, X, lo_q, es_q, cmin, cext, srange, L, col, a, out, j)


@_exact
def frame_coords(times, kt, fps, every_frame, i0, i1, alpha):
    """The sampler's key interval and factor at each time (``sample_packed``'s first lines)."""
    K = kt.shape[0]
    last = max(K - 2, 0)
    for n in range(times.shape[0]):
        t = times[n]
        if every_frame:
            a0 = min(max(np.int64(t * fps), 0), last)
        else:
            lo, hi = 0, last
            while lo < hi:
                mid = (lo + hi + 1) >> 1
                if kt[mid] <= t:
                    lo = mid
                else:
                    hi = mid - 1
            a0 = lo
        a1 = min(a0 + 1, K - 1)
        span = kt[a1] - kt[a0]
        al = 1.0 if K > 1 else 0.0
        if span > 0:
            al = min(max((t - kt[a0]) / span, 0.0), 1.0)
        i0[n], i1[n], alpha[n] = a0, a1, np.float32(al)


@_fast
def lerp3(A, k0, k1, j, a):
    """A[k0, j] + (A[k1, j] - A[k0, j]) · a, three components (the samplers' lerp)."""
    return (A[k0, j, 0] + (A[k1, j, 0] - A[k0, j, 0]) * a, A[k0, j, 1] + (A[k1, j, 1] - A[k0, j, 1]) * a,
            A[k0, j, 2] + (A[k1, j, 2] - A[k0, j, 2]) * a)


@_fast
def _hot_first(m, f0, h):
    """The m-th frame a segment from frame f0 is evaluated at: the frame where it failed last, h,
    first (m = 0), then the others in order."""
    if m == 0:
        return h
    f = f0 + m - 1
    return f if f < h else f + 1


@_fast
def _sample(Tk, Rk, Sk, k0, k1, a32, j, L):
    """L[j, :10] = joint j's rotation (x, y, z, w), translation and scale sampled between keys k0
    and k1 at a32, as ``sample_packed`` interpolates. A frame's joints are sampled first, then
    placed (:func:`_place`) parent-first: the sampling then has no dependency on the parent chain,
    and the two loops ran 25 % faster than sampling and placing joint by joint, bit for bit."""
    tx, ty, tz = lerp3(Tk, k0, k1, j, a32)
    sx, sy, sz = lerp3(Sk, k0, k1, j, a32)
    x, y, z, w = _slerp(Rk[k0, j, 0], Rk[k0, j, 1], Rk[k0, j, 2], Rk[k0, j, 3],
                        Rk[k1, j, 0], Rk[k1, j, 1], Rk[k1, j, 2], Rk[k1, j, 3], a32)
    L[j, 0], L[j, 1], L[j, 2], L[j, 3] = x, y, z, w
    L[j, 4], L[j, 5], L[j, 6] = tx, ty, tz
    L[j, 7], L[j, 8], L[j, 9] = sx, sy, sz


@_fast
def _place(L, j, parent, psrc, f, dst):
    """dst[f, j] = psrc[f, parent] @ the local matrix of joint j sampled into L (:func:`_sample`)."""
    compose(L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5], L[j, 6], L[j, 7], L[j, 8], L[j, 9],
            j, parent, psrc, f, dst)


@_fast
def compose(x, y, z, w, tx, ty, tz, sx, sy, sz, j, parent, psrc, f, dst):
    """dst[f, j] = psrc[f, parent] @ T·R·S (``pose_to_world_f64``'s own arithmetic), matrices of
    three rows (F, J, 3, 4): the search's world matrices (a quarter less memory and traffic than
    4 x 4; the error reads rows 0-2 only)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = rot_scale3x3(x, y, z, w, sx, sy, sz)
    store_rows3(psrc, dst, f, j, parent, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)


@_fast
def _passes(wr, wl, f, j, d, unit, budget):
    """Whether joint j at frame f is within the budget (cm) by the shell-ball bound, as
    ``measure_error`` computes it (ball · unit ≤ budget); the Frobenius bound first (it is ≥ the
    spectral one and ≥ ACL's points, so under the budget it settles the question)."""
    dt2 = 0.0
    fr = 0.0
    for r in range(3):          # wr float32 or float64: the differences in float64 either way
        x = np.float64(wr[f, j, r, 3]) - wl[f, j, r, 3]
        dt2 += x * x
        for c in range(3):
            e = np.float64(wr[f, j, r, c]) - wl[f, j, r, c]
            fr += e * e
    b2 = budget * budget / (unit * unit * (1.0 + 1e-9))
    if 2.0 * (dt2 + fr * d * d) <= b2:                 # (x + y)² ≤ 2(x² + y²): no square root
        return True
    if (math.sqrt(dt2) + math.sqrt(fr) * d) * unit * (1.0 + 1e-9) <= budget:
        return True
    return joint_error(wr, wl, f, j, d)[0] * unit <= budget


@_exact
def _segment_all(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full, hot, L):
    """Every joint of the frames of segment g: world matrices into W, pass flags into P (all of them
    when ``full``; else it stops at the first failure, trying first the frame where the segment
    failed last, hot[g], and remembering the new one); whether all pass. L (J, 16) float32 scratch."""
    ok = True
    J = parents.shape[0]
    f0, f1 = first_frame[g], first_frame[g + 1]
    h = min(f0 + hot[g], f1 - 1)
    for m in range(f1 - f0):
        f = _hot_first(m, f0, h)
        k0, k1, a32 = i0[f], i1[f], alpha[f]
        for j in range(J):
            _sample(Tk, Rk, Sk, k0, k1, a32, j, L)
        for j in range(J):
            _place(L, j, parents[j], W, f, W)
            p = _passes(wr, W, f, j, d, unit, budget)
            P[f, j] = p
            if not p:
                ok = False
                if not full:
                    hot[g] = f - f0
                    return False
    return ok


@_exact
def _segment_inc(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, hot,
                 rows, last, complete, dep_lo, dep_hi, track_joint, dirty, L):
    """As :func:`_segment_all` (stopping at the first failure), recomputing only the joints whose
    chain has a track whose width changed (in the segments g reads) since W and P were last
    computed for g's frames: ``rows`` (G, NT) the new widths per track, ``last`` (G, D, NT) the
    widths of g's dependencies then, ``complete[g]`` whether that evaluation finished."""
    J = parents.shape[0]
    NT = rows.shape[1]
    lo, hi = dep_lo[g], dep_hi[g]
    dirty[:] = True
    if complete[g]:
        dirty[:] = False
        for s in range(lo, hi + 1):
            for t in range(NT):
                if rows[s, t] != last[g, s - lo, t]:
                    dirty[track_joint[t]] = True
        for j in range(J):
            if parents[j] >= 0 and dirty[parents[j]]:
                dirty[j] = True
    for s in range(lo, hi + 1):
        for t in range(NT):
            last[g, s - lo, t] = rows[s, t]
    complete[g] = False
    f0, f1 = first_frame[g], first_frame[g + 1]
    h = min(f0 + hot[g], f1 - 1)
    for m in range(f1 - f0):
        f = _hot_first(m, f0, h)
        k0, k1, a32 = i0[f], i1[f], alpha[f]
        for j in range(J):
            if dirty[j]:
                _sample(Tk, Rk, Sk, k0, k1, a32, j, L)
        for j in range(J):
            if not dirty[j]:
                continue
            _place(L, j, parents[j], W, f, W)
            p = _passes(wr, W, f, j, d, unit, budget)
            P[f, j] = p
            if not p:
                hot[g] = f - f0
                return False
    complete[g] = True
    return True


@_par
def eval_inc_par(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, hot, rows, last,
                 complete, dep_lo, dep_hi, track_joint, dirty, L, seg_ok):
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_inc(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget,
                                     hot, rows, last, complete, dep_lo, dep_hi, track_joint, dirty[g], L[g])


@_exact
def eval_inc_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, hot, rows, last,
                 complete, dep_lo, dep_hi, track_joint, dirty, L, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_inc(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget,
                                     hot, rows, last, complete, dep_lo, dep_hi, track_joint, dirty[g], L[g])


@_exact
def _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit, budget,
                 seg_pass, hot, L):
    """A trial changing one joint's track in segment g: the joints of ``sub`` (that joint and its
    descendants, parent-first) get world matrices in Wt from the committed W of the first one's
    parent and are checked; every other joint keeps its committed pass flag P (all true when
    ``seg_pass[g]``: then not read). It stops at the first failure, trying first the frame where
    this track's trial failed last in g (``hot[g]``, from the segment's first frame), and
    remembers the new one."""
    f0, f1 = first_frame[g], first_frame[g + 1]
    others = not seg_pass[g]
    h = min(f0 + hot[g], f1 - 1)
    for m in range(f1 - f0):
        f = _hot_first(m, f0, h)
        if others:
            for j in range(parents.shape[0]):
                if not insub[j] and not P[f, j]:
                    return False
        k0, k1, a32 = i0[f], i1[f], alpha[f]
        for i in range(sub.shape[0]):
            _sample(Tk, Rk, Sk, k0, k1, a32, sub[i], L)
        for i in range(sub.shape[0]):
            j = sub[i]
            p = parents[j]
            if p >= 0 and insub[p]:
                _place(L, j, p, Wt, f, Wt)
            else:
                _place(L, j, p, W, f, Wt)
            if not _passes(wr, Wt, f, j, d, unit, budget):
                hot[g] = f - f0
                return False
    return True


@_exact
def commit_keys(take, back, seg_starts, keys, trial_keys, j, key_new, key_same):
    """A single-track trial's keys of joint j: those of the segments ``take`` (G,) bool become
    committed (``keys``), those of the segments ``back`` go back to the committed ones in
    ``trial_keys``; key_new (K,) bool: the keys taken, key_same (K,): those not sent back."""
    for g in range(take.shape[0]):
        for k in range(seg_starts[g], seg_starts[g + 1]):
            key_new[k] = take[g]
            key_same[k] = not back[g]
            if take[g]:
                for c in range(keys.shape[2]):
                    keys[k, j, c] = trial_keys[k, j, c]
            elif back[g]:
                for c in range(keys.shape[2]):
                    trial_keys[k, j, c] = keys[k, j, c]


@_exact
def commit_subtree_one(todo, passed, key_same, key_new, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, wr, Wt,
                       W, P, d, unit, budget, L, seg_pass):
    """Commit a single-track trial for the joints of ``sub`` at the frames of the segments with
    ``todo``: a frame of a segment that ``passed`` the trial whose two keys are as now committed
    (``key_same`` (K,) bool: not in a segment whose change was refused) takes the trial's matrices
    (what recomputing would give, bit for bit: the same arithmetic on the same keys and parent
    matrices) and passes; a frame reading no key the commit changed (``key_new`` (K,) bool: the
    keys of the accepted segments) keeps its matrices and flags (the same keys and parent
    matrices as when they were computed); any other frame is recomputed and measured.
    seg_pass[g]: whether every joint passes at every frame of g."""
    for g in range(todo.shape[0]):
        if not todo[g]:
            continue
        for f in range(first_frame[g], first_frame[g + 1]):
            if passed[g] and key_same[i0[f]] and key_same[i1[f]]:
                for n in range(sub.shape[0]):
                    j = sub[n]
                    for r in range(3):
                        for c in range(4):
                            W[f, j, r, c] = Wt[f, j, r, c]
                    P[f, j] = True
            elif key_new[i0[f]] or key_new[i1[f]]:
                for n in range(sub.shape[0]):
                    _sample(Tk, Rk, Sk, i0[f], i1[f], alpha[f], sub[n], L)
                for n in range(sub.shape[0]):
                    j = sub[n]
                    _place(L, j, parents[j], W, f, W)
                    P[f, j] = _passes(wr, W, f, j, d, unit, budget)
        ok = True
        for f in range(first_frame[g], first_frame[g + 1]):
            for j in range(parents.shape[0]):
                ok = ok and P[f, j]
        seg_pass[g] = ok


@_exact
def eval_all_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full, hot, L, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_all(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full,
                                     hot, L[g])


@_par
def eval_all_par(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full, hot, L, seg_ok):
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_all(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full,
                                     hot, L[g])


@_par
def eval_subtree_par(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit,
                     budget, seg_pass, hot, L, seg_ok):
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P,
                                     d, unit, budget, seg_pass, hot, L[g])


@_exact
def eval_subtree_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit,
                     budget, seg_pass, hot, L, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P,
                                     d, unit, budget, seg_pass, hot, L[g])
