"""Numba kernels for the hot paths: one pass per character, no temporaries, single thread.

Slerp uses Eberly's polynomial form ("A Fast and Accurate Algorithm for Computing SLERP", 2011):
the weights sin((1-t)θ)/sinθ and sin(tθ)/sinθ as a polynomial in cos θ, no trigonometry, no
branch (the hemisphere flip is a sign), so that LLVM vectorizes it over joints.
Tests compare every kernel with the NumPy reference (exact trigonometric slerp).

Layout (docs/performance.md): the pose kernels walk one character at a time over 1-D views of
that character's rows (``x.reshape(-1)[n*J*3:(n+1)*J*3]``) indexed ``3*j + c`` / ``4*j + c`` /
``16*j + c`` from 0. With the component count a literal and the index provably non-negative,
LLVM's loop vectorizer turns the x, y, z, w interleaved (AoS) loads and stores into shuffled
AVX vectors (8 or 16 joints per instruction); indexing the 3-D arrays ``R[n, j, c]`` instead
leaves the inner stride a run-time value and every joint scalar. ``error_model="numpy"`` keeps
float division free of Python's zero check (a branch per joint that blocks vectorization).
"""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from . import _world_kernels  # noqa: F401  (in the cache key: frame runs its helpers)
from ._kernel_jit import ONE, ZERO, _inline, _jit, _jitn, _vinline, _vjit, _vjitn  # noqa: F401
from ._scratch import stack_empty
# the world-matrix kernels, still importable from here
from ._world_kernels import (QUADS, WORLD_GROUP, _chain, _local3x4, _world_group, _world_rows,  # noqa: F401
                             affine_mul, empty64, local_to_world, pose_to_world, pose_to_world_f64,
                             pose_to_world_inherit, rot_scale3x3, store_world)
from ._world_simd import affine16  # noqa: F401  (_numba_kernels.affine16, as before)

_MU = 1.85298109240830
_U = [np.float32(1.0 / (i * (2.0 * i + 1.0))) for i in range(1, 8)] + [np.float32(_MU / (8.0 * 17.0))]
_V = [np.float32(i / (2.0 * i + 1.0)) for i in range(1, 8)] + [np.float32(_MU * 8.0 / 17.0)]
u0, u1, u2, u3, u4, u5, u6, u7 = _U
v0, v1, v2, v3, v4, v5, v6, v7 = _V
NEAR = np.float32(-1e-3)


@_vinline
def _w(t, xm1, full=True):
    """Eberly's weight sin(tθ)/sinθ for xm1 = cos θ - 1 ∈ [-1, 0]. For neighbouring keys (cos θ > 0.999)
    the five highest terms are below float32 precision and left out: both sums are computed and one
    selected (no branch, so loops over joints vectorize; the same values as a branch would give).
    ``full=False`` leaves them out without computing them (the compressed sampler's blocks whose
    pairs are all neighbours; its loop tests the flag, as it tested its own copy of the series)."""
    tt = t * t
    acc = ONE
    if full:
        hi = ONE + (u7 * tt - v7) * xm1
        hi = ONE + (u6 * tt - v6) * xm1 * hi
        hi = ONE + (u5 * tt - v5) * xm1 * hi
        hi = ONE + (u4 * tt - v4) * xm1 * hi
        hi = ONE + (u3 * tt - v3) * xm1 * hi
        acc = hi if xm1 < NEAR else ONE
    acc = ONE + (u2 * tt - v2) * xm1 * acc
    acc = ONE + (u1 * tt - v1) * xm1 * acc
    acc = ONE + (u0 * tt - v0) * xm1 * acc
    return t * acc


@_vinline
def _unit_mix(ax, ay, az, aw, bx, by, bz, bw, wa, wb):
    """wa · a + wb · b of quaternions a, b, renormalized."""
    x = wa * ax + wb * bx
    y = wa * ay + wb * by
    z = wa * az + wb * bz
    w = wa * aw + wb * bw
    inv = ONE / math.sqrt(x * x + y * y + z * z + w * w)
    return x * inv, y * inv, z * inv, w * inv


