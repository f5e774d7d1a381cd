"""Sampling a compressed clip straight from its packed bit streams (no decoded copy of the keys).

For each sample: the key interval around its time (arithmetic when every frame is kept, else the
slot's cursor, then a branch-free binary search) and its segment (a shift: segments are 16 keys).
Rotation tracks, when both keys lie in one segment and are packed alike (the usual case), go in
blocks of LANES: a scalar pass reads every track's quantized components (one unaligned 64-bit load
per key: three components of up to 19 bits; wider ones one load each), then one branch-free loop
over the block dequantizes them (float64, through the clip and segment ranges), rebuilds the fourth
component and slerps (the runtime's polynomial slerp, in the packed component order: slerp does
not care), several tracks per vector instruction, ending with the components moved to their slots
by selects; a last pass copies each track's quaternion to its joint (one 16-byte move).
Keys in two segments, smallest-three packing (a packing per key) and the translation and scale
tracks go one track at a time. Constant and identity tracks are copied. The arithmetic is the
decoder's (``CompressedClip.decode_keys``) but for the rebuilt component's square root (float32)
and the slerp's order of terms: rotations agree within 2e-7, translations and scales exactly.

Memory kept beside the file's own arrays (the streams and ranges are read where they are): per
track kind the segments' bit offsets (G + 1 int64), the bit widths and
rebuilt-component indices unpacked to bytes (G × Ja × 2), the constant tracks as float32, and for
the rotation blocks the segment ranges, widths and packings as rows (G × 8 bytes per track, the last
block padded to LANES tracks). The unaligned loads read the stream as little-endian words (x86, ARM).

With ``skelanim.threads`` > 1 and enough samples (``_parallel_kernels._blocks``), contiguous blocks
of the samples go to the threads, each through the one-thread kernel: the same poses bit for bit.
"""
from __future__ import annotations

import functools
import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from .._jit import njit
from ..runtime import _numba_kernels as _nk
from ..runtime._numba_kernels import _slerp

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_jit = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy")
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")

DROP_W, SMALLEST_THREE, SEGMENT_LARGEST = 0, 1, 2
LANE_BITS = 5
LANES = 1 << LANE_BITS   # rotation tracks per block of the vector loops
WIDE = 19           # up to this many bits per component, one 64-bit load gives a key's three
PAD = 8             # zero bytes after the smallest-three index stream (its 64-bit loads stay inside)


@intrinsic
def _load_u64(typingctx, arr, byte):
    """The 8 bytes at ``arr[byte:byte + 8]`` of a uint8 array as one little-endian uint64 (an
    unaligned load; x86 is little-endian, as the stream's bit order is)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.uint8 and isinstance(byte, types.Integer)):
        return None
    sig = types.uint64(arr, byte)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = builder.bitcast(builder.gep(ary.data, [idx]), ir.IntType(64).as_pointer())
        return builder.load(ptr, align=1)
    return sig, codegen


@intrinsic
def _get(typingctx, arr, i):
    """``arr[i]`` of a contiguous 1-D array without the negative-index fix-up (i >= 0 here)."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(i, types.Integer)):
        return None
    sig = arr.dtype(arr, i)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        return builder.load(builder.gep(ary.data, [idx]))
    return sig, codegen


