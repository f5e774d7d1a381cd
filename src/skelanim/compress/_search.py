"""The encoder's budget search, evaluated in Numba, incrementally and over every core.

A trial of the search asks: with these bit widths, which segments keep every frame's error under the
budget? The reference answer (``codec._Search`` in reference mode) encodes the whole clip, samples it
through the packed sampler, runs forward kinematics and measures every joint at every frame. This
module answers the same question without the bit stream and with only the work that can change:

* keys are quantized and dequantized straight from the plan's values (the encoder's rounding, the
  decoder's arithmetic), only in the segments a trial reads;
* a segment's frames read the keys of at most its two neighbouring segments, so a segment whose
  widths (and its neighbours') were already evaluated reuses that answer (the bisection's memo);
* a single track's trial (the greedy refinement) changes only that joint and its descendants: their
  world matrices are recomputed from the parent's (kept), everything else is the committed state's
  per-(frame, joint) pass flag;
* a segment stops at its first frame over the budget; a joint whose Frobenius bound
  |Δt| + ‖ΔA‖_F·r is under the budget skips the exact spectral norm;
* segments run in parallel (``prange``), one thread each.

The arithmetic mirrors the runtime path the guarantee is measured on (``_sampler.sample_packed``'s
dequantization and interpolation, ``pose_to_world_f64``'s forward kinematics, ``error``'s bound),
so the answers agree with it; the encoder still measures its final choice through that real path
(``measure_error``) and falls back to the reference search if they ever disagree.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit
from ..runtime._numba_kernels import _slerp, rot_scale3x3, store_world
from .error import joint_error

_exact = njit(fastmath=True, nogil=True, boundscheck=False)
_fast = njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
_par = njit(fastmath=True, nogil=True, boundscheck=False, parallel=True)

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
def _world(Tk, Rk, Sk, k0, k1, a32, j, parent, psrc, f, dst):
    """dst[f, j] = psrc[f, parent] @ local (T, R, S of joint j sampled between keys k0 and k1 at a32,
    as ``sample_packed`` interpolates; the product as ``pose_to_world_f64``'s kernel)."""
    tx = Tk[k0, j, 0] + (Tk[k1, j, 0] - Tk[k0, j, 0]) * a32
    ty = Tk[k0, j, 1] + (Tk[k1, j, 1] - Tk[k0, j, 1]) * a32
    tz = Tk[k0, j, 2] + (Tk[k1, j, 2] - Tk[k0, j, 2]) * a32
    sx = Sk[k0, j, 0] + (Sk[k1, j, 0] - Sk[k0, j, 0]) * a32
    sy = Sk[k0, j, 1] + (Sk[k1, j, 1] - Sk[k0, j, 1]) * a32
    sz = Sk[k0, j, 2] + (Sk[k1, j, 2] - Sk[k0, j, 2]) * a32
    x, y, z, w = _slerp(Rk[k0, j, 0], Rk[k0, j, 1], Rk[k0, j, 2], Rk[k0, j, 3],
                        Rk[k1, j, 0], Rk[k1, j, 1], Rk[k1, j, 2], Rk[k1, j, 3], a32)
    compose(x, y, z, w, tx, ty, tz, sx, sy, sz, j, parent, psrc, f, dst)


@_fast
def compose(x, y, z, w, tx, ty, tz, sx, sy, sz, j, parent, psrc, f, dst):
    """dst[f, j] = psrc[f, parent] @ T·R·S (``pose_to_world_f64``'s own arithmetic)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = rot_scale3x3(x, y, z, w, sx, sy, sz)
    store_world(psrc, dst, f, j, parent, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)


@_fast
def _passes(wr, wl, f, j, d, unit, budget):
    """Whether joint j at frame f is within the budget (cm) by the shell-ball bound, as
    ``measure_error`` computes it (ball · unit ≤ budget); the Frobenius bound first (it is ≥ the
    spectral one and ≥ ACL's points, so under the budget it settles the question)."""
    dt2 = 0.0
    fr = 0.0
    for r in range(3):
        x = wr[f, j, r, 3] - wl[f, j, r, 3]
        dt2 += x * x
        for c in range(3):
            e = wr[f, j, r, c] - wl[f, j, r, c]
            fr += e * e
    b2 = budget * budget / (unit * unit * (1.0 + 1e-9))
    if 2.0 * (dt2 + fr * d * d) <= b2:                 # (x + y)² ≤ 2(x² + y²): no square root
        return True
    if (math.sqrt(dt2) + math.sqrt(fr) * d) * unit * (1.0 + 1e-9) <= budget:
        return True
    return joint_error(wr, wl, f, j, d)[0] * unit <= budget


@_exact
def _segment_all(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full, hot):
    """Every joint of the frames of segment g: world matrices into W, pass flags into P (all of them
    when ``full``; else it stops at the first failure, trying first the frame where the segment
    failed last, hot[g], and remembering the new one); whether all pass."""
    ok = True
    f0, f1 = first_frame[g], first_frame[g + 1]
    h = min(f0 + hot[g], f1 - 1)
    for n in range(f0 - 1, f1):
        f = h if n < f0 else n
        if n == h:
            continue
        for j in range(parents.shape[0]):
            _world(Tk, Rk, Sk, i0[f], i1[f], alpha[f], j, parents[j], W, f, W)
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
                 rows, last, complete, dep_lo, dep_hi, track_joint):
    """As :func:`_segment_all` (stopping at the first failure), recomputing only the joints whose
    chain has a track whose width changed (in the segments g reads) since W and P were last
    computed for g's frames: ``rows`` (G, NT) the new widths per track, ``last`` (G, D, NT) the
    widths of g's dependencies then, ``complete[g]`` whether that evaluation finished."""
    J = parents.shape[0]
    NT = rows.shape[1]
    lo, hi = dep_lo[g], dep_hi[g]
    dirty = np.ones(J, np.bool_)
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
    for n in range(f0 - 1, f1):
        f = h if n < f0 else n
        if n == h:
            continue
        for j in range(J):
            if not dirty[j]:
                continue
            _world(Tk, Rk, Sk, i0[f], i1[f], alpha[f], j, parents[j], W, f, W)
            p = _passes(wr, W, f, j, d, unit, budget)
            P[f, j] = p
            if not p:
                hot[g] = f - f0
                return False
    complete[g] = True
    return True


@_par
def eval_inc_par(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, hot, rows, last,
                 complete, dep_lo, dep_hi, track_joint, seg_ok):
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_inc(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget,
                                     hot, rows, last, complete, dep_lo, dep_hi, track_joint)


@_exact
def eval_inc_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, hot, rows, last,
                 complete, dep_lo, dep_hi, track_joint, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_inc(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget,
                                     hot, rows, last, complete, dep_lo, dep_hi, track_joint)


@_exact
def _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit, budget,
                 seg_pass, hot):
    """A trial changing one joint's track in segment g: the joints of ``sub`` (that joint and its
    descendants, parent-first) get world matrices in Wt from the committed W of the first one's
    parent and are checked; every other joint keeps its committed pass flag P (all true when
    ``seg_pass[g]``: then not read). It stops at the first failure, trying first the frame where
    this track's trial failed last in g (``hot[g]``, from the segment's first frame), and
    remembers the new one."""
    f0, f1 = first_frame[g], first_frame[g + 1]
    others = not seg_pass[g]
    h = min(f0 + hot[g], f1 - 1)
    for n in range(f0 - 1, f1):
        f = h if n < f0 else n
        if n == h:
            continue
        if others:
            for j in range(parents.shape[0]):
                if not insub[j] and not P[f, j]:
                    return False
        for m in range(sub.shape[0]):
            j = sub[m]
            p = parents[j]
            if p >= 0 and insub[p]:
                _world(Tk, Rk, Sk, i0[f], i1[f], alpha[f], j, p, Wt, f, Wt)
            else:
                _world(Tk, Rk, Sk, i0[f], i1[f], alpha[f], j, p, W, f, Wt)
            if not _passes(wr, Wt, f, j, d, unit, budget):
                hot[g] = f - f0
                return False
    return True