@_vinline
def _slerp(ax, ay, az, aw, bx, by, bz, bw, t):
    """Slerp of quaternions a -> b by t on the shorter arc, renormalized (float32, branch-free)."""
    d = ax * bx + ay * by + az * bz + aw * bw
    neg = d < 0
    bx = -bx if neg else bx
    by = -by if neg else by
    bz = -bz if neg else bz
    bw = -bw if neg else bw
    d = -d if neg else d
    xm1 = min(d, ONE) - ONE
    return _unit_mix(ax, ay, az, aw, bx, by, bz, bw, _w(ONE - t, xm1), _w(t, xm1))


@_vinline
def _nlerp(ax, ay, az, aw, bx, by, bz, bw, t):
    """Normalized lerp a -> b by t on the shorter arc (ozz's blend; error in docs/performance.md)."""
    wb = t if ax * bx + ay * by + az * bz + aw * bw >= ZERO else -t
    return _unit_mix(ax, ay, az, aw, bx, by, bz, bw, ONE - t, wb)


@_vjit
def slerp_array(a, b, t, out):
    """(M,4) x (M,4) x (M,) -> (M,4); for tests of the polynomial slerp."""
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _slerp(a[i, 0], a[i, 1], a[i, 2], a[i, 3],
                                                            b[i, 0], b[i, 1], b[i, 2], b[i, 3], t[i])


# -- per-character row kernels on 1-D views (vectorized over joints) ------------------------------

@_vinline
def _lerp_rows(a, b, t, out):
    """out[k] = a[k] + (b[k] - a[k]) · t over one character's flat T or S row."""
    for k in range(out.shape[0]):
        out[k] = a[k] + (b[k] - a[k]) * t


@_vinline
def _quat_rows(a, b, t, out, nlerp):
    """Quaternion rows a, b (4J,) -> out (4J,): slerp by t (one factor for the character), or nlerp
    (``nlerp``: a constant at each call site, so the branch folds and the loop vectorizes)."""
    for j in range(out.shape[0] // 4):
        i = 4 * j
        if nlerp:
            x, y, z, w = _nlerp(a[i], a[i + 1], a[i + 2], a[i + 3], b[i], b[i + 1], b[i + 2], b[i + 3], t)
        else:
            x, y, z, w = _slerp(a[i], a[i + 1], a[i + 2], a[i + 3], b[i], b[i + 1], b[i + 2], b[i + 3], t)
        out[i] = x
        out[i + 1] = y
        out[i + 2] = z
        out[i + 3] = w


@_vinline
def _slerp_rows(a, b, t, out):
    """Quaternion rows a, b (4J,) -> out (4J,): slerp by t (one factor for the character)."""
    _quat_rows(a, b, t, out, False)



@_vjitn
def sample(T, R, S, f0, f1, alpha, oT, oR, oS):
    """Pose rows of N characters between key rows f0 -> f1 (N,) of T (F, J, 3), R (F, J, 4),
    S (F, J, 3) by alpha (N,): lerp T / S, slerp R; writes oT, oR, oS (N, J, ...)."""
    N = f0.shape[0]
    J = T.shape[1]
    J3, J4 = 3 * J, 4 * J
    T1, R1, S1 = T.reshape(-1), R.reshape(-1), S.reshape(-1)
    oT1, oR1, oS1 = oT.reshape(-1), oR.reshape(-1), oS.reshape(-1)
    for n in range(N):
        a = alpha[n]
        i0 = f0[n]
        i1 = f1[n]
        _lerp_rows(T1[i0 * J3:(i0 + 1) * J3], T1[i1 * J3:(i1 + 1) * J3], a, oT1[n * J3:(n + 1) * J3])
        _lerp_rows(S1[i0 * J3:(i0 + 1) * J3], S1[i1 * J3:(i1 + 1) * J3], a, oS1[n * J3:(n + 1) * J3])
        _slerp_rows(R1[i0 * J4:(i0 + 1) * J4], R1[i1 * J4:(i1 + 1) * J4], a, oR1[n * J4:(n + 1) * J4])


@_vinline
def factors_ok(f):
    """True when every factor of f (N,) float32 is finite. Read as bits (exponent all ones = NaN or
    inf): under fastmath LLVM may assume no NaN and fold ``math.isfinite`` to True."""
    bits = f.view(np.uint32)
    bad = 0
    for n in range(bits.shape[0]):
        bad |= (bits[n] & np.uint32(0x7F800000)) == np.uint32(0x7F800000)
    return bad == 0


@_vinline
def _blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nlerp):
    """``blend`` (slerp) or ``blend_nlerp`` (``nlerp``: a constant at each call site, so the branch
    folds away and each kernel keeps its own vectorized rotation loop)."""
    if not factors_ok(f):
        return False
    N, J = aT.shape[0], aT.shape[1]
    J3, J4 = 3 * J, 4 * J
    aT1, aR1, aS1 = aT.reshape(-1), aR.reshape(-1), aS.reshape(-1)
    bT1, bR1, bS1 = bT.reshape(-1), bR.reshape(-1), bS.reshape(-1)
    oT1, oR1, oS1 = oT.reshape(-1), oR.reshape(-1), oS.reshape(-1)
    for n in range(N):
        a = f[n]
        k3, e3, k4, e4 = n * J3, (n + 1) * J3, n * J4, (n + 1) * J4
        _lerp_rows(aT1[k3:e3], bT1[k3:e3], a, oT1[k3:e3])
        _lerp_rows(aS1[k3:e3], bS1[k3:e3], a, oS1[k3:e3])
        _quat_rows(aR1[k4:e4], bR1[k4:e4], a, oR1[k4:e4], nlerp)
    return True