@intrinsic
def _set(typingctx, arr, i, v):
    """``arr[i] = v`` of a contiguous 1-D array without the negative-index fix-up."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and isinstance(i, types.Integer)):
        return None
    sig = types.void(arr, i, v)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        builder.store(val, builder.gep(ary.data, [idx]))
    return sig, codegen


@intrinsic
def _copy4(typingctx, dst, di, src, si):
    """``dst[di:di + 4] = src[si:si + 4]`` (float32, contiguous 1-D) as one 16-byte load and store."""
    if not (isinstance(dst, types.Array) and isinstance(src, types.Array) and dst.dtype == types.float32
            and src.dtype == types.float32):
        return None
    sig = types.void(dst, di, src, si)

    def codegen(context, builder, signature, args):
        d = context.make_array(signature.args[0])(context, builder, args[0])
        s = context.make_array(signature.args[2])(context, builder, args[2])
        i = context.cast(builder, args[1], signature.args[1], types.intp)
        j = context.cast(builder, args[3], signature.args[3], types.intp)
        vt = ir.VectorType(ir.FloatType(), 4).as_pointer()
        v = builder.load(builder.bitcast(builder.gep(s.data, [j]), vt), align=4)
        builder.store(v, builder.bitcast(builder.gep(d.data, [i]), vt), align=4)
    return sig, codegen


INV255 = 1.0 / 255.0
INV_LEVELS = np.array([0.0] + [1.0 / ((1 << w) - 1) for w in range(1, 25)])    # 1 / (2^w - 1)
HALF = np.array([0.5] + [0.0] * 24)       # a 0-bit component sits at the middle of its range


@_inline
def _word(stream, byte):
    """The 8 bytes of the stream from ``byte`` as a little-endian uint64, zeros past its end: the
    load moves back to stay inside (the stream is the file's own array, at least 8 bytes; no
    padded copy) and the shift puts the bytes where they belong. Branch-free."""
    b = min(byte, stream.shape[0] - 8)
    return _load_u64(stream, b) >> np.uint64(min(8 * (byte - b), 56))   # (past the end: 0 bits wanted)


@_inline
def _bits(stream, off, w):
    """``w`` (<= 57) bits at bit ``off`` of a little-bit-order byte stream."""
    x = _word(stream, off >> 3) >> np.uint64(off & 7)
    return x & ((np.uint64(1) << np.uint64(w)) - np.uint64(1))


@_inline
def _q3(stream, off, w):
    """The three quantized components of one key, ``w`` bits each from bit ``off`` (int64)."""
    if w <= WIDE:
        x = _word(stream, off >> 3) >> np.uint64(off & 7)
        m = (np.uint64(1) << np.uint64(w)) - np.uint64(1)
        return np.int64(x & m), np.int64((x >> np.uint64(w)) & m), np.int64((x >> np.uint64(2 * w)) & m)
    return np.int64(_bits(stream, off, w)), np.int64(_bits(stream, off + w, w)), np.int64(_bits(stream, off + 2 * w, w))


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


OTHERS = np.array([1, 2, 3, 0, 2, 3, 0, 1, 3, 0, 1, 2], np.int64)    # the stored slots for each rebuilt one


@_inline
def _largest(mode, wl, largest_key, q, k, a, na):
    """Index of the rebuilt rotation component of track a at key k (q: the track's entry in wl)."""
    if mode == DROP_W:
        return 3
    if mode == SEGMENT_LARGEST:
        return np.int64(_get(wl, q + 1))
    return np.int64(_bits(largest_key, (k * na + a) * 2, 2))


@_inline
def _vectors(stream, seg_off, wl, seg_range, cr, anim, nf, g0, w0, g1, w1, same, a32, oV, row):
    """Every animated translation (or scale) track, lerped between key w0 of segment g0 and key w1
    of segment g1 (``same``: g1 == g0 and w1 == w0 + 1, the usual case) into the flat output oV
    from index ``row`` (n · J · 3)."""
    na = anim.shape[0]
    off0, off1 = _get(seg_off, g0), _get(seg_off, g1)
    nf0, nf1 = _get(nf, g0), _get(nf, g1)
    for a in range(na):
        q = 2 * (g0 * na + a)
        w = np.int64(_get(wl, q))
        r = _ranges(seg_range, cr, 6 * (g0 * na + a), a)
        b0 = off0 + w0 * 3 * w
        x0, y0, z0 = _key(stream, b0, w, r)
        if same:
            x1, y1, z1 = _key(stream, b0 + 3 * w, w, r)
        else:
            v = np.int64(_get(wl, 2 * (g1 * na + a)))
            x1, y1, z1 = _key(stream, off1 + w1 * 3 * v, v, _ranges(seg_range, cr, 6 * (g1 * na + a), a))
            off1 += 3 * v * nf1
        off0 += 3 * w * nf0
        o = row + 3 * _get(anim, a)
        t0 = np.float32(x0)
        _set(oV, o, t0 + (np.float32(x1) - t0) * a32)
        t0 = np.float32(y0)
        _set(oV, o + 1, t0 + (np.float32(y1) - t0) * a32)
        t0 = np.float32(z0)
        _set(oV, o + 2, t0 + (np.float32(z1) - t0) * a32)


ONE, NEAR = _nk.ONE, _nk.NEAR
_U, _V = _nk._U, _nk._V
U0, U1, U2, U3, U4, U5, U6, U7 = _U
V0, V1, V2, V3, V4, V5, V6, V7 = _V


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
        lo0 = _get(clip, c + a) + e0 * (np.float64(_get(seg, p + a)) * INV255)
        lo1 = _get(clip, c + LANES + a) + e1 * (np.float64(_get(seg, p + LANES + a)) * INV255)
        lo2 = _get(clip, c + 2 * LANES + a) + e2 * (np.float64(_get(seg, p + 2 * LANES + a)) * INV255)
        x0 = e0 * (np.float64(_get(seg, p + 3 * LANES + a)) * INV255)
        x1 = e1 * (np.float64(_get(seg, p + 4 * LANES + a)) * INV255)
        x2 = e2 * (np.float64(_get(seg, p + 5 * LANES + a)) * INV255)
        u0 = lo0 + x0 * (np.float64(_get(Q, q + a)) * inv + h)
        u1 = lo1 + x1 * (np.float64(_get(Q, q + LANES + a)) * inv + h)
        u2 = lo2 + x2 * (np.float64(_get(Q, q + 2 * LANES + a)) * inv + h)
        v0 = lo0 + x0 * (np.float64(_get(Q, q + 3 * LANES + a)) * inv + h)
        v1 = lo1 + x1 * (np.float64(_get(Q, q + 4 * LANES + a)) * inv + h)
        v2 = lo2 + x2 * (np.float64(_get(Q, q + 5 * LANES + a)) * inv + h)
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
def _keys_vec_cross(seg, p, p1, clip, c, Q, q, INV, v, AB, o, normalize):
    """:func:`_keys_vec` for keys in two segments (key 0 the last of segment g0, rows at
    ``seg[p:]``; key 1 the first of g1, rows at ``seg[p1:]``; 1 / (2^w - 1) at ``INV[v]`` and
    ``INV[v + LANES]``), with the per-track path's arithmetic (``_rotations_general``: the rebuilt
    component's square root in float64, as ``_quat``) and key 1 brought into key 0's packed order
    when the two segments rebuild different components. Not bit for bit that path's poses: LLVM
    orders and fuses the vector loop's sums differently (up to 1.8e-7 per component, 4e-5 cm in
    world space on cmu_01_01; see docs/compression.md)."""
    far = 0
    over = 0
    for a in range(LANES):
        inv, inv1 = _get(INV, v + a), _get(INV, v + LANES + a)
        h = 0.5 if _get(seg, p + 6 * LANES + a) == 0 else 0.0
        h1 = 0.5 if _get(seg, p1 + 6 * LANES + a) == 0 else 0.0
        e0, e1, e2 = _get(clip, c + 3 * LANES + a), _get(clip, c + 4 * LANES + a), _get(clip, c + 5 * LANES + a)
        m0, m1, m2 = _get(clip, c + a), _get(clip, c + LANES + a), _get(clip, c + 2 * LANES + a)
        lo0 = m0 + e0 * (np.float64(_get(seg, p + a)) * INV255)
        lo1 = m1 + e1 * (np.float64(_get(seg, p + LANES + a)) * INV255)
        lo2 = m2 + e2 * (np.float64(_get(seg, p + 2 * LANES + a)) * INV255)
        x0 = e0 * (np.float64(_get(seg, p + 3 * LANES + a)) * INV255)
        x1 = e1 * (np.float64(_get(seg, p + 4 * LANES + a)) * INV255)
        x2 = e2 * (np.float64(_get(seg, p + 5 * LANES + a)) * INV255)
        lo0b = m0 + e0 * (np.float64(_get(seg, p1 + a)) * INV255)
        lo1b = m1 + e1 * (np.float64(_get(seg, p1 + LANES + a)) * INV255)
        lo2b = m2 + e2 * (np.float64(_get(seg, p1 + 2 * LANES + a)) * INV255)
        x0b = e0 * (np.float64(_get(seg, p1 + 3 * LANES + a)) * INV255)
        x1b = e1 * (np.float64(_get(seg, p1 + 4 * LANES + a)) * INV255)
        x2b = e2 * (np.float64(_get(seg, p1 + 5 * LANES + a)) * INV255)
        u0 = lo0 + x0 * (np.float64(_get(Q, q + a)) * inv + h)
        u1 = lo1 + x1 * (np.float64(_get(Q, q + LANES + a)) * inv + h)
        u2 = lo2 + x2 * (np.float64(_get(Q, q + 2 * LANES + a)) * inv + h)
        v0 = lo0b + x0b * (np.float64(_get(Q, q + 3 * LANES + a)) * inv1 + h1)
        v1 = lo1b + x1b * (np.float64(_get(Q, q + 4 * LANES + a)) * inv1 + h1)
        v2 = lo2b + x2b * (np.float64(_get(Q, q + 5 * LANES + a)) * inv1 + h1)
        su = u0 * u0 + u1 * u1 + u2 * u2
        sv = v0 * v0 + v1 * v1 + v2 * v2
        bu = math.sqrt(max(0.0, 1.0 - su))
        bv = math.sqrt(max(0.0, 1.0 - sv))
        over |= np.int64(su > 1.0) | np.int64(sv > 1.0)
        if normalize:
            iu = 1.0 / math.sqrt(su) if su > 1.0 else 1.0
            iv = 1.0 / math.sqrt(sv) if sv > 1.0 else 1.0
            ax, ay, az, aw = np.float32(u0 * iu), np.float32(u1 * iu), np.float32(u2 * iu), np.float32(bu * iu)
            bx, by, bz, bw = np.float32(v0 * iv), np.float32(v1 * iv), np.float32(v2 * iv), np.float32(bv * iv)
        else:
            ax, ay, az, aw = np.float32(u0), np.float32(u1), np.float32(u2), np.float32(bu)
            bx, by, bz, bw = np.float32(v0), np.float32(v1), np.float32(v2), np.float32(bv)
        L0, L1 = _get(seg, p + 7 * LANES + a), _get(seg, p1 + 7 * LANES + a)
        # key 0's packed order: its stored slots in order (slot k + (k >= L0)), then slot L0
        cx = _sel(np.uint8(0) + (L0 <= 0), L1, bx, by, bz, bw)
        cy = _sel(np.uint8(1) + (L0 <= 1), L1, bx, by, bz, bw)
        cz = _sel(np.uint8(2) + (L0 <= 2), L1, bx, by, bz, bw)
        cw = _sel(L0, L1, bx, by, bz, bw)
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
    return far, over


@_inline
def _slerp_vec(AB, o, t, near, R, r, seg, p):
    """Slerp key 0 to key 1 of a block of tracks (``AB[o:]`` from :func:`_keys_vec`) at t into
    ``R[r:r + 4 LANES]`` (rows x, y, z, w):
    the runtime's polynomial slerp (``_numba_kernels._slerp``), the hemisphere flip applied.
    ``near``: every pair has cos θ > 0.999, so the five highest terms are skipped for all."""
    s = ONE - t
    tt, ss = t * t, s * s
    for a in range(LANES):
        xm1 = _get(AB, o + 8 * LANES + a)
        if near:
            ca = ONE
            cb = ONE
        else:
            fa = ONE + (U7 * ss - V7) * xm1
            fa = ONE + (U6 * ss - V6) * xm1 * fa
            fa = ONE + (U5 * ss - V5) * xm1 * fa
            fa = ONE + (U4 * ss - V4) * xm1 * fa
            fa = ONE + (U3 * ss - V3) * xm1 * fa
            fb = ONE + (U7 * tt - V7) * xm1
            fb = ONE + (U6 * tt - V6) * xm1 * fb
            fb = ONE + (U5 * tt - V5) * xm1 * fb
            fb = ONE + (U4 * tt - V4) * xm1 * fb
            fb = ONE + (U3 * tt - V3) * xm1 * fb
            ca = fa if xm1 < NEAR else ONE
            cb = fb if xm1 < NEAR else ONE
        ca = ONE + (U2 * ss - V2) * xm1 * ca
        ca = ONE + (U1 * ss - V1) * xm1 * ca
        ca = ONE + (U0 * ss - V0) * xm1 * ca
        cb = ONE + (U2 * tt - V2) * xm1 * cb
        cb = ONE + (U1 * tt - V1) * xm1 * cb
        cb = ONE + (U0 * tt - V0) * xm1 * cb
        wa, wb = s * ca, t * cb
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


@_inline
def _rotations_general(r_stream, r_seg_off, r_wl, r_range, r_cr, r_anim, r_nf, mode, largest_key,
                       g0, w0, i0, g1, w1, i1, same, a32, oR, row, tmp):
    """Every animated rotation track, one at a time: for keys in two segments or packed two ways."""
    nr = r_anim.shape[0]
    off0, off1 = _get(r_seg_off, g0), _get(r_seg_off, g1)
    nf0, nf1 = _get(r_nf, g0), _get(r_nf, g1)
    for a in range(nr):
        q = 2 * (g0 * nr + a)
        w = np.int64(_get(r_wl, q))
        r = _ranges(r_range, r_cr, 6 * (g0 * nr + a), a)
        b0 = off0 + w0 * 3 * w
        u0, u1, u2 = _key(r_stream, b0, w, r)
        L0 = _largest(mode, r_wl, largest_key, q, i0, a, nr)
        if same:
            v0, v1, v2 = _key(r_stream, b0 + 3 * w, w, r)
            L1 = L0 if mode != SMALLEST_THREE else _largest(mode, r_wl, largest_key, q, i1, a, nr)
        else:
            p = 2 * (g1 * nr + a)
            v = np.int64(_get(r_wl, p))
            v0, v1, v2 = _key(r_stream, off1 + w1 * 3 * v, v, _ranges(r_range, r_cr, 6 * (g1 * nr + a), a))
            L1 = _largest(mode, r_wl, largest_key, p, i1, a, nr)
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
                _set(Q, q + a, x & m)
                _set(Q, q + LANES + a, (x >> uw) & m)
                _set(Q, q + 2 * LANES + a, (x >> (uw + uw)) & m)
                _set(Q, q + 3 * LANES + a, y & m)
                _set(Q, q + 4 * LANES + a, (y >> uw) & m)
                _set(Q, q + 5 * LANES + a, (y >> (uw + uw)) & m)
            else:
                q0, q1, q2 = _q3(stream, b, w)
                q3, q4, q5 = _q3(stream, b + 3 * w, w)
                _set(Q, q + a, q0)
                _set(Q, q + LANES + a, q1)
                _set(Q, q + 2 * LANES + a, q2)
                _set(Q, q + 3 * LANES + a, q3)
                _set(Q, q + 4 * LANES + a, q4)
                _set(Q, q + 5 * LANES + a, q5)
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
            _set(Q, q + a, q0)
            _set(Q, q + LANES + a, q1)
            _set(Q, q + 2 * LANES + a, q2)
            _set(Q, q + 3 * LANES + a, q3)
            _set(Q, q + 4 * LANES + a, q4)
            _set(Q, q + 5 * LANES + a, q5)
            _set(INV, 2 * blk * LANES + a, _get(INV_LEVELS, w))
            _set(INV, 2 * blk * LANES + LANES + a, _get(INV_LEVELS, v))
            off0 += step0 * w
            off1 += step1 * v


@_jit
def sample_packed(times, time_bits, loop, duration, cursor, rows, J, kt, fps, every_frame, seg_starts, seg_shift,
                  t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl, t_range, t_cr, t_nf,
                  r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr, r_nf,
                  mode, largest_key, r_seg_t, r_clip_t,
                  s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off, s_wl, s_range, s_cr, s_nf,
                  oT, oR, oS):
    """Sample N clip-local times (seconds; wrapped into [0, duration] when ``loop``, else clamped,
    as ``clip.wrap_time``) into oT, oR, oS: flat views of (M, J, 3), (M, J, 4), (M, J, 3) float32
    arrays, sample n into row ``rows[n]`` (``rows`` empty: row n). ``cursor`` (N,) holds each
    slot's last key interval and is updated (playing forward finds the next interval without a
    search). Returns 0, or before writing anything 1 when a time is NaN or inf (``time_bits``:
    the times' bits as int64, a check fast-math cannot drop), 2 when a row is out of range."""
    N = times.shape[0]
    K = kt.shape[0]
    G = seg_starts.shape[0] - 1
    M = oT.shape[0] // max(3 * J, 1)
    by_row = rows.shape[0] > 0
    for n in range(N):
        if (_get(time_bits, n) >> 52) & 0x7FF == 0x7FF:
            return 1
        if by_row and (_get(rows, n) < 0 or _get(rows, n) >= M):
            return 2
    if not by_row and N > M:
        return 2
    span = max(duration, 0.0)
    last = max(K - 2, 0)
    nr = r_anim.shape[0]
    tmp = np.empty(4, np.float32)
    nb_ = r_clip_t.shape[0] // (6 * LANES)   # blocks of LANES rotation tracks (the last one padded)
    Q = np.zeros(6 * LANES * nb_, np.int32)
    INV = np.zeros(2 * LANES * nb_)
    AB = np.zeros(9 * LANES * nb_, np.float32)
    Rb = np.zeros(4 * LANES * nb_, np.float32)
    for m in range(N):
        t = _get(times, m)
        if loop:
            if not (0.0 < t < duration):        # (inside: t % duration is t; no fmod call)
                t = t % duration if duration > 0 else 0.0
        else:
            t = min(max(t, 0.0), span)
        n = _get(rows, m) if by_row else m          # the output row
        if every_frame:                  # no key dropped: the interval is arithmetic
            i0 = min(max(np.int64(t * fps), 0), last)
        else:
            i0 = _find_key(kt, t, cursor[m], last)
        cursor[m] = i0
        i1 = min(i0 + 1, K - 1)
        k0, k1 = _get(kt, i0), _get(kt, i1)
        alpha = 1.0 if K > 1 else 0.0     # two keys at one time (a step): the later key
        if k1 > k0:
            alpha = min(max((t - k0) / (k1 - k0), 0.0), 1.0)
        a32 = np.float32(alpha)
        if seg_shift >= 0:               # segments of 2^shift keys (the last one may be shorter)
            g0 = min(i0 >> seg_shift, G - 1)
        else:
            g0 = _last_at_most(seg_starts, i0, G - 1)
        g1 = g0 if i1 < _get(seg_starts, g0 + 1) else g0 + 1
        same = g1 == g0 and i1 == i0 + 1
        w0, w1 = i0 - _get(seg_starts, g0), i1 - _get(seg_starts, g1)
        row = n * J * 4
        _fixed(t_fixed_j, t_fixed, oT, n * J * 3)       # constant and identity tracks first
        _fixed(s_fixed_j, s_fixed, oS, n * J * 3)
        _fixed(r_fixed_j, r_fixed, oR, row)
        _vectors(t_stream, t_seg_off, t_wl, t_range, t_cr, t_anim, t_nf, g0, w0, g1, w1, same, a32, oT, n * J * 3)
        _vectors(s_stream, s_seg_off, s_wl, s_range, s_cr, s_anim, s_nf, g0, w0, g1, w1, same, a32, oS, n * J * 3)
        if same and mode != SMALLEST_THREE:
            # both keys in one segment, packed alike (the usual case): read every track's
            # quantized components (scalar: a running bit offset), then dequantize, rebuild and
            # slerp them all in vector loops, and put each in its slots
            if (_get(r_seg_off, g0 + 1) >> 3) + 8 <= r_stream.shape[0]:      # no load past the end
                _read_keys(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, nr, nb_, Q, INV, True)
            else:
                _read_keys(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, nr, nb_, Q, INV, False)
            far = 0
            for blk in range(nb_):
                ps, pc, pq = (g0 * nb_ + blk) * 8 * LANES, blk * 6 * LANES, blk * 9 * LANES
                f, over = _keys_vec(r_seg_t, ps, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, False)
                if over:
                    f, over = _keys_vec(r_seg_t, ps, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, True)
                far |= f
            for blk in range(nb_):
                _slerp_vec(AB, blk * 9 * LANES, a32, far == 0, Rb, blk * 4 * LANES, r_seg_t, (g0 * nb_ + blk) * 8 * LANES)
            for a in range(nr):                 # each track's slot-ordered quaternion to its joint
                _copy4(oR, row + 4 * _get(r_anim, a), Rb, 4 * a)
        elif g1 == g0 + 1 and mode != SMALLEST_THREE:
            # keys in two segments (one interval in 16): the same vector loops, each key read and
            # dequantized with its own segment's widths and ranges
            _read_keys_cross(r_stream, r_seg_off, r_nf, r_seg_t, g0, w0, g1, w1, nr, nb_, Q, INV)
            far = 0
            for blk in range(nb_):
                ps, pc, pq = (g0 * nb_ + blk) * 8 * LANES, blk * 6 * LANES, blk * 9 * LANES
                p1 = (g1 * nb_ + blk) * 8 * LANES
                f, over = _keys_vec_cross(r_seg_t, ps, p1, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, False)
                if over:
                    f, over = _keys_vec_cross(r_seg_t, ps, p1, r_clip_t, pc, Q, pc, INV, 2 * blk * LANES, AB, pq, True)
                far |= f
            for blk in range(nb_):
                _slerp_vec(AB, blk * 9 * LANES, a32, far == 0, Rb, blk * 4 * LANES, r_seg_t, (g0 * nb_ + blk) * 8 * LANES)
            for a in range(nr):
                _copy4(oR, row + 4 * _get(r_anim, a), Rb, 4 * a)
        else:
            _rotations_general(r_stream, r_seg_off, r_wl, r_range, r_cr, r_anim, r_nf, mode, largest_key,
                               g0, w0, i0, g1, w1, i1, same, a32, oR, row, tmp)
    return 0


_par = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", parallel=True)


@_par
def sample_packed_par(nb_, times, time_bits, loop, duration, cursor, rows, J, kt, fps, every_frame, seg_starts,
                      seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl, t_range, t_cr, t_nf,
                      r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr, r_nf,
                      mode, largest_key, r_seg_t, r_clip_t,
                      s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off, s_wl, s_range, s_cr, s_nf,
                      oT, oR, oS):
    """:func:`sample_packed` over ``nb_`` blocks of the samples, one thread each (the same code per
    sample, so the same results); the inputs are checked first, nothing is written on an error."""
    N = times.shape[0]
    M = oT.shape[0] // max(3 * J, 1)
    by_row = rows.shape[0] > 0
    for n in range(N):
        if (_get(time_bits, n) >> 52) & 0x7FF == 0x7FF:
            return 1
        if by_row and (_get(rows, n) < 0 or _get(rows, n) >= M):
            return 2
    if not by_row and N > M:
        return 2
    step = (N + nb_ - 1) // nb_
    for b in nb.prange(nb_):
        lo = b * step
        hi = min(lo + step, N)
        if by_row:        # each block's rows of the whole output
            sample_packed(times[lo:hi], time_bits[lo:hi], loop, duration, cursor[lo:hi], rows[lo:hi], J, kt, fps,
                          every_frame, seg_starts, seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl,
                          t_range, t_cr, t_nf, r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr,
                          r_nf, mode, largest_key, r_seg_t, r_clip_t, s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off,
                          s_wl, s_range, s_cr, s_nf, oT, oR, oS)
        else:             # each block's slice of the output
            sample_packed(times[lo:hi], time_bits[lo:hi], loop, duration, cursor[lo:hi], rows, J, kt, fps,
                          every_frame, seg_starts, seg_shift, t_fixed_j, t_fixed, t_anim, t_stream, t_seg_off, t_wl,
                          t_range, t_cr, t_nf, r_fixed_j, r_fixed, r_anim, r_stream, r_seg_off, r_wl, r_range, r_cr,
                          r_nf, mode, largest_key, r_seg_t, r_clip_t, s_fixed_j, s_fixed, s_anim, s_stream, s_seg_off,
                          s_wl, s_range, s_cr, s_nf, oT[lo * 3 * J:hi * 3 * J], oR[lo * 4 * J:hi * 4 * J],
                          oS[lo * 3 * J:hi * 3 * J])
    return 0


@_inline
def _fixed(fixed_j, template, out, row):
    """The constant and identity tracks of one sample: its whole row from ``template`` (every
    joint's value, the animated ones overwritten after), one vector copy instead of a store per
    component; nothing when every track is animated."""
    if fixed_j.shape[0] > 0:
        for i in range(template.shape[0]):
            _set(out, row + i, _get(template, i))


@_inline
def _find_key(kt, t, guess, last):
    """Index i of the key interval [kt[i], kt[i+1]) holding t (the last one ends at the clip end),
    starting from a cached guess: that interval, or the next one when playing forward, else a
    binary search."""
    i = min(max(guess, 0), last)
    if kt[i] <= t and (i == last or t < kt[i + 1]):
        return i
    if i < last and kt[i + 1] <= t and (i + 1 == last or t < kt[i + 2]):
        return i + 1
    return _last_at_most(kt, t, last)


@_inline
def _last_at_most(a, x, hi):
    """Largest i in [0, hi] with a[i] <= x (a non-decreasing; 0 when none): a binary search whose
    steps compile to conditional moves (no branch to mispredict at random times)."""
    base = 0
    n = hi + 1
    while n > 1:
        half = n >> 1
        base = base + half if _get(a, base + half) <= x else base
        n -= half
    return base


def _stream(raw):
    """A bit stream as the sampler reads it: the file's own bytes, or a zero-padded copy of a stream
    under 8 bytes (``_word`` loads 8)."""
    raw = np.ascontiguousarray(raw, np.uint8).ravel()
    return raw if len(raw) >= 8 else _padded(raw, 8)


def _padded(raw, nbytes=0):
    """A uint8 copy of ``raw`` with PAD zero bytes after it (and at least ``nbytes`` before them)."""
    raw = np.asarray(raw, np.uint8).ravel()
    out = np.zeros(max(len(raw), nbytes) + PAD, np.uint8)
    out[:len(raw)] = raw
    return out


class PackedTables:
    """The small per-clip tables the packed sampler needs beside the clip's stored arrays."""

    def __init__(self, clip):
        from .bits import unpack_bits
        d = clip.data
        J = clip.num_joints
        self.kt = np.ascontiguousarray(clip.key_times(), np.float64)
        self.fps = float(clip.fps)
        # every key kept on a uniform grid: the interval is arithmetic; else the cursor / binary search
        self.every_frame = len(clip.keys) == clip.num_frames and clip.uniform
        self.seg_starts = np.asarray(d["seg_starts"], np.int64)
        G = len(self.seg_starts) - 1
        nf = np.diff(self.seg_starts)
        S = int(nf[0]) if G else 1
        regular = S > 0 and S & (S - 1) == 0 and np.array_equal(self.seg_starts[:-1], np.arange(G) * S)
        self.seg_shift = S.bit_length() - 1 if regular else -1
        identity = {"t": (0, 0, 0), "r": (0, 0, 0, 1), "s": (1, 1, 1)}
        packing = clip.meta.get("packing", "drop_w")
        self.mode = {"drop_w": DROP_W, "smallest_three": SMALLEST_THREE, "segment_largest": SEGMENT_LARGEST}[packing]
        raw_largest = np.asarray(d.get("r_largest", np.zeros(0, np.uint8)), np.uint8)
        self.kinds = {}
        self.templates = {}        # per kind (J C,): the constant tracks' values, 0 elsewhere
        for kind in ("t", "r", "s"):
            state = np.asarray(d[f"{kind}_const_mask"])
            C = 4 if kind == "r" else 3
            fixed = np.zeros((J, C), np.float32)
            fixed[state == 1] = np.asarray(d[f"{kind}_const"], np.float32)
            fixed[state == 2] = identity[kind]
            fixed_j = np.nonzero(state != 0)[0].astype(np.int64)
            self.templates[kind] = np.where((state != 0)[:, None], fixed, np.float32(0)).astype(np.float32).ravel()
            anim = np.nonzero(state == 0)[0].astype(np.int64)
            na = len(anim)
            wl = np.zeros((G, na, 2), np.uint8)          # bits per component, rebuilt component
            wl[..., 0] = clip.bits(kind)
            if kind == "r" and self.mode == SEGMENT_LARGEST:
                wl[..., 1] = unpack_bits(raw_largest, 2, G * na).reshape(G, na)
            elif kind == "r":
                wl[..., 1] = 3             # drop_w: always w (smallest_three: per key, not read from here)
            seg_bits = (wl[..., 0].astype(np.int64) * 3 * nf[:, None]).sum(1)
            seg_off = np.concatenate([[0], np.cumsum(seg_bits)]).astype(np.int64)
            cr = np.concatenate([np.asarray(d[f"{kind}_clip_min"], np.float64).reshape(na, 3),
                                 np.asarray(d[f"{kind}_clip_ext"], np.float64).reshape(na, 3)], 1)
            self.kinds[kind] = (fixed_j, np.ascontiguousarray(fixed[fixed_j]).ravel(), anim,
                                _stream(d[f"{kind}_stream"]), seg_off, wl.ravel(),
                                np.ascontiguousarray(d[f"{kind}_seg_range"], np.uint8).ravel(), cr.ravel(), nf)
        self.largest_key = _padded(raw_largest if self.mode == SMALLEST_THREE else np.zeros(0, np.uint8))
        # rotations, per segment and block of LANES tracks (the last block padded), as rows: the
        # 8-bit min and extent of the three components, the bit width, the rebuilt component
        # (G, blocks, 8, LANES); and the clip ranges (blocks, 6, LANES): what the vector loops read
        _, _, anim, _, _, wl, rng_, cr, _ = self.kinds["r"]
        na = len(anim)
        nb_ = max((na + LANES - 1) // LANES, 1)
        seg_t = np.zeros((G, 8, nb_ * LANES), np.uint8)
        seg_t[:, :6, :na] = rng_.reshape(G, na, 6).transpose(0, 2, 1)
        seg_t[:, 6:, :na] = wl.reshape(G, na, 2).transpose(0, 2, 1)
        clip_t = np.zeros((6, nb_ * LANES))
        clip_t[:, :na] = cr.reshape(na, 6).T
        self.r_seg_t = np.ascontiguousarray(seg_t.reshape(G, 8, nb_, LANES).transpose(0, 2, 1, 3)).ravel()
        self.r_clip_t = np.ascontiguousarray(clip_t.reshape(6, nb_, LANES).transpose(1, 0, 2)).ravel()
        # the kernel's arguments per kind: the constant tracks' joints, the template, the rest
        self._t, self._r, self._s = (self.kinds[k][:1] + (self.templates[k],) + self.kinds[k][2:] for k in "trs")
        stored = [np.asarray(v) for v in d.values() if isinstance(v, np.ndarray)]
        mine = [self.kt, self.seg_starts, self.largest_key, self.r_seg_t, self.r_clip_t, *self.templates.values()] + \
            [a for k in self.kinds.values() for a in k]
        self._nbytes = int(sum(a.nbytes for a in mine if not any(np.shares_memory(a, b) for b in stored)))

    def nbytes(self) -> int:
        """Bytes held by these tables beside the clip's stored arrays (which they read in place)."""
        return self._nbytes

    def sample(self, times, loop, duration, cursor, rows, out):
        """See :func:`sample_packed` (``times`` float64 C-contiguous (N,), ``rows`` int64 (N,) or
        empty, ``out`` three C-contiguous float32 arrays); returns its code."""
        from ..runtime._parallel_kernels import _blocks
        k = _blocks(len(times))
        fn = sample_packed if k == 0 else functools.partial(sample_packed_par, k)
        return fn(times, times.view(np.int64), bool(loop), float(duration), cursor, rows,
                             out[0].shape[1], self.kt, self.fps, self.every_frame, self.seg_starts, self.seg_shift,
                             *self._t, *self._r, self.mode, self.largest_key, self.r_seg_t, self.r_clip_t, *self._s,
                             out[0].reshape(-1), out[1].reshape(-1), out[2].reshape(-1))
