"""Tracks decoded and interpolated one at a time: every translation and scale track (lerp), and the
rotation tracks when the block path does not apply (smallest-three packing, a one-key clip)."""
from __future__ import annotations

import numpy as np

from .._jit import njit
from ..runtime._numba_kernels import _slerp
from . import _dequantize, _intrinsics  # noqa: F401
from ._dequantize import OTHERS, SMALLEST_THREE, _key, _largest, _quat, _ranges
from ._intrinsics import _get, _set

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")


@_inline
def _keys(stream, wl, seg_range, cr, na, a, g0, w0, off0, g1, w1, off1, same):
    """Track a's (of na) two keys, dequantized (float64): key w0 of segment g0, whose tracks start at
    bit off0, and key w0 + 1 (``same``) or key w1 of segment g1 (tracks from bit off1). Returns
    their six components and the track's bit widths w (segment g0) and v (g1; w when ``same``)."""
    w = np.int64(_get(wl, 2 * (g0 * na + a)))
    r = _ranges(seg_range, cr, 6 * (g0 * na + a), a)
    b0 = off0 + w0 * 3 * w
    x0, y0, z0 = _key(stream, b0, w, r)
    if same:
        v = w
        x1, y1, z1 = _key(stream, b0 + 3 * w, w, r)
    else:
        v = np.int64(_get(wl, 2 * (g1 * na + a)))
        x1, y1, z1 = _key(stream, off1 + w1 * 3 * v, v, _ranges(seg_range, cr, 6 * (g1 * na + a), a))
    return x0, y0, z0, x1, y1, z1, w, v


@_inline
def _vectors(stream, seg_off, wl, seg_range, cr, anim, nf, g0, w0, g1, w1, same, a32, oV, row):
    """Every animated translation (or scale) track, lerped between key w0 of segment g0 and key w1
    of segment g1 (``same``: g1 == g0 and w1 == w0 + 1, the usual case) into the flat output oV
    from index ``row`` (n · J · 3)."""
    na = anim.shape[0]
    off0, off1 = _get(seg_off, g0), _get(seg_off, g1)
    nf0, nf1 = _get(nf, g0), _get(nf, g1)
    for a in range(na):
        x0, y0, z0, x1, y1, z1, w, v = _keys(stream, wl, seg_range, cr, na, a, g0, w0, off0, g1, w1, off1, same)
        if not same:
            off1 += 3 * v * nf1
        off0 += 3 * w * nf0
        o = row + 3 * _get(anim, a)
        t0 = np.float32(x0)
        _set(oV, o, t0 + (np.float32(x1) - t0) * a32)
        t0 = np.float32(y0)
        _set(oV, o + 1, t0 + (np.float32(y1) - t0) * a32)
        t0 = np.float32(z0)
        _set(oV, o + 2, t0 + (np.float32(z1) - t0) * a32)


@_inline
def _rotations_general(r_stream, r_seg_off, r_wl, r_range, r_cr, r_anim, r_nf, mode, largest_key,
                       g0, w0, i0, g1, w1, i1, same, a32, oR, row, tmp):
    """Every animated rotation track, one at a time: for keys in two segments or packed two ways."""
    nr = r_anim.shape[0]
    off0, off1 = _get(r_seg_off, g0), _get(r_seg_off, g1)
    nf0, nf1 = _get(r_nf, g0), _get(r_nf, g1)
    for a in range(nr):
        u0, u1, u2, v0, v1, v2, w, v = _keys(r_stream, r_wl, r_range, r_cr, nr, a, g0, w0, off0, g1, w1, off1, same)
        q = 2 * (g0 * nr + a)
        L0 = _largest(mode, r_wl, largest_key, q, i0, a, nr)
        if same:
            L1 = L0 if mode != SMALLEST_THREE else _largest(mode, r_wl, largest_key, q, i1, a, nr)
        else:
            L1 = _largest(mode, r_wl, largest_key, 2 * (g1 * nr + a), i1, a, nr)
            off1 += 3 * v * nf1
        off0 += 3 * w * nf0
        # slerp is the same in any component order: interpolate in key 0's packed order, then
        # put the components in their slots (no branch on which one was rebuilt)
        ax, ay, az, aw = _quat(u0, u1, u2)
        bx, by, bz, bw = _quat(v0, v1, v2)
        if L1 != L0:                  # key 1 packed another way: bring it into key 0's order
            _set(tmp, _get(OTHERS, 3 * L1), bx)
            _set(tmp, _get(OTHERS, 3 * L1 + 1), by)
            _set(tmp, _get(OTHERS, 3 * L1 + 2), bz)
            _set(tmp, L1, bw)
            bx, by, bz, bw = (_get(tmp, _get(OTHERS, 3 * L0)), _get(tmp, _get(OTHERS, 3 * L0 + 1)),
                              _get(tmp, _get(OTHERS, 3 * L0 + 2)), _get(tmp, L0))
        x, y, z, w4 = _slerp(ax, ay, az, aw, bx, by, bz, bw, a32)
        o = row + 4 * _get(r_anim, a)
        _set(oR, o + _get(OTHERS, 3 * L0), x)
        _set(oR, o + _get(OTHERS, 3 * L0 + 1), y)
        _set(oR, o + _get(OTHERS, 3 * L0 + 2), z)
        _set(oR, o + L0, w4)