@_vjitn
def blend(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    """(1 - f) A + f B per character n (f (N,)): lerp T / S, slerp R; all arrays (N, J, ...).
    Returns False, writing nothing, when a factor is NaN or inf (the caller raises)."""
    return _blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, False)


@_vjitn
def blend_nlerp(aT, aR, aS, bT, bR, bS, f, oT, oR, oS):
    """As ``blend`` with normalized lerp for rotations (the shorter arc, then renormalized): no
    polynomial, a little cheaper; the angle error it adds is documented in docs/performance.md."""
    return _blend2(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, True)


@_vjitn
def frame(T, R, S, fa0, fa1, aa, fb0, fb1, ab, f, parents, oT, oR, oS, out, q):
    """The fused frame of a two-clip crowd, one character at a time: sample key rows fa0 -> fa1 by
    aa and fb0 -> fb1 by ab (N,) of T (F, J, 3), R (F, J, 4), S (F, J, 3), blend the two by f (N,)
    into the pose oT, oR, oS (N, J, ...), and compose its world matrices out (N, J, 4, 4) while the
    character's rows are in L1. The pose is that of sample + blend bit for bit, and so are the world
    matrices of ``pose_to_world`` (the same float32 arithmetic, ``_world_rows``; grouping characters
    as ``pose_to_world`` does measured no faster here: the sampling of 8 characters pushes the
    first one's matrices out of L1). ``q``: float32 scratch of at least 14 J floats from the caller
    (the kernel allocates nothing: no reference counting; a heap buffer rather than the stack,
    where LLVM, knowing it apart from the other arrays, compiled the rotation loops otherwise and
    a 13-joint skeleton's last joints came out one ulp from ``sample`` + ``blend``)."""
    N = f.shape[0]
    J = T.shape[1]
    J3, J4, J16 = 3 * J, 4 * J, 16 * J
    T1, R1, S1 = T.reshape(-1), R.reshape(-1), S.reshape(-1)
    oT1, oR1, oS1, W1 = oT.reshape(-1), oR.reshape(-1), oS.reshape(-1), out.reshape(-1)
                                             # q: the two sampled poses' rows (L1-resident)
    lq = empty64(QUADS)                      # local rows of 16 joints (``_world_rows``)
    qa, qb = q[:J4], q[J4:2 * J4]
    pa, pb = q[2 * J4:2 * J4 + J3], q[2 * J4 + J3:]
    for n in range(N):
        a0, a1, b0, b1 = fa0[n], fa1[n], fb0[n], fb1[n]
        ta, tb, fn = aa[n], ab[n], f[n]
        t = oT1[n * J3:(n + 1) * J3]
        r = oR1[n * J4:(n + 1) * J4]
        s = oS1[n * J3:(n + 1) * J3]
        # one loop per sample and per blend, as the separate kernels run them: each vectorizes (one
        # loop with three slerps stays scalar) and the results are theirs bit for bit
        _lerp_rows(T1[a0 * J3:(a0 + 1) * J3], T1[a1 * J3:(a1 + 1) * J3], ta, pa)
        _lerp_rows(T1[b0 * J3:(b0 + 1) * J3], T1[b1 * J3:(b1 + 1) * J3], tb, pb)
        _lerp_rows(pa, pb, fn, t)
        _lerp_rows(S1[a0 * J3:(a0 + 1) * J3], S1[a1 * J3:(a1 + 1) * J3], ta, pa)
        _lerp_rows(S1[b0 * J3:(b0 + 1) * J3], S1[b1 * J3:(b1 + 1) * J3], tb, pb)
        _lerp_rows(pa, pb, fn, s)
        _slerp_rows(R1[a0 * J4:(a0 + 1) * J4], R1[a1 * J4:(a1 + 1) * J4], ta, qa)
        _slerp_rows(R1[b0 * J4:(b0 + 1) * J4], R1[b1 * J4:(b1 + 1) * J4], tb, qb)
        _slerp_rows(qa, qb, fn, r)
        _world_rows(t, r, s, parents, W1[n * J16:(n + 1) * J16], J, lq)



