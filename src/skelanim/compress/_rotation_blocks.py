"""Rotation tracks in blocks of LANES, several tracks per vector instruction: a scalar pass reads
each track's two keys (one unaligned 64-bit load per key), then branch-free loops over the block
dequantize them (float64), rebuild the fourth component, slerp (the runtime's polynomial slerp, in
the packed component order) and put the components in their slots. Both keys in one segment (the
usual case) or in two (one interval in 16: each key with its own segment's widths and ranges)."""
from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..runtime import _numba_kernels as _nk
from . import _bit_reads, _dequantize, _intrinsics  # noqa: F401
from ._bit_reads import WIDE, _q3, _word
from ._dequantize import INV255, INV_LEVELS
from ._intrinsics import _get, _load_u64, _set

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")

LANE_BITS = 5
LANES = 1 << LANE_BITS   # rotation tracks per block of the vector loops
ONE, NEAR = _nk.ONE, _nk.NEAR
_w = _nk._w                # the runtime's slerp weight


@_inline
def _put_q6(Q, i, q0, q1, q2, q3, q4, q5):
    """One track's quantized components of key 0 (q0, q1, q2) and key 1 (q3, q4, q5) into its lane
    ``i`` of a block's six rows of ``Q`` (LANES apart)."""
    _set(Q, i, q0)
    _set(Q, i + LANES, q1)
    _set(Q, i + 2 * LANES, q2)
    _set(Q, i + 3 * LANES, q3)
    _set(Q, i + 4 * LANES, q4)
    _set(Q, i + 5 * LANES, q5)


@_inline
def _read_keys(stream, seg_off, nf, seg_t, g0, w0, nr, nb_, Q, INV, safe):
    """The quantized components of keys w0 and w0 + 1 of every rotation track in segment g0 into
    ``Q`` (per block of LANES tracks: rows of the three components of key 0, then of key 1), and
    each track's 1 / (2^w - 1) into ``INV``: two 64-bit loads per track (one per key; wider than
    WIDE bits, one per component). ``safe``: every load of the segment lies inside the stream
    (all but the last few bytes' segments), so none needs ``_word``'s clamp."""
    off = _get(seg_off, g0)
    step = 3 * _get(nf, g0)         # a track's bits in the segment per bit of width
    k0 = 3 * w0
    for blk in range(nb_):
        ps = (g0 * nb_ + blk) * 8 * LANES + 6 * LANES
        q = blk * 6 * LANES
        for a in range(min(LANES, nr - blk * LANES)):
            w = np.int64(_get(seg_t, ps + a))
            b = off + k0 * w
            if w <= WIDE:
                b1 = b + 3 * w
                if safe:
                    x = _load_u64(stream, b >> 3) >> np.uint64(b & 7)
                    y = _load_u64(stream, b1 >> 3) >> np.uint64(b1 & 7)
                else:
                    x = _word(stream, b >> 3) >> np.uint64(b & 7)
                    y = _word(stream, b1 >> 3) >> np.uint64(b1 & 7)
                m = (np.uint64(1) << np.uint64(w)) - np.uint64(1)
                uw = np.uint64(w)
                _put_q6(Q, q + a, x & m, (x >> uw) & m, (x >> (uw + uw)) & m, y & m, (y >> uw) & m,
                        (y >> (uw + uw)) & m)
            else:
                q0, q1, q2 = _q3(stream, b, w)
                q3, q4, q5 = _q3(stream, b + 3 * w, w)
                _put_q6(Q, q + a, q0, q1, q2, q3, q4, q5)
            _set(INV, 2 * blk * LANES + a, _get(INV_LEVELS, w))
            off += step * w


