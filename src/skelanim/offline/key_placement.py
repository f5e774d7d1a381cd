"""Keys that follow a curve within a tolerance: greedy placement on a grid of evaluations, then a
check of every interval (the FBX importer against ufbx's evaluation, :mod:`._fbx_resample`; the
glTF importer's CUBICSPLINE clips against the spec's evaluation, :mod:`.gltf_curves`).

An *evaluator* ``ev`` gives, for times (n,), the local rows ``(T (n, J, 3), R (n, J, 4), S (n, J, 3),
W (n, M))`` (``ev(times)``), their world matrices (``ev.world(T, R, S)``) and the deviation between
two evaluations per sample in units of the tolerance's scale (``ev.error(a, b)``, ``ev.compare(wa,
ma, wb, mb)`` from world matrices and weights). The runtime reconstructs between keys with lerp T,
S, W and slerp R (:func:`interpolate`); :func:`place_keys` puts keys as far apart as that stays
within the tolerance, :func:`refine` checks every interval and places keys again where it misses.
"""
from __future__ import annotations

import numpy as np

MIN_SPAN = 1e-5          # seconds: intervals are not split below this
MAX_ROUNDS = 40


def length_scale(skeleton, mesh_positions=()):
    """The length tolerances are relative to: the skeleton's size (the diagonal of its bind-pose
    joints' bounding box, ``Skeleton.height``), or, for a skeleton whose joints all sit at one point
    (one animated node), the diagonal of its meshes' bounding box (1 when there is none)."""
    p = skeleton.bind_world()[:, :3, 3].astype(np.float64)
    d = float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0
    if d > 0:
        return d
    pts = [np.asarray(m, np.float64) for m in mesh_positions if len(m)]
    if pts:
        q = np.concatenate(pts)
        d = float(np.linalg.norm(q.max(0) - q.min(0)))
    return d if d > 0 else 1.0


def interpolate(a, b, u):
    """What the runtime reconstructs between two samples: lerp T, S, weights; slerp R (short way)."""
    (Ta, Ra, Sa, Wa), (Tb, Rb, Sb, Wb) = a, b
    u3 = u[:, None, None]
    d = (Ra * Rb).sum(-1, keepdims=True)
    Rb = np.where(d < 0, -Rb, Rb)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    sn = np.sin(th)
    small = sn < 1e-9
    wa = np.where(small, 1 - u3, np.sin((1 - u3) * th) / np.where(small, 1, sn))
    wb = np.where(small, u3, np.sin(u3 * th) / np.where(small, 1, sn))
    R = wa * Ra + wb * Rb
    R /= np.linalg.norm(R, axis=-1, keepdims=True)
    return (Ta + (Tb - Ta) * u3, R, Sa + (Sb - Sa) * u3, Wa + (Wb - Wa) * u[:, None])


def take(x, idx):
    return tuple(a[idx] for a in x)


def cat(parts):
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))


GRID = 8            # grid points per key interval a span is expected to need (place_keys)
SAFETY = 0.9        # place_keys aims at this fraction of the tolerance; refine checks all of it
MAX_GRID = 4096     # grid points per span at most


def probe(ev, t, v, seg):
    """The deviation of lerp / slerp from ufbx at 1/4, 1/2 and 3/4 of the intervals ``seg``: (S,)."""
    us = np.array([0.25, 0.5, 0.75])
    ta, tb = t[seg], t[seg + 1]
    rep = np.repeat(seg, len(us))
    lin = interpolate(take(v, rep), take(v, rep + 1), np.tile(us, len(seg)))
    tt = (ta[:, None] + (tb - ta)[:, None] * us).ravel()
    return ev.error(lin, ev(tt)).reshape(-1, len(us)).max(1)