@_inline
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


@_vinline
def _mix_rows(x, y, f, out):
    """out[k] = x[k] + (y[k] - x[k]) f[k // 3] over a T or S row (3J,), factor per joint: exactly x where
    f = 0 and exactly y where f = 1 (selects, so the loop vectorizes)."""
    for j in range(f.shape[0]):
        i = 3 * j
        fj = f[j]
        x0, x1, x2 = x[i], x[i + 1], x[i + 2]
        y0, y1, y2 = y[i], y[i + 1], y[i + 2]
        keep = fj == ZERO
        take = fj == ONE
        out[i] = x0 if keep else (y0 if take else x0 + (y0 - x0) * fj)
        out[i + 1] = x1 if keep else (y1 if take else x1 + (y1 - x1) * fj)
        out[i + 2] = x2 if keep else (y2 if take else x2 + (y2 - x2) * fj)


@_vinline
def _slerp_sel_rows(x, y, f, out):
    """out = slerp(x, y, f[j]) per joint over rotation rows (4J,); exactly x where f = 0, y where f = 1."""
    for j in range(f.shape[0]):
        i = 4 * j
        fj = f[j]
        x0, x1, x2, x3 = x[i], x[i + 1], x[i + 2], x[i + 3]
        y0, y1, y2, y3 = y[i], y[i + 1], y[i + 2], y[i + 3]
        q0, q1, q2, q3 = _slerp(x0, x1, x2, x3, y0, y1, y2, y3, fj)
        keep = fj == ZERO
        take = fj == ONE
        out[i] = x0 if keep else (y0 if take else q0)
        out[i + 1] = x1 if keep else (y1 if take else q1)
        out[i + 2] = x2 if keep else (y2 if take else q2)
        out[i + 3] = x3 if keep else (y3 if take else q3)


@_vinline
def _mix3(xT, xR, xS, yT, yR, yS, fac, oT, oR, oS):
    """o = x + (y - x) · fac per joint (T, S lerped, R slerped; exactly x at 0 and y at 1)."""
    _mix_rows(xT, yT, fac, oT)
    _mix_rows(xS, yS, fac, oS)
    _slerp_sel_rows(xR, yR, fac, oR)