@_inline
def _read_keys_cross(stream, seg_off, nf, seg_t, g0, w0, g1, w1, nr, nb_, Q, INV):
    """:func:`_read_keys` for key 0 in segment g0 (key w0) and key 1 in g1 (key w1), each read
    with its segment's widths; 1 / (2^w - 1) of key 0 at ``INV[blk 2 LANES + a]``, of key 1
    LANES further."""
    off0, off1 = _get(seg_off, g0), _get(seg_off, g1)
    step0, step1 = 3 * _get(nf, g0), 3 * _get(nf, g1)
    for blk in range(nb_):
        ps0 = (g0 * nb_ + blk) * 8 * LANES + 6 * LANES
        ps1 = (g1 * nb_ + blk) * 8 * LANES + 6 * LANES
        q = blk * 6 * LANES
        for a in range(min(LANES, nr - blk * LANES)):
            w, v = np.int64(_get(seg_t, ps0 + a)), np.int64(_get(seg_t, ps1 + a))
            q0, q1, q2 = _q3(stream, off0 + 3 * w0 * w, w)
            q3, q4, q5 = _q3(stream, off1 + 3 * w1 * v, v)
            _put_q6(Q, q + a, q0, q1, q2, q3, q4, q5)
            _set(INV, 2 * blk * LANES + a, _get(INV_LEVELS, w))
            _set(INV, 2 * blk * LANES + LANES + a, _get(INV_LEVELS, v))
            off0 += step0 * w
            off1 += step1 * v


@_inline
def _seg_ranges(seg, i, m0, m1, m2, e0, e1, e2):
    """(lo0, lo1, lo2, ext0, ext1, ext2) of a track's three components in a segment: the clip range
    (min m, extent e) narrowed by the segment's 8-bit min and extent in lane ``i`` of its rows."""
    return (m0 + e0 * (np.float64(_get(seg, i)) * INV255), m1 + e1 * (np.float64(_get(seg, i + LANES)) * INV255),
            m2 + e2 * (np.float64(_get(seg, i + 2 * LANES)) * INV255), e0 * (np.float64(_get(seg, i + 3 * LANES)) * INV255),
            e1 * (np.float64(_get(seg, i + 4 * LANES)) * INV255), e2 * (np.float64(_get(seg, i + 5 * LANES)) * INV255))


@_inline
def _dq3(Q, i, inv, h, lo0, lo1, lo2, x0, x1, x2):
    """A key's three dequantized components (float64), lo + ext · (q / (2^w − 1) + h), from lane
    ``i`` of three rows of ``Q`` (inv = 1 / (2^w − 1); h = 0.5 for a 0-bit component, else 0)."""
    return (lo0 + x0 * (np.float64(_get(Q, i)) * inv + h), lo1 + x1 * (np.float64(_get(Q, i + LANES)) * inv + h),
            lo2 + x2 * (np.float64(_get(Q, i + 2 * LANES)) * inv + h))