@_exact
def commit_subtree_one(todo, passed, key_same, key_new, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, wr, Wt,
                       W, P, d, unit, budget, seg_pass):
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
                    for r in range(4):
                        for c in range(4):
                            W[f, j, r, c] = Wt[f, j, r, c]
                    P[f, j] = True
            elif key_new[i0[f]] or key_new[i1[f]]:
                for n in range(sub.shape[0]):
                    j = sub[n]
                    _world(Tk, Rk, Sk, i0[f], i1[f], alpha[f], j, parents[j], W, f, W)
                    P[f, j] = _passes(wr, W, f, j, d, unit, budget)
        ok = True
        for f in range(first_frame[g], first_frame[g + 1]):
            for j in range(parents.shape[0]):
                ok = ok and P[f, j]
        seg_pass[g] = ok


@_exact
def eval_all_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full, hot, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_all(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, wr, W, P, d, unit, budget, full,
                                     hot)


@_par
def eval_subtree_par(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit,
                     budget, seg_pass, hot, seg_ok):
    for g in nb.prange(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P,
                                     d, unit, budget, seg_pass, hot)


@_exact
def eval_subtree_one(todo, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P, d, unit,
                     budget, seg_pass, hot, seg_ok):
    for g in range(todo.shape[0]):
        if todo[g]:
            seg_ok[g] = _segment_sub(g, first_frame, i0, i1, alpha, Tk, Rk, Sk, parents, sub, insub, wr, W, Wt, P,
                                     d, unit, budget, seg_pass, hot)


