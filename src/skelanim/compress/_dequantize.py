"""Dequantizing one key of one track, as the decoder does (``CompressedClip.decode_keys``): the
clip range narrowed by the segment's 8-bit range, lo + ext · q / (2^w − 1) in float64, and for a
rotation the rebuilt component and which one it is (per packing)."""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from . import _bit_reads, _intrinsics  # noqa: F401
from ._bit_reads import _bits, _q3
from ._intrinsics import _get

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")

DROP_W, SMALLEST_THREE, SEGMENT_LARGEST = 0, 1, 2
INV255 = 1.0 / 255.0
INV_LEVELS = np.array([0.0] + [1.0 / ((1 << w) - 1) for w in range(1, 25)])    # 1 / (2^w - 1)
HALF = np.array([0.5] + [0.0] * 24)       # a 0-bit component sits at the middle of its range
OTHERS = np.array([1, 2, 3, 0, 2, 3, 0, 1, 3, 0, 1, 2], np.int64)    # the stored slots for each rebuilt one


@_inline
def _ranges(seg_range, cr, p, a):
    """(lo, ext) of the three components of track a in a segment (its 8-bit min and extent at
    seg_range[p:p + 6]): the clip range (cr[6a:6a + 6], min then extent) narrowed."""
    c = 6 * a
    e0, e1, e2 = _get(cr, c + 3), _get(cr, c + 4), _get(cr, c + 5)
    return (_get(cr, c) + e0 * (np.float64(_get(seg_range, p)) * INV255), e0 * (np.float64(_get(seg_range, p + 3)) * INV255),
            _get(cr, c + 1) + e1 * (np.float64(_get(seg_range, p + 1)) * INV255), e1 * (np.float64(_get(seg_range, p + 4)) * INV255),
            _get(cr, c + 2) + e2 * (np.float64(_get(seg_range, p + 2)) * INV255), e2 * (np.float64(_get(seg_range, p + 5)) * INV255))


@_inline
def _key(stream, off, w, r):
    """One key's three dequantized components (float64): lo + ext · q / (2^w − 1), or the middle
    of the range for 0 bits."""
    inv, h = _get(INV_LEVELS, w), _get(HALF, w)
    q0, q1, q2 = _q3(stream, off, w)
    return (r[0] + r[1] * (np.float64(q0) * inv + h), r[2] + r[3] * (np.float64(q1) * inv + h),
            r[4] + r[5] * (np.float64(q2) * inv + h))


@_inline
def _quat(v0, v1, v2):
    """A key's rotation in its packed order (float32): the three stored components, then the
    rebuilt one √(1 − a² − b² − c²)."""
    ss = v0 * v0 + v1 * v1 + v2 * v2
    big = math.sqrt(max(0.0, 1.0 - ss))
    # unit length by construction unless rounding pushed a² + b² + c² past 1
    inv_n = 1.0 / math.sqrt(ss) if ss > 1.0 else 1.0
    return np.float32(v0 * inv_n), np.float32(v1 * inv_n), np.float32(v2 * inv_n), np.float32(big * inv_n)


@_inline
def _largest(mode, wl, largest_key, q, k, a, na):
    """Index of the rebuilt rotation component of track a at key k (q: the track's entry in wl)."""
    if mode == DROP_W:
        return 3
    if mode == SEGMENT_LARGEST:
        return np.int64(_get(wl, q + 1))
    return np.int64(_bits(largest_key, (k * na + a) * 2, 2))