@_inline
def _keys_vec(seg, p, clip, c, Q, q, INV, v, AB, o, normalize):
    """Dequantize and rebuild both keys of a block of LANES rotation tracks of one segment,
    several tracks per vector instruction: ``seg[p:p + 8 LANES]`` the block's rows in the segment
    (min and extent bytes of the three components, bit widths, rebuilt-component indices),
    ``clip[c:c + 6 LANES]`` its clip ranges, ``Q[q:q + 6 LANES]`` the quantized components (key 0,
    then key 1). ``AB[o:o + 9 LANES]`` gets the two keys' rotations in packed order (rows x, y, z,
    w of key 0, then of key 1 on key 0's hemisphere) and cos θ − 1 between them. Returns whether
    any pair is far apart (cos θ ≤ 0.999) and whether rounding pushed any a² + b² + c² past 1,
    in which case the block is to be redone with ``normalize`` (rare: so the usual pass has no
    square root and division for it). The rebuilt component's square root is taken in float32
    (the key is float32; within one float32 rounding of the decoder's). Rows LANES apart (a constant) let LLVM prove the
    loop's loads and stores apart with a few checks, so that it vectorizes."""
    far = 0
    over = 0
    for a in range(LANES):
        inv = _get(INV, v + a)       # INV_LEVELS[w], looked up by the read pass (no division here)
        h = 0.5 if _get(seg, p + 6 * LANES + a) == 0 else 0.0
        e0, e1, e2 = _get(clip, c + 3 * LANES + a), _get(clip, c + 4 * LANES + a), _get(clip, c + 5 * LANES + a)
        m0, m1, m2 = _get(clip, c + a), _get(clip, c + LANES + a), _get(clip, c + 2 * LANES + a)
        lo0, lo1, lo2, x0, x1, x2 = _seg_ranges(seg, p + a, m0, m1, m2, e0, e1, e2)
        u0, u1, u2 = _dq3(Q, q + a, inv, h, lo0, lo1, lo2, x0, x1, x2)
        v0, v1, v2 = _dq3(Q, q + 3 * LANES + a, inv, h, lo0, lo1, lo2, x0, x1, x2)
        su = u0 * u0 + u1 * u1 + u2 * u2
        sv = v0 * v0 + v1 * v1 + v2 * v2
        bu = math.sqrt(np.float32(max(0.0, 1.0 - su)))
        bv = math.sqrt(np.float32(max(0.0, 1.0 - sv)))
        over |= np.int64(su > 1.0) | np.int64(sv > 1.0)
        if normalize:
            iu = 1.0 / math.sqrt(su) if su > 1.0 else 1.0
            iv = 1.0 / math.sqrt(sv) if sv > 1.0 else 1.0
            ax, ay, az, aw = np.float32(u0 * iu), np.float32(u1 * iu), np.float32(u2 * iu), np.float32(bu * iu)
            bx, by, bz, bw = np.float32(v0 * iv), np.float32(v1 * iv), np.float32(v2 * iv), np.float32(bv * iv)
        else:
            ax, ay, az, aw = np.float32(u0), np.float32(u1), np.float32(u2), np.float32(bu)
            bx, by, bz, bw = np.float32(v0), np.float32(v1), np.float32(v2), np.float32(bv)
        d = ax * bx + ay * by + az * bz + aw * bw
        sg = np.float32(-1.0) if d < 0 else ONE
        _set(AB, o + a, ax)
        _set(AB, o + LANES + a, ay)
        _set(AB, o + 2 * LANES + a, az)
        _set(AB, o + 3 * LANES + a, aw)
        _set(AB, o + 4 * LANES + a, bx * sg)
        _set(AB, o + 5 * LANES + a, by * sg)
        _set(AB, o + 6 * LANES + a, bz * sg)
        _set(AB, o + 7 * LANES + a, bw * sg)
        xm1 = min(d * sg, ONE) - ONE
        _set(AB, o + 8 * LANES + a, xm1)
        far |= np.int64(xm1 < NEAR)
    return far, over


@_inline
def _sel(k, L, b0, b1, b2, bw):
    """Slot k of a rotation in packed order (b0, b1, b2 its stored slots in order, bw rebuilt at slot L)."""
    i = k - np.uint8(k > L)
    return bw if k == L else (b0 if i == 0 else (b1 if i == 1 else b2))