@_vinline
def _rest(rT, rR, rS, t, r, s, tot, J3, J4, J):
    """The rest pose into a character's rows t, r, s, and no weight yet (tot = 0)."""
    for k in range(J3):
        t[k] = rT[k]
        s[k] = rS[k]
    for k in range(J4):
        r[k] = rR[k]
    for j in range(J):
        tot[j] = ZERO


@_vinline
def _override_factors(wl, m, tot, fac, J):
    """An override layer of weight wl and mask m (J,) joins the running totals tot (J,): fac (J,) gets
    each joint's factor w / (total so far) (1 for the joint's first layer: a copy; 0 where w = 0)."""
    for j in range(J):
        w = wl * m[j]
        tp = tot[j]
        on = w > ZERO
        tn = tp + w if on else tp
        fac[j] = (ONE if tp == ZERO else w / tn) if on else ZERO
        tot[j] = tn


@_vinline
def _threshold_factors(tot, threshold, fac, J):
    """ozz: the rest pose fills in up to the threshold. fac (J,) gets total / threshold where the total
    is under it, else 1; returns whether any joint is under it (else the rest pose is not mixed in)."""
    low = False
    for j in range(J):
        tj = tot[j]
        fac[j] = tj / threshold if tj < threshold else ONE
        low |= tj < threshold
    return low


@_vjitn
def blend_layers(LT, LR, LS, rows, weights, masks, mask_idx, modes, restT, restR, restS, threshold,
                 oT, oR, oS):
    """Layer stack of N characters (see ``blending.blend_layers``): per joint, override layers in slot
    order (running weighted mean: lerp T/S, slerp R by w / total so far), the rest pose where the
    total is under ``threshold``, then additive layers on top.

    One character at a time, one layer at a time, each pass a loop over joints on 1-D row views (the
    per-joint factor in a J-long scratch row, so every pass vectorizes); the pose rows of the
    character are the accumulator."""
    N, L = rows.shape[0], rows.shape[1]
    RR = LT.shape[1]
    J = restT.shape[0]
    J3, J4 = 3 * J, 4 * J
    LT1, LR1, LS1 = LT.reshape(-1), LR.reshape(-1), LS.reshape(-1)
    rT, rR, rS = restT.reshape(-1), restR.reshape(-1), restS.reshape(-1)
    oT1, oR1, oS1 = oT.reshape(-1), oR.reshape(-1), oS.reshape(-1)
    scratch = stack_empty(2 * J, np.float32)
    tot = scratch[:J]
    fac = scratch[J:]
    for n in range(N):
        t = oT1[n * J3:(n + 1) * J3]
        r = oR1[n * J4:(n + 1) * J4]
        s = oS1[n * J3:(n + 1) * J3]
        _rest(rT, rR, rS, t, r, s, tot, J3, J4, J)
        for l in range(L):
            row = rows[n, l]
            wl = weights[n, l]
            if row < 0 or modes[n, l] != 0 or not wl > 0:
                continue
            _override_factors(wl, masks[mask_idx[n, l]], tot, fac, J)
            b = l * RR + row
            _mix3(t, r, s, LT1[b * J3:(b + 1) * J3], LR1[b * J4:(b + 1) * J4], LS1[b * J3:(b + 1) * J3], fac, t, r, s)
        if _threshold_factors(tot, threshold, fac, J):
            _mix3(rT, rR, rS, t, r, s, fac, t, r, s)
        for l in range(L):
            row = rows[n, l]
            wl = weights[n, l]
            if row < 0 or modes[n, l] != 1 or not wl > 0:
                continue
            m = masks[mask_idx[n, l]]
            b = l * RR + row
            _additive_rows(LT1[b * J3:(b + 1) * J3], LR1[b * J4:(b + 1) * J4], LS1[b * J3:(b + 1) * J3],
                           m, wl, t, r, s)


