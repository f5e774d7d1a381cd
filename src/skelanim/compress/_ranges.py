"""The encoder plan's per-track tables in Numba: which tracks are constant, the stored components of
the rotation keys, and the clip and segment ranges of the animated tracks.

Each kernel replaces a few NumPy passes over (keys, tracks, components) with one, with the same
arithmetic in the same precision (no fastmath: minima, maxima, one subtraction and one division per
value, rounded as NumPy rounds them), so the plans and the encodings are bit for bit those of the
NumPy expressions quoted in each docstring (``tests/test_compress_plan.py`` checks them).
"""
from __future__ import annotations

import numpy as np

from .._jit import njit

_k = njit(nogil=True, boundscheck=False)

OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.int64)


@_k
def constant_within(v, eps, out):
    """out[j] = ``np.all(np.abs(v - v[:1]) <= eps, axis=(0, 2))[j]`` of v (F, J, C) as float64 (a
    float32 v is widened value by value, exactly)."""
    F, J, C = v.shape
    for j in range(J):
        ok = True
        for f in range(F):
            for c in range(C):
                if not abs(np.float64(v[f, j, c]) - np.float64(v[0, j, c])) <= eps:
                    ok = False
                    break
            if not ok:
                break
        out[j] = ok


@_k
def rotation_constant(R, thr, out):
    """out[j] = ``np.all(np.abs(np.sum(Q * Q[:1], -1)) >= thr, axis=0)[j]`` with Q = R as float64,
    R (F, J, 4) (float32 widened value by value; the dot summed in order, as NumPy sums 4 values):
    whether a rotation track stays within a threshold of its first key, q and -q alike."""
    F, J = R.shape[0], R.shape[1]
    for j in range(J):
        ok = True
        for f in range(F):
            d = 0.0
            for c in range(4):
                d += np.float64(R[f, j, c]) * np.float64(R[0, j, c])
            if not abs(d) >= thr:
                ok = False
                break
        out[j] = ok


@_k
def rotation_values(Rk, L, anim, X, kL):
    """The stored components of the animated rotation tracks, each key's sign flipped so that its
    rebuilt component L is >= 0 (``Rk * np.where(s == 0, 1, s)``, s its sign): X (K, na, 3) the
    other three components (``OTHERS[L]``), kL (K, na) the rebuilt one; Rk (K, J, 4), L (K, J),
    anim (na,) the tracks' joints."""
    K = Rk.shape[0]
    for k in range(K):
        for a in range(anim.shape[0]):
            j = anim[a]
            m = L[k, j]
            v = Rk[k, j, m]
            x0, x1, x2 = Rk[k, j, OTHERS[m, 0]], Rk[k, j, OTHERS[m, 1]], Rk[k, j, OTHERS[m, 2]]
            if v < 0:
                v, x0, x1, x2 = -v, -x0, -x1, -x2
            X[k, a, 0] = x0
            X[k, a, 1] = x1
            X[k, a, 2] = x2
            kL[k, a] = v


@_k
def clip_range(X, lo, hi):
    """lo, hi (na, C) float64 = ``X.min(0)``, ``X.max(0)`` of X (K, na, C), K >= 1 (finite values)."""
    K, na, C = X.shape
    for a in range(na):
        for c in range(C):
            lo[a, c] = X[0, a, c]
            hi[a, c] = X[0, a, c]
    for k in range(1, K):
        for a in range(na):
            for c in range(C):
                x = X[k, a, c]
                if not lo[a, c] < x:        # a tie takes the later value, as NumPy's reduction
                    lo[a, c] = x            # (so the sign of a zero minimum is NumPy's)
                if not hi[a, c] > x:
                    hi[a, c] = x


@_k
def segment_range(X, cmin, safe, seg_starts, smin, smax):
    """smin, smax (G, na, C) = ``np.minimum.reduceat(u, seg_starts[:-1], axis=0)`` and the maximum, of
    u = (X - cmin) / safe (float64), X (K, na, C), segment g = keys seg_starts[g]..seg_starts[g+1]-1.
    A key's na·C values are one contiguous row (the loop over them vectorizes: the same IEEE
    subtraction and division per value, and a select for the minimum and maximum)."""
    K, na, C = X.shape
    n = na * C
    x = X.reshape(K, n)
    lo = cmin.reshape(n)
    sf = safe.reshape(n)
    mn = smin.reshape(smin.shape[0], n)
    mx = smax.reshape(smax.shape[0], n)
    for g in range(seg_starts.shape[0] - 1):
        k0 = seg_starts[g]
        for i in range(n):
            u = (x[k0, i] - lo[i]) / sf[i]
            mn[g, i] = u
            mx[g, i] = u
        for k in range(k0 + 1, seg_starts[g + 1]):
            for i in range(n):
                u = (x[k, i] - lo[i]) / sf[i]
                a = mn[g, i]
                b = mx[g, i]
                mn[g, i] = a if a < u else u        # a tie takes the later value, as NumPy's reduction
                mx[g, i] = b if b > u else u


@_k
def segment_min(x, seg_starts, out):
    """out (G, na) = ``np.minimum.reduceat(x, seg_starts[:-1], axis=0)``, x (K, na)."""
    for g in range(seg_starts.shape[0] - 1):
        k0 = seg_starts[g]
        for a in range(x.shape[1]):
            out[g, a] = x[k0, a]
        for k in range(k0 + 1, seg_starts[g + 1]):
            for a in range(x.shape[1]):
                if not out[g, a] < x[k, a]:
                    out[g, a] = x[k, a]


@njit(nogil=True, boundscheck=False, fastmath=False, refcounts=False)
def stream_values(X, lo3, ext3, seg_starts, bits, q, w):
    """The quantized values of one track kind in stream order (``clip.block_layout``: segment,
    track, the segment's keys, components) into q (n,) int64 and their widths into w (n,) int64:
    with b = bits[g, a], levels = 2^b - 1 and e = ext3[g, a, c] (1 where 0),
    ``clip(round((X[k, a, c] - lo3[g, a, c]) / e * levels), 0, levels)``, 0 where b = 0
    (NumPy's ``np.where(widths > 0, np.round((val - lo) / ext_safe * levels), 0)``, round half to
    even, in float64)."""
    n = 0
    for g in range(seg_starts.shape[0] - 1):
        for a in range(X.shape[1]):
            b = bits[g, a]
            levels = (1 << b) - 1
            for k in range(seg_starts[g], seg_starts[g + 1]):
                for c in range(3):
                    v = 0
                    if b > 0:
                        e = ext3[g, a, c]
                        if not e > 0:
                            e = 1.0
                        x = np.rint((np.float64(X[k, a, c]) - lo3[g, a, c]) / e * levels)
                        v = np.int64(min(max(x, 0.0), float(levels)))
                    q[n] = v
                    w[n] = b
                    n += 1