@njit(nogil=True, boundscheck=False)
def max_reach(pos, parents, shell, reach):
    """reach[k] = max(reach[k], max over frames and over the joints j at or below k of |pos[f, j] -
    pos[f, k]| + shell), pos (F, J, 3) float64 (the encoder's lever arms; not fastmath: the same
    rounding as NumPy's norm, x² + y² + z² in order, then the square root)."""
    F, J = pos.shape[0], pos.shape[1]
    for j in range(J):
        k = j
        while k >= 0:
            m = 0.0
            for f in range(F):
                x = pos[f, j, 0] - pos[f, k, 0]
                y = pos[f, j, 1] - pos[f, k, 1]
                z = pos[f, j, 2] - pos[f, k, 2]
                m = max(m, math.sqrt(x * x + y * y + z * z))
            reach[k] = max(reach[k], m + shell)
            k = parents[k]


PARALLEL_WORK = 8192     # joint-frames (or track-keys) of a call below which one thread is faster


def _pick(par, one, work):
    from ..threads import get_threads
    return par if work >= PARALLEL_WORK and get_threads() > 1 else one


class Evaluator:
    """Pass / fail per segment of a plan's encodings, as the real path would measure them.

    ``plan`` is a ``codec._Plan``; ``times`` the frame times the error is measured at, ``raw_world``
    (F, J, 4, 4) float64 the raw world matrices there, ``seg_of_frame`` (F,) the segment each frame
    counts for (frames of a segment contiguous)."""

    def __init__(self, plan, skeleton, times, kt, fps, every_frame, raw_world, seg_of_frame, settings):
        self.plan = plan
        self.parents = np.ascontiguousarray(skeleton.parents, np.int64)
        J = len(self.parents)
        self.seg_starts = np.asarray(plan.data["seg_starts"], np.int64)
        G = self.G = len(self.seg_starts) - 1
        K = self.seg_starts[-1]
        F = len(times)
        self.i0 = np.empty(F, np.int64)
        self.i1 = np.empty(F, np.int64)
        self.alpha = np.empty(F, np.float32)
        frame_coords(np.ascontiguousarray(times, np.float64), np.ascontiguousarray(kt, np.float64), float(fps),
                     bool(every_frame), self.i0, self.i1, self.alpha)
        self.first_frame = np.searchsorted(seg_of_frame, np.arange(G + 1)).astype(np.int64)
        self.frames_per_segment = max(1, F // max(G, 1))
        # the segments whose keys each segment's frames read (itself and at most its neighbours)
        key_seg = np.searchsorted(self.seg_starts, np.arange(K), side="right") - 1
        lo = np.full(G, G, np.int64)
        hi = np.full(G, -1, np.int64)
        for arr in (self.i0, self.i1):
            s = key_seg[arr]
            np.minimum.at(lo, seg_of_frame, s)
            np.maximum.at(hi, seg_of_frame, s)
        self.dep_lo, self.dep_hi = lo, hi                  # segment g reads segments dep_lo[g]..dep_hi[g]
        self.wr = np.ascontiguousarray(raw_world, np.float64)
        self.d = float(settings.shell_cm / settings.unit_cm)
        self.unit = float(settings.unit_cm)
        self.budget = float(settings.max_error_cm)
        # keys: the fixed tracks once, the animated ones per trial
        data = plan.data
        self.keys = {}
        self.kinds = {}
        ident = {"t": (0, 0, 0), "r": (0, 0, 0, 1), "s": (1, 1, 1)}
        for kind in ("t", "r", "s"):
            state = np.asarray(data[f"{kind}_const_mask"])
            C = 4 if kind == "r" else 3
            arr = np.zeros((K, J, C), np.float32)
            arr[:, state == 1] = np.asarray(data[f"{kind}_const"], np.float32)
            arr[:, state == 2] = np.asarray(ident[kind], np.float32)
            self.keys[kind] = arr
            anim = np.nonzero(state == 0)[0].astype(np.int64)
            if len(anim):
                tr = plan.tracks[kind]
                self.kinds[kind] = (np.ascontiguousarray(tr["X"], np.float64), np.ascontiguousarray(tr["lo3"], np.float64),
                                    np.ascontiguousarray(tr["es3"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_clip_min"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_clip_ext"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_seg_range"], np.uint8),
                                    np.ascontiguousarray(tr["L"], np.int64), anim)
        self.trial_keys = {k: v.copy() for k, v in self.keys.items()}     # committed + one track's trial
        self.scratch_keys = {k: v.copy() for k, v in self.keys.items()}   # the bisection's trials
        self.scratch_have = {k: np.full((G, len(v[-1])), -1, np.int64) for k, v in self.kinds.items()}
        self.W = np.zeros((F, J, 4, 4), np.float32)
        self.Wt = np.zeros((F, J, 4, 4), np.float32)
        self.P = np.zeros((F, J), np.bool_)
        self.Pt = np.zeros((F, J), np.bool_)
        self.hot = np.zeros(G, np.int64)       # per segment, the frame (from its first) where it failed last
        self.hot_track = {}                    # the same per (kind, track) for the single-track trials
        # the bisection's scratch Wt / Pt: per segment, the widths its frames were computed at
        self.track_joint = np.concatenate([v[-1] for v in self.kinds.values()] + [np.zeros(0, np.int64)])
        D = int((self.dep_hi - self.dep_lo).max(initial=0)) + 1
        self.last = np.full((G, D, len(self.track_joint)), -1, np.int64)
        self.complete = np.zeros(G, np.bool_)
        self.seg_pass = np.zeros(G, np.bool_)
        self.widths = None
        self._memo = {}
        children = [[] for _ in range(J)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        self.subtree = []
        for j in range(J):
            m = np.zeros(J, np.bool_)
            stack = [j]
            while stack:
                k = stack.pop()
                m[k] = True
                stack.extend(children[k])
            self.subtree.append((np.nonzero(m)[0].astype(np.int64), m))

    def _reads(self, changed):
        """Segments whose frames read a segment in ``changed`` (G,) bool."""
        c = np.concatenate([[0], np.cumsum(changed)])
        return c[self.dep_hi + 1] - c[self.dep_lo] > 0

    def _work(self, todo, per):
        """Joint-frames of a call over the segments ``todo`` with ``per`` joints each."""
        return int(todo.sum()) * self.frames_per_segment * per

    def _decode_all(self, keys, widths, todo, have=None):
        for kind, (X, lo3, es3, cmin, cext, srange, L, anim) in self.kinds.items():
            run = _pick(decode_segments_par, decode_segments_one, self._work(todo, len(anim)))
            h = np.full((self.G, len(anim)), -1, np.int64) if have is None else have[kind]
            run(todo, self.seg_starts, X, lo3, es3, cmin, cext, srange, L, widths[kind], anim, keys[kind], h)

    def _args(self):
        return self.first_frame, self.i0, self.i1, self.alpha

    def trial(self, widths, only=None):
        """Pass per segment (G,) bool at bit widths {kind: (G, Ja)}; segments already evaluated at the
        same widths (theirs and their neighbours') are answered from a memo. ``only`` (G,) bool:
        evaluate just those segments (the others answer False; a later call at the same widths
        takes their answers from the memo)."""
        G = self.G
        rows = np.ascontiguousarray(np.concatenate([np.asarray(widths[k], np.int64).reshape(G, -1) for k in self.kinds]
                                                   + [np.zeros((G, 0), np.int64)], 1))
        # memo key of segment g: its index and the widths of the segments it reads (-1 past them)
        D, NT = self.last.shape[1], rows.shape[1]
        win = np.full((G, 1 + D * NT), -1, np.int32)
        win[:, 0] = np.arange(G)
        for o in range(D):
            s = np.minimum(self.dep_lo + o, G - 1)
            win[:, 1 + o * NT:1 + (o + 1) * NT] = np.where((self.dep_lo + o <= self.dep_hi)[:, None], rows[s], -1)
        raw = win.tobytes()
        n = win.shape[1] * 4
        memo_keys = [raw[g * n:(g + 1) * n] for g in range(G)]
        ok = np.zeros(G, np.bool_)
        todo = np.zeros(G, np.bool_)
        for g, key in enumerate(memo_keys):
            r = self._memo.get(key)
            if r is None:
                todo[g] = True
            else:
                ok[g] = r
        if only is not None:
            todo &= only
        if todo.any():
            need = np.zeros(G, np.bool_)
            for g in np.nonzero(todo)[0]:
                need[self.dep_lo[g]:self.dep_hi[g] + 1] = True
            keys = self.scratch_keys
            self._decode_all(keys, widths, need, self.scratch_have)
            res = np.zeros(G, np.bool_)
            run = _pick(eval_inc_par, eval_inc_one, self._work(todo, len(self.parents)))
            run(todo, *self._args(), keys["t"], keys["r"], keys["s"], self.parents, self.wr, self.Wt,
                self.Pt, self.d, self.unit, self.budget, self.hot, rows, self.last, self.complete, self.dep_lo,
                self.dep_hi, self.track_joint, res)
            for g in np.nonzero(todo)[0]:
                self._memo[memo_keys[g]] = bool(res[g])
                ok[g] = res[g]
        return ok

    def set_state(self, widths):
        """Commit an encoding: keys, world matrices and pass flags of every frame; returns seg pass."""
        self.widths = {k: np.array(v, np.int64) for k, v in widths.items()}
        allg = np.ones(self.G, np.bool_)
        self._decode_all(self.keys, self.widths, allg)
        for k in self.keys:
            self.trial_keys[k][...] = self.keys[k]
        eval_all_one(allg, *self._args(), self.keys["t"], self.keys["r"], self.keys["s"], self.parents, self.wr,
                     self.W, self.P, self.d, self.unit, self.budget, True, self.hot, self.seg_pass)
        return self.seg_pass.copy()

    def trial_track(self, kind, a, col):
        """Pass per segment with animated track a of ``kind`` at widths ``col`` (G,), every other
        track as committed. Leaves the trial's keys ready for :meth:`commit_track`."""
        X, lo3, es3, cmin, cext, srange, L, anim = self.kinds[kind]
        j = int(anim[a])
        col = np.asarray(col, np.int64)
        changed = col != self.widths[kind][:, a]
        ok = self.seg_pass.copy()
        if not changed.any():
            return ok, changed
        keys = self.trial_keys
        decode_track_one(changed, self.seg_starts, X, lo3, es3, cmin, cext, srange, L, col, a, keys[kind], j)
        todo = self._reads(changed)
        sub, insub = self.subtree[j]
        res = np.zeros(self.G, np.bool_)
        run = _pick(eval_subtree_par, eval_subtree_one, self._work(todo, len(sub)))
        hot = self.hot_track.setdefault((kind, a), np.zeros(self.G, np.int64))
        run(todo, *self._args(), keys["t"], keys["r"], keys["s"], self.parents, sub, insub, self.wr, self.W,
            self.Wt, self.P, self.d, self.unit, self.budget, self.seg_pass, hot, res)
        ok[todo] = res[todo]
        self._trial = (todo, res)
        return ok, changed

    def commit_track(self, kind, a, col, accept, changed):
        """Keep the trial's widths of track a in the segments ``accept`` (G,) bool; the rest go back."""
        X, lo3, es3, cmin, cext, srange, L, anim = self.kinds[kind]
        j = int(anim[a])
        take = accept & changed
        if changed.any():
            rows = np.repeat(take, np.diff(self.seg_starts))          # keys of the accepted segments
            back = np.repeat(changed & ~take, np.diff(self.seg_starts))
            self.keys[kind][rows, j] = self.trial_keys[kind][rows, j]
            self.trial_keys[kind][back, j] = self.keys[kind][back, j]
        if take.any():
            self.widths[kind][take, a] = np.asarray(col, np.int64)[take]
            todo = self._reads(take)
            sub, _ = self.subtree[j]
            # segments that passed the trial reading only keys as now committed (none of a segment
            # whose change was refused) take the trial's matrices; the others are recomputed
            tried, res = self._trial
            key_same = ~back
            commit_subtree_one(todo, tried & res, key_same, rows, *self._args(), self.keys["t"], self.keys["r"],
                               self.keys["s"], self.parents, sub, self.wr, self.Wt, self.W, self.P, self.d,
                               self.unit, self.budget, self.seg_pass)