def place_keys(ev, t, v, tol, seg=None, err=None):
    """Keys between the given ones (``t`` (n,), ``v`` the (T, R, S, W) rows at them), placed greedily
    in the intervals ``seg`` (default: every one of more than MIN_SPAN): on a grid of ufbx samples
    (about GRID points per key interval its deviation ``err`` at 1/4, 1/2, 3/4 suggests, sqrt(err /
    tol) of them), each new key is the farthest grid point from the previous key such that lerp /
    slerp between the two stays within ``tol`` of ufbx at every grid point between them (an
    exponential then a binary search, all intervals in lock-step). Returns the merged (times, rows)."""
    if seg is None:
        seg = np.nonzero(np.diff(t) > MIN_SPAN)[0]
    if not len(seg):
        return t, v
    a, span = t[seg], t[seg + 1] - t[seg]
    need = np.sqrt((probe(ev, t, v, seg) if err is None else err) / tol)
    # a multiple of 4, so the grid holds the 1/4, 1/2, 3/4 points refine checks (an interval that
    # fails there always gets a key)
    M = 4 * np.clip(np.ceil(GRID * need / 4), 1, MAX_GRID // 4).astype(np.int64)
    M = np.maximum(np.minimum(M, (span / MIN_SPAN).astype(np.int64)), 1)
    base = np.r_[0, np.cumsum(M + 1)[:-1]]          # span s: grid points base[s] .. base[s] + M[s]
    N = int(base[-1] + M[-1] + 1)
    sid = np.repeat(np.arange(len(seg)), M + 1)
    g = np.arange(N) - base[sid]
    inner = (g > 0) & (g < M[sid])
    gt = a[sid] + span[sid] * g / M[sid]
    G = tuple(np.empty((N,) + x.shape[1:]) for x in v)
    vals = ev(gt[inner])
    for dst, x, y in zip(G, v, vals):
        dst[inner] = y
        dst[base] = x[seg]                           # the span's ends: its keys (limits at steps)
        dst[base + M] = x[seg + 1]
    GW = ev.world(*G[:3])
    S = len(seg)
    i = np.zeros(S, np.int64)                         # the last key placed (grid index)
    lo = np.ones(S, np.int64)                         # the farthest grid point known to pass
    hi = np.full(S, -1, np.int64)                     # the nearest known to fail (-1: none yet)
    r = np.full(S, 2, np.int64)                       # the exponential search's next reach
    keys = []
    active = lo < M
    while active.any():
        s = np.nonzero(active)[0]
        j = np.where(hi[s] < 0, np.minimum(i[s] + r[s], M[s]), (lo[s] + hi[s]) // 2)
        cnt = j - i[s] - 1                            # grid points strictly between i and j (>= 1)
        own = np.repeat(np.arange(len(s)), cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + 1
        u = k / (j - i[s])[own]
        ia, ib, ik = base[s][own] + i[s][own], base[s][own] + j[own], base[s][own] + i[s][own] + k
        lv = interpolate(take(G, ia), take(G, ib), u)
        e = ev.compare(ev.world(*lv[:3]), lv[3], GW[ik], G[3][ik])
        ok = np.maximum.reduceat(e, np.cumsum(cnt) - cnt) <= tol
        exp = hi[s] < 0
        lo[s[ok]] = j[ok]
        hi[s[~ok]] = j[~ok]
        r[s[exp & ok]] *= 2
        # a span whose end passes from its last key is done; a bracket of one step places a key
        done = exp & ok & (j == M[s])
        put = (hi[s] >= 0) & (hi[s] - lo[s] <= 1) & ~done
        p = s[put]
        keys.append(np.stack([p, lo[p]], 1))
        i[p] = lo[p]
        lo[p] = i[p] + 1
        hi[p] = -1
        r[p] = 2
        active[s[done]] = False
        active[p[lo[p] >= M[p]]] = False
    keys = np.concatenate(keys) if keys else np.zeros((0, 2), np.int64)
    if not len(keys):
        return t, v
    keys = keys[np.lexsort((keys[:, 1], keys[:, 0]))]
    idx = base[keys[:, 0]] + keys[:, 1]
    where = seg[keys[:, 0]] + 1
    return np.insert(t, where, gt[idx]), tuple(np.insert(x, where, y[idx], axis=0) for x, y in zip(v, G))


def refine(ev, t, v, tol):
    """Check every interval of more than MIN_SPAN against ufbx at 1/4, 1/2 and 3/4; keys are placed
    again (:func:`place_keys`, its grid as fine as the interval's deviation asks) in each one that
    deviates by more than ``tol``, and its pieces are checked again. Returns (times, rows, the largest
    deviation at the check points that passed, or of an interval too short to split)."""
    seg = np.nonzero(np.diff(t) > MIN_SPAN)[0]
    worst = 0.0
    for rnd in range(MAX_ROUNDS):
        if not len(seg):
            break
        err = probe(ev, t, v, seg)
        bad = err > tol
        worst = max(worst, float(err[~bad].max(initial=0)))
        short = bad & (t[seg + 1] - t[seg] < 4 * MIN_SPAN)
        if short.any():                        # too short to split: keep (and report) its deviation
            worst = max(worst, float(err[short].max()))
        bad &= ~short
        if not bad.any():
            break
        lo, hi = t[seg[bad]], t[seg[bad] + 1]
        if rnd == MAX_ROUNDS - 1:                # out of rounds: report what still misses
            worst = max(worst, float(err[bad].max()))
            break
        t, v = place_keys(ev, t, v, SAFETY * tol, seg[bad], err[bad])
        # the pieces of the intervals that failed are checked again
        k = np.arange(len(t) - 1)
        inside = np.searchsorted(lo, t[:-1], side="right") - 1
        ok = inside >= 0
        ok[ok] = (t[1:][ok] <= hi[inside[ok]]) & (t[:-1][ok] >= lo[inside[ok]])
        seg = k[ok & (np.diff(t) > MIN_SPAN)]
    return t, v, worst
