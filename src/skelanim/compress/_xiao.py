"""Xiao et al.'s dropped-keyframe selection as one Numba kernel (``codec.xiao_keys``).

The scan is sequential (each kept key is the next reference), so it runs in one thread; each
candidate interpolates the in-between frames (lerp T/S, slerp R as ``skelanim.math.slerp`` computes
it, in float32), runs forward kinematics for them and compares every bone direction with the raw
one, in float64 as the NumPy reference (``codec.xiao_keys_reference``) does.
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ._trial_kernels import compose, lerp3

_exact = njit(nogil=True, boundscheck=False)
SMALL_ANGLE_DOT = np.float32(0.9995)     # skelanim.math.quat._SMALL_ANGLE_DOT
F32_ONE = np.float32(1.0)


@_exact
def _slerp_np(ax, ay, az, aw, bx, by, bz, bw, t):
    """``skelanim.math.slerp`` for float32 inputs (exact slerp, normalized lerp at small angles)."""
    d = ax * bx + ay * by + az * bz + aw * bw
    if d < 0:
        bx, by, bz, bw, d = -bx, -by, -bz, -bw, -d
    if d > SMALL_ANGLE_DOT:
        wa, wb = F32_ONE - t, t
    else:
        theta = np.float32(math.acos(min(d, F32_ONE)))
        s = np.float32(math.sin(theta))
        wa = np.float32(math.sin((F32_ONE - t) * theta)) / s
        wb = np.float32(math.sin(t * theta)) / s
    x, y, z, w = wa * ax + wb * bx, wa * ay + wb * by, wa * az + wb * bz, wa * aw + wb * bw
    n = np.float32(math.sqrt(x * x + y * y + z * z + w * w))
    n = max(n, np.float32(1e-12))
    return x / n, y / n, z / n, w / n


@_exact
def _interval_ok(T, R, S, parents, bone, real, rn, kt, r, c, cos_thr, W):
    """Every frame strictly between r and c, interpolated from them, keeps every bone within the
    threshold of its raw direction (each bone checked as soon as its joint is placed)."""
    J = parents.shape[0]
    for k in range(r + 1, c):
        a = np.float32((kt[k] - kt[r]) / (kt[c] - kt[r]))
        for j in range(J):
            tx, ty, tz = lerp3(T, r, c, j, a)
            sx, sy, sz = lerp3(S, r, c, j, a)
            x, y, z, w = _slerp_np(R[r, j, 0], R[r, j, 1], R[r, j, 2], R[r, j, 3],
                                   R[c, j, 0], R[c, j, 1], R[c, j, 2], R[c, j, 3], a)
            p = parents[j]
            compose(x, y, z, w, tx, ty, tz, sx, sy, sz, j, p, W, 0, W)
            if p < 0:
                continue
            i = bone[j]
            b0 = np.float64(W[0, j, 0, 3]) - np.float64(W[0, p, 0, 3])
            b1 = np.float64(W[0, j, 1, 3]) - np.float64(W[0, p, 1, 3])
            b2 = np.float64(W[0, j, 2, 3]) - np.float64(W[0, p, 2, 3])
            bn = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
            if bn > 1e-9 and rn[k, i] > 1e-9:
                cos = (b0 * real[k, i, 0] + b1 * real[k, i, 1] + b2 * real[k, i, 2]) / (bn * rn[k, i])
                if not cos >= cos_thr:
                    return False
    return True


@_exact
def xiao_scan(T, R, S, parents, real, rn, kt, forced, cos_thr):
    """Kept frame indices (see ``codec.xiao_keys``): T, S (F, J, 3), R (F, J, 4) float32; real (F, B, 3)
    and rn (F, B) the raw bone vectors (B = joints with a parent) and their lengths; kt (F,) times;
    forced (F,) the keys of steps."""
    F = T.shape[0]
    J = parents.shape[0]
    W = np.empty((1, J, 3, 4), np.float32)      # compose's three-row matrices
    bone = np.zeros(J, np.int64)          # joint -> its row in real / rn (joints with a parent, in order)
    n = 0
    for j in range(J):
        if parents[j] >= 0:
            bone[j] = n
            n += 1
    keys = np.empty(F, np.int64)
    n = 1
    keys[0] = 0
    r, c = 0, 2
    while c < F:
        if forced[c - 1] or not _interval_ok(T, R, S, parents, bone, real, rn, kt, r, c, cos_thr, W):
            r = c - 1
            keys[n] = r
            n += 1
            c = r + 2
        else:
            c += 1
    if keys[n - 1] != F - 1:
        keys[n] = F - 1
        n += 1
    return keys[:n].copy()