@_inline
def _keys_vec_cross(seg, p, p1, clip, c, Q, q, INV, v, AB, o):
    """:func:`_keys_vec` for keys in two segments (key 0 the last of segment g0, rows at
    ``seg[p:]``; key 1 the first of g1, rows at ``seg[p1:]``; 1 / (2^w - 1) at ``INV[v]`` and
    ``INV[v + LANES]``), with the per-track path's arithmetic (``_rotations_general``: the rebuilt
    component's square root in float64, as ``_quat``) and key 1 brought into key 0's packed order
    when the two segments rebuild different components. Not bit for bit that path's poses: LLVM
    orders and fuses the vector loop's sums differently (up to 1.8e-7 per component, 4e-5 cm in
    world space on cmu_01_01; see docs/compression.md). Keys whose a² + b² + c² rounded past 1
    are renormalized in the same pass. Returns whether any pair is far apart."""
    far = 0
    for a in range(LANES):
        inv, inv1 = _get(INV, v + a), _get(INV, v + LANES + a)
        h = 0.5 if _get(seg, p + 6 * LANES + a) == 0 else 0.0
        h1 = 0.5 if _get(seg, p1 + 6 * LANES + a) == 0 else 0.0
        e0, e1, e2 = _get(clip, c + 3 * LANES + a), _get(clip, c + 4 * LANES + a), _get(clip, c + 5 * LANES + a)
        m0, m1, m2 = _get(clip, c + a), _get(clip, c + LANES + a), _get(clip, c + 2 * LANES + a)
        lo0, lo1, lo2, x0, x1, x2 = _seg_ranges(seg, p + a, m0, m1, m2, e0, e1, e2)
        lo0b, lo1b, lo2b, x0b, x1b, x2b = _seg_ranges(seg, p1 + a, m0, m1, m2, e0, e1, e2)
        u0, u1, u2 = _dq3(Q, q + a, inv, h, lo0, lo1, lo2, x0, x1, x2)
        v0, v1, v2 = _dq3(Q, q + 3 * LANES + a, inv1, h1, lo0b, lo1b, lo2b, x0b, x1b, x2b)
        su = u0 * u0 + u1 * u1 + u2 * u2
        sv = v0 * v0 + v1 * v1 + v2 * v2
        bu = math.sqrt(max(0.0, 1.0 - su))
        bv = math.sqrt(max(0.0, 1.0 - sv))
        # renormalized in this pass (a select: the rare samples in two segments take one copy of
        # the loop, not a second pass; each vectorized copy costs seconds of compile time)
        iu = 1.0 / math.sqrt(su) if su > 1.0 else 1.0
        iv = 1.0 / math.sqrt(sv) if sv > 1.0 else 1.0
        ax, ay, az, aw = np.float32(u0 * iu), np.float32(u1 * iu), np.float32(u2 * iu), np.float32(bu * iu)
        bx, by, bz, bw = np.float32(v0 * iv), np.float32(v1 * iv), np.float32(v2 * iv), np.float32(bv * iv)
        L0, L1 = _get(seg, p + 7 * LANES + a), _get(seg, p1 + 7 * LANES + a)
        # key 0's packed order: its stored slots in order (slot k + (k >= L0)), then slot L0
        cx = _sel(np.uint8(0) + (L0 <= 0), L1, bx, by, bz, bw)
        cy = _sel(np.uint8(1) + (L0 <= 1), L1, bx, by, bz, bw)
        cz = _sel(np.uint8(2) + (L0 <= 2), L1, bx, by, bz, bw)
        cw = _sel(L0, L1, bx, by, bz, bw)
        # the hemisphere flip and the stores are _keys_vec's, written out in both: as one inline
        # helper (the select in it) LLVM no longer vectorized the loops (cmu_01_01: 10 -> 19 ns/joint)
        d = ax * cx + ay * cy + az * cz + aw * cw
        sg = np.float32(-1.0) if d < 0 else ONE
        _set(AB, o + a, ax)
        _set(AB, o + LANES + a, ay)
        _set(AB, o + 2 * LANES + a, az)
        _set(AB, o + 3 * LANES + a, aw)
        _set(AB, o + 4 * LANES + a, cx * sg)
        _set(AB, o + 5 * LANES + a, cy * sg)
        _set(AB, o + 6 * LANES + a, cz * sg)
        _set(AB, o + 7 * LANES + a, cw * sg)
        xm1 = min(d * sg, ONE) - ONE
        _set(AB, o + 8 * LANES + a, xm1)
        far |= np.int64(xm1 < NEAR)
    return far


@_inline
def _slerp_vec(AB, o, t, near, R, r, seg, p):
    """Slerp key 0 to key 1 of a block of tracks (``AB[o:]`` from :func:`_keys_vec`) at t into
    ``R[r:r + 4 LANES]`` (rows x, y, z, w):
    the runtime's polynomial slerp (``_numba_kernels._slerp``), the hemisphere flip applied.
    ``near``: every pair has cos θ > 0.999, so the five highest terms are skipped for all."""
    s = ONE - t
    for a in range(LANES):
        xm1 = _get(AB, o + 8 * LANES + a)
        wa, wb = _w(s, xm1, not near), _w(t, xm1, not near)
        x = wa * _get(AB, o + a) + wb * _get(AB, o + 4 * LANES + a)
        y = wa * _get(AB, o + LANES + a) + wb * _get(AB, o + 5 * LANES + a)
        z = wa * _get(AB, o + 2 * LANES + a) + wb * _get(AB, o + 6 * LANES + a)
        w = wa * _get(AB, o + 3 * LANES + a) + wb * _get(AB, o + 7 * LANES + a)
        inv = ONE / math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x * inv, y * inv, z * inv, w * inv
        # from packed order to the slots: slot L is the rebuilt one, the others in order
        L = _get(seg, p + 7 * LANES + a)
        _set(R, r + 4 * a, w if L == 0 else x)
        _set(R, r + 4 * a + 1, w if L == 1 else (y if L > 1 else x))
        _set(R, r + 4 * a + 2, w if L == 2 else (z if L > 2 else y))
        _set(R, r + 4 * a + 3, w if L == 3 else z)