@_vinline
def _additive_rows(dt, dr, ds, m, wl, t, r, s):
    """t += w·Δt, s *= 1 + w·(Δs − 1), r = r · slerp(identity, Δr, w) with w = wl · m[j] per joint
    (w ≤ 0: the joint is left as it is)."""
    J = m.shape[0]
    for j in range(J):
        i = 3 * j
        w = wl * m[j]
        w = w if w > ZERO else ZERO
        t0, t1, t2 = t[i], t[i + 1], t[i + 2]
        s0, s1, s2 = s[i], s[i + 1], s[i + 2]
        d0, d1, d2 = dt[i], dt[i + 1], dt[i + 2]
        e0, e1, e2 = ds[i], ds[i + 1], ds[i + 2]
        t[i] = t0 + d0 * w
        t[i + 1] = t1 + d1 * w
        t[i + 2] = t2 + d2 * w
        s[i] = s0 * (ONE + (e0 - ONE) * w)
        s[i + 1] = s1 * (ONE + (e1 - ONE) * w)
        s[i + 2] = s2 * (ONE + (e2 - ONE) * w)
    for j in range(J):
        i = 4 * j
        w = wl * m[j]
        rx, ry, rz, rw = r[i], r[i + 1], r[i + 2], r[i + 3]
        dx, dy, dz, dw = _slerp(ZERO, ZERO, ZERO, ONE, dr[i], dr[i + 1], dr[i + 2], dr[i + 3], w)
        qx, qy, qz, qw = _qmul(rx, ry, rz, rw, dx, dy, dz, dw)
        on = w > ZERO
        r[i] = qx if on else rx
        r[i + 1] = qy if on else ry
        r[i + 2] = qz if on else rz
        r[i + 3] = qw if on else rw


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


@_vinline
def coord1(c, tt, frames, offsets, fps, uniform, key_times):
    """(f0, f1, alpha): the global key rows and blend factor (float32) of clip c at clip-local time
    tt already on [0, duration]. Uniform clips index directly (u = t · fps); the others
    binary-search their key times (right-continuous: at a step the later key wins)."""
    nf = frames[c]
    base = offsets[c]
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
    return base + i0, base + min(i0 + 1, nf - 1), np.float32(a)


@_jitn
def frame_coords(clip_ids, t, frames, offsets, fps, uniform, key_times, f0, f1, alpha):
    """Global key rows f0, f1 (N,) and blend factors alpha (N,) float32 for clip-local times t (N,)
    already wrapped onto [0, duration] (``coord1`` per character)."""
    for n in range(clip_ids.shape[0]):
        f0[n], f1[n], alpha[n] = coord1(clip_ids[n], t[n], frames, offsets, fps, uniform, key_times)


@_jitn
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


@njit(nogil=True, boundscheck=False, refcounts=False)      # not fastmath: it tests for NaN and inf
def clip_rows_plain(T, R, S):
    """True when ``Clip``'s checks pass and change nothing, for certain: every value finite, every
    quaternion within 5e-7 of unit length and each one's dot with the previous frame's above 1e-6,
    in float64 (the checks' float32 arithmetic is within 3e-7 of it: under their 1e-6 for the
    normalization and above 0 for the hemisphere flip). False: the NumPy checks decide (and name
    the problem). T, S (F, J, 3), R (F, J, 4) float32, C-contiguous."""
    F, J = R.shape[0], R.shape[1]
    for f in range(F):
        for j in range(J):
            for c in range(3):
                if not (math.isfinite(T[f, j, c]) and math.isfinite(S[f, j, c])):
                    return False
            x, y, z, w = np.float64(R[f, j, 0]), np.float64(R[f, j, 1]), np.float64(R[f, j, 2]), np.float64(R[f, j, 3])
            n2 = x * x + y * y + z * z + w * w
            if not (abs(math.sqrt(n2) - 1.0) <= 5e-7):          # NaN and inf fail here too
                return False
            if f > 0:
                d = (x * np.float64(R[f - 1, j, 0]) + y * np.float64(R[f - 1, j, 1])
                     + z * np.float64(R[f - 1, j, 2]) + w * np.float64(R[f - 1, j, 3]))
                if not d > 1e-6:
                    return False
    return True
