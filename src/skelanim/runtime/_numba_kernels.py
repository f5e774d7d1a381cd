"""Numba kernels for the hot paths: one pass per character, no temporaries, single thread.

Slerp uses Eberly's polynomial form ("A Fast and Accurate Algorithm for Computing SLERP", 2011):
the weights sin((1-t)θ)/sinθ and sin(tθ)/sinθ as a polynomial in cos θ, no trigonometry. For
neighbouring keys (cos θ > 0.999) the five highest terms are below float32 precision and skipped.
Tests compare every kernel with the NumPy reference (exact trigonometric slerp).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit

_jit = njit(fastmath=True, nogil=True, boundscheck=False)        # skelanim._jit: cached in the user cache folder
_inline = njit(fastmath=True, nogil=True, boundscheck=False, inline="always")

_MU = 1.85298109240830
_U = [np.float32(1.0 / (i * (2.0 * i + 1.0))) for i in range(1, 8)] + [np.float32(_MU / (8.0 * 17.0))]
_V = [np.float32(i / (2.0 * i + 1.0)) for i in range(1, 8)] + [np.float32(_MU * 8.0 / 17.0)]
u0, u1, u2, u3, u4, u5, u6, u7 = _U
v0, v1, v2, v3, v4, v5, v6, v7 = _V
ONE = np.float32(1.0)
NEAR = np.float32(-1e-3)


@_inline
def _w(t, xm1):
    tt = t * t
    acc = ONE
    if xm1 < NEAR:
        acc = ONE + (u7 * tt - v7) * xm1 * acc
        acc = ONE + (u6 * tt - v6) * xm1 * acc
        acc = ONE + (u5 * tt - v5) * xm1 * acc
        acc = ONE + (u4 * tt - v4) * xm1 * acc
        acc = ONE + (u3 * tt - v3) * xm1 * acc
    acc = ONE + (u2 * tt - v2) * xm1 * acc
    acc = ONE + (u1 * tt - v1) * xm1 * acc
    acc = ONE + (u0 * tt - v0) * xm1 * acc
    return t * acc


@_inline
def _slerp(ax, ay, az, aw, bx, by, bz, bw, t):
    d = ax * bx + ay * by + az * bz + aw * bw
    if d < 0:
        bx, by, bz, bw, d = -bx, -by, -bz, -bw, -d
    xm1 = min(d, ONE) - ONE
    wb = _w(t, xm1)
    wa = _w(ONE - t, xm1)
    x = wa * ax + wb * bx
    y = wa * ay + wb * by
    z = wa * az + wb * bz
    w = wa * aw + wb * bw
    inv = ONE / math.sqrt(x * x + y * y + z * z + w * w)
    return x * inv, y * inv, z * inv, w * inv


@_jit
def slerp_array(a, b, t, out):
    """(M,4) x (M,4) x (M,) -> (M,4); for tests of the polynomial slerp."""
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _slerp(a[i, 0], a[i, 1], a[i, 2], a[i, 3],
                                                            b[i, 0], b[i, 1], b[i, 2], b[i, 3], t[i])


@_jit
def sample(T, R, S, f0, f1, alpha, oT, oR, oS):
    N = f0.shape[0]
    J = T.shape[1]
    for n in range(N):
        a = alpha[n]
        i0 = f0[n]
        i1 = f1[n]
        for j in range(J):
            for c in range(3):
                t0 = T[i0, j, c]
                oT[n, j, c] = t0 + (T[i1, j, c] - t0) * a
                s0 = S[i0, j, c]
                oS[n, j, c] = s0 + (S[i1, j, c] - s0) * a
            oR[n, j, 0], oR[n, j, 1], oR[n, j, 2], oR[n, j, 3] = _slerp(
                R[i0, j, 0], R[i0, j, 1], R[i0, j, 2], R[i0, j, 3],
                R[i1, j, 0], R[i1, j, 1], R[i1, j, 2], R[i1, j, 3], a)


@_jit
def blend(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    N, J = aT.shape[0], aT.shape[1]
    for n in range(N):
        a = f[n]
        for j in range(J):
            for c in range(3):
                oT[n, j, c] = aT[n, j, c] + (bT[n, j, c] - aT[n, j, c]) * a
                oS[n, j, c] = aS[n, j, c] + (bS[n, j, c] - aS[n, j, c]) * a
            oR[n, j, 0], oR[n, j, 1], oR[n, j, 2], oR[n, j, 3] = _slerp(
                aR[n, j, 0], aR[n, j, 1], aR[n, j, 2], aR[n, j, 3],
                bR[n, j, 0], bR[n, j, 1], bR[n, j, 2], bR[n, j, 3], a)


@_jit
def blend_nlerp(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    """As ``blend`` with normalized lerp for rotations (the shorter arc, then renormalized): no
    polynomial, a little cheaper; the angle error it adds is documented in docs/performance.md."""
    N, J = aT.shape[0], aT.shape[1]
    for n in range(N):
        a = f[n]
        for j in range(J):
            for c in range(3):
                oT[n, j, c] = aT[n, j, c] + (bT[n, j, c] - aT[n, j, c]) * a
                oS[n, j, c] = aS[n, j, c] + (bS[n, j, c] - aS[n, j, c]) * a
            ax, ay, az, aw = aR[n, j, 0], aR[n, j, 1], aR[n, j, 2], aR[n, j, 3]
            bx, by, bz, bw = bR[n, j, 0], bR[n, j, 1], bR[n, j, 2], bR[n, j, 3]
            wb = a
            if ax * bx + ay * by + az * bz + aw * bw < 0:
                wb = -a
            wa = ONE - a
            x = wa * ax + wb * bx
            y = wa * ay + wb * by
            z = wa * az + wb * bz
            w = wa * aw + wb * bw
            inv = ONE / math.sqrt(x * x + y * y + z * z + w * w)
            oR[n, j, 0], oR[n, j, 1], oR[n, j, 2], oR[n, j, 3] = x * inv, y * inv, z * inv, w * inv


@_inline
def _local3x4(T, R, S, n, j):
    """Rows of the local matrix T · R · S of joint j (3x3 part and translation)."""
    x, y, z, w = R[n, j, 0], R[n, j, 1], R[n, j, 2], R[n, j, 3]
    sx, sy, sz = S[n, j, 0], S[n, j, 1], S[n, j, 2]
    return ((ONE - 2 * (y * y + z * z)) * sx, 2 * (x * y - w * z) * sy, 2 * (x * z + w * y) * sz,
            2 * (x * y + w * z) * sx, (ONE - 2 * (x * x + z * z)) * sy, 2 * (y * z - w * x) * sz,
            2 * (x * z - w * y) * sx, 2 * (y * z + w * x) * sy, (ONE - 2 * (x * x + y * y)) * sz,
            T[n, j, 0], T[n, j, 1], T[n, j, 2])


@_inline
def _store(out, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz):
    """out[n, j] = out[n, p] @ local (or the local matrix itself for a root)."""
    if p < 0:
        out[n, j, 0, 0], out[n, j, 0, 1], out[n, j, 0, 2], out[n, j, 0, 3] = m00, m01, m02, tx
        out[n, j, 1, 0], out[n, j, 1, 1], out[n, j, 1, 2], out[n, j, 1, 3] = m10, m11, m12, ty
        out[n, j, 2, 0], out[n, j, 2, 1], out[n, j, 2, 2], out[n, j, 2, 3] = m20, m21, m22, tz
    else:
        for r in range(3):
            a0, a1, a2, a3 = out[n, p, r, 0], out[n, p, r, 1], out[n, p, r, 2], out[n, p, r, 3]
            out[n, j, r, 0] = a0 * m00 + a1 * m10 + a2 * m20
            out[n, j, r, 1] = a0 * m01 + a1 * m11 + a2 * m21
            out[n, j, r, 2] = a0 * m02 + a1 * m12 + a2 * m22
            out[n, j, r, 3] = a0 * tx + a1 * ty + a2 * tz + a3
    out[n, j, 3, 0] = 0
    out[n, j, 3, 1] = 0
    out[n, j, 3, 2] = 0
    out[n, j, 3, 3] = 1


@_jit
def pose_to_world(T, R, S, parents, out):
    N, J = T.shape[0], T.shape[1]
    for n in range(N):
        for j in range(J):
            m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz = _local3x4(T, R, S, n, j)
            _store(out, n, j, parents[j], m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)


@_jit
def pose_to_world_inherit(T, R, S, parents, mode, src, out):
    """As pose_to_world, with ufbx's inheritance modes (Skeleton.inherit_mode): the walk keeps each
    joint's unscaled world U in out[n, j, :3] and its inherited scale s̃ in out[n, j, 3, :3], and a
    second pass turns them into U · diag(s̃). A separate kernel keeps the common path branch-free."""
    N, J = T.shape[0], T.shape[1]
    for n in range(N):
        for j in range(J):
            x, y, z, w = R[n, j, 0], R[n, j, 1], R[n, j, 2], R[n, j, 3]
            m00, m01, m02 = ONE - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
            m10, m11, m12 = 2 * (x * y + w * z), ONE - 2 * (x * x + z * z), 2 * (y * z - w * x)
            m20, m21, m22 = 2 * (x * z - w * y), 2 * (y * z + w * x), ONE - 2 * (x * x + y * y)
            tx, ty, tz = T[n, j, 0], T[n, j, 1], T[n, j, 2]
            sx, sy, sz = S[n, j, 0], S[n, j, 1], S[n, j, 2]
            p = parents[j]
            if p >= 0:
                px, py, pz = out[n, p, 3, 0], out[n, p, 3, 1], out[n, p, 3, 2]
                tx *= px; ty *= py; tz *= pz
                if mode[j] == 0:          # U = U_p · diag(s̃_p) · [R | t]
                    m00 *= px; m01 *= px; m02 *= px
                    m10 *= py; m11 *= py; m12 *= py
                    m20 *= pz; m21 *= pz; m22 *= pz
                else:                      # U = U_p · [R | s̃_p ⊙ t]; s̃ = S ⊙ s̃_src
                    k = src[j]
                    if k >= 0:
                        sx *= out[n, k, 3, 0]; sy *= out[n, k, 3, 1]; sz *= out[n, k, 3, 2]
            _store(out, n, j, p, m00, m01, m02, m10, m11, m12, m20, m21, m22, tx, ty, tz)
            out[n, j, 3, 0] = sx
            out[n, j, 3, 1] = sy
            out[n, j, 3, 2] = sz
        for j in range(J):
            sx, sy, sz = out[n, j, 3, 0], out[n, j, 3, 1], out[n, j, 3, 2]
            for r in range(3):
                out[n, j, r, 0] *= sx
                out[n, j, r, 1] *= sy
                out[n, j, r, 2] *= sz
            out[n, j, 3, 0] = 0
            out[n, j, 3, 1] = 0
            out[n, j, 3, 2] = 0


@_jit
def local_to_world(local, parents, out):
    N, J = local.shape[0], local.shape[1]
    for n in range(N):
        for j in range(J):
            p = parents[j]
            if p < 0:
                for r in range(4):
                    for c in range(4):
                        out[n, j, r, c] = local[n, j, r, c]
            else:
                for r in range(4):
                    for c in range(4):
                        acc = np.float32(0.0)
                        for k in range(4):
                            acc += out[n, p, r, k] * local[n, j, k, c]
                        out[n, j, r, c] = acc


@_jit
def affine_mul(world, inv_bind, out):
    """out[n, j] = world[n, j] @ inv_bind[j] for affine 4x4 matrices (skinning matrices)."""
    N, J = world.shape[0], world.shape[1]
    for n in range(N):
        for j in range(J):
            for r in range(3):
                a0, a1, a2, a3 = world[n, j, r, 0], world[n, j, r, 1], world[n, j, r, 2], world[n, j, r, 3]
                for c in range(4):
                    out[n, j, r, c] = a0 * inv_bind[j, 0, c] + a1 * inv_bind[j, 1, c] + a2 * inv_bind[j, 2, c]
                out[n, j, r, 3] += a3
            out[n, j, 3, 0] = 0
            out[n, j, 3, 1] = 0
            out[n, j, 3, 2] = 0
            out[n, j, 3, 3] = 1


@_inline
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


@_jit
def blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                 oT, oR, oS):
    """Layer stack of N characters (see ``blending.blend_layers``): per joint, override layers in slot
    order (running weighted mean: lerp T/S, slerp R by w / total so far), the rest pose where the
    total is under ``threshold``, then additive layers on top."""
    N, L = rows.shape[0], rows.shape[1]
    J = restT.shape[0]
    for n in range(N):
        for j in range(J):
            tx, ty, tz = restT[j, 0], restT[j, 1], restT[j, 2]
            rx, ry, rz, rw = restR[j, 0], restR[j, 1], restR[j, 2], restR[j, 3]
            sx, sy, sz = restS[j, 0], restS[j, 1], restS[j, 2]
            tot = np.float32(0.0)
            for l in range(L):
                row = rows[n, l]
                if row < 0 or modes[n, l] != 0:
                    continue
                w = weights[n, l] * masks[mask_idx[n, l], j]
                if w <= 0:
                    continue
                if tot == 0:                 # the first layer: a copy
                    tot = w
                    tx, ty, tz = LT[l, row, j, 0], LT[l, row, j, 1], LT[l, row, j, 2]
                    sx, sy, sz = LS[l, row, j, 0], LS[l, row, j, 1], LS[l, row, j, 2]
                    rx, ry, rz, rw = LR[l, row, j, 0], LR[l, row, j, 1], LR[l, row, j, 2], LR[l, row, j, 3]
                    continue
                tot += w
                f = w / tot
                tx += (LT[l, row, j, 0] - tx) * f
                ty += (LT[l, row, j, 1] - ty) * f
                tz += (LT[l, row, j, 2] - tz) * f
                sx += (LS[l, row, j, 0] - sx) * f
                sy += (LS[l, row, j, 1] - sy) * f
                sz += (LS[l, row, j, 2] - sz) * f
                rx, ry, rz, rw = _slerp(rx, ry, rz, rw, LR[l, row, j, 0], LR[l, row, j, 1],
                                        LR[l, row, j, 2], LR[l, row, j, 3], f)
            if tot < threshold:              # ozz: the rest pose fills in up to the threshold
                f = tot / threshold
                tx = restT[j, 0] + (tx - restT[j, 0]) * f
                ty = restT[j, 1] + (ty - restT[j, 1]) * f
                tz = restT[j, 2] + (tz - restT[j, 2]) * f
                sx = restS[j, 0] + (sx - restS[j, 0]) * f
                sy = restS[j, 1] + (sy - restS[j, 1]) * f
                sz = restS[j, 2] + (sz - restS[j, 2]) * f
                rx, ry, rz, rw = _slerp(restR[j, 0], restR[j, 1], restR[j, 2], restR[j, 3], rx, ry, rz, rw, f)
            for l in range(L):
                row = rows[n, l]
                if row < 0 or modes[n, l] != 1:
                    continue
                w = weights[n, l] * masks[mask_idx[n, l], j]
                if w <= 0:
                    continue
                tx += LT[l, row, j, 0] * w
                ty += LT[l, row, j, 1] * w
                tz += LT[l, row, j, 2] * w
                sx *= ONE + (LS[l, row, j, 0] - ONE) * w
                sy *= ONE + (LS[l, row, j, 1] - ONE) * w
                sz *= ONE + (LS[l, row, j, 2] - ONE) * w
                dx, dy, dz, dw = _slerp(np.float32(0.0), np.float32(0.0), np.float32(0.0), ONE,
                                        LR[l, row, j, 0], LR[l, row, j, 1], LR[l, row, j, 2], LR[l, row, j, 3], w)
                rx, ry, rz, rw = _qmul(rx, ry, rz, rw, dx, dy, dz, dw)
            oT[n, j, 0], oT[n, j, 1], oT[n, j, 2] = tx, ty, tz
            oR[n, j, 0], oR[n, j, 1], oR[n, j, 2], oR[n, j, 3] = rx, ry, rz, rw
            oS[n, j, 0], oS[n, j, 1], oS[n, j, 2] = sx, sy, sz


# -- key search and morph weights (sampling side) -------------------------------------------------

@_inline
def _upper_bound(keys, base, n, t):
    """First i in [0, n] with keys[base + i] > t (keys non-decreasing): a binary search. The key
    before it is the last at or before t, so two keys at one time (a step) give the later one."""
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[base + mid] <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo


@_jit
def frame_coords(clip_ids, t, frames, offsets, fps, uniform, key_times, f0, f1, alpha):
    """Global key rows f0, f1 (N,) and blend factors alpha (N,) float32 for clip-local times t (N,)
    already wrapped onto [0, duration]. Uniform clips index directly (u = t · fps); the others
    binary-search their key times (right-continuous: at a step the later key wins)."""
    for n in range(clip_ids.shape[0]):
        c = clip_ids[n]
        nf = frames[c]
        base = offsets[c]
        tt = t[n]
        last = max(nf - 2, 0)
        if uniform[c]:
            u = tt * fps[c]
            i0 = min(max(np.int64(u), 0), last)
            a = u - i0
        else:
            i0 = min(max(_upper_bound(key_times, base, nf, tt) - 1, 0), last)
            k0 = key_times[base + i0]
            span = key_times[base + min(i0 + 1, nf - 1)] - k0
            a = (tt - k0) / span if span > 0 else 1.0
        a = min(max(a, 0.0), 1.0)
        if nf == 1:
            a = 0.0
        f0[n] = base + i0
        f1[n] = base + min(i0 + 1, nf - 1)
        alpha[n] = np.float32(a)


@_jit
def lerp_rows(W, f0, f1, alpha, out):
    """out[n] = W[f0[n]] + (W[f1[n]] - W[f0[n]]) · alpha[n]: morph weight tracks (F, M) -> (N, M)."""
    M = W.shape[1]
    for n in range(f0.shape[0]):
        a = alpha[n]
        i0 = f0[n]
        i1 = f1[n]
        for m in range(M):
            w0 = W[i0, m]
            out[n, m] = w0 + (W[i1, m] - w0) * a
