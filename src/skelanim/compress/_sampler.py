"""Sampling a compressed clip straight from its packed bit streams (no decoded copy of the keys).

For each sample: find the two kept keys around its time (from a cursor cached per sample slot, then
a binary search), find their segments, and for every animated track read the two keys' components
out of the bit stream, dequantize them (clip range, then the segment's 8-bit range), rebuild each
rotation's fourth component, and interpolate (lerp T/S, slerp R). Constant and identity tracks are
copied. The arithmetic is the decoder's (``CompressedClip.decode_keys``), so both paths agree.

Memory kept beside the file's own arrays: per track kind the segments' bit offsets (G + 1 int64),
the bit widths unpacked to bytes (G × Ja) and, for per-segment packings, the rebuilt-component
indices (G × Ja bytes).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit
from ..runtime._numba_kernels import _slerp

_jit = njit(fastmath=True, nogil=True, boundscheck=False)        # skelanim._jit: cached in the user cache folder
_inline = njit(fastmath=True, nogil=True, boundscheck=False, inline="always")

DROP_W, SMALLEST_THREE, SEGMENT_LARGEST = 0, 1, 2
VECTOR = -1         # a translation or scale track: three components, nothing rebuilt


@_inline
def _read(words, off, w):
    """``w`` bits at bit ``off`` of a little-bit-order stream held as little-endian uint32 words
    (with one zero word of padding): two aligned loads, one shift."""
    i = off >> 5
    pair = np.uint64(words[i]) | (np.uint64(words[i + 1]) << np.uint64(32))
    return (pair >> np.uint64(off & 31)) & ((np.uint64(1) << np.uint64(w)) - np.uint64(1))


INV255 = 1.0 / 255.0
OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.int64)
INV_LEVELS = np.array([0.0] + [1.0 / ((1 << w) - 1) for w in range(1, 25)])    # 1 / (2^w - 1)


@_inline
def _range(cmin, cext, smin, sext):
    """Segment range of one component: (lo, ext) from the clip range and the segment's 8-bit range."""
    return cmin + cext * (smin * INV255), cext * (sext * INV255)


@_inline
def _value(stream, off, w, lo, ext, inv_levels):
    if w == 0:
        return lo + 0.5 * ext
    return lo + ext * (np.float64(_read(stream, off, w)) * inv_levels)


@_inline
def _find_key(kt, t, guess):
    """Index i of the key interval [kt[i], kt[i+1]] holding t, starting from a cached guess."""
    K = kt.shape[0]
    last = max(K - 2, 0)
    i = min(max(guess, 0), last)
    if kt[i] <= t and (i == last or t < kt[i + 1]):
        return i
    if i < last and kt[i + 1] <= t and (i + 1 == last or t < kt[i + 2]):    # playing forward
        return i + 1
    return _last_at_most(kt, t, last)


@_inline
def _last_at_most(a, x, hi):
    """Largest i in [0, hi] with a[i] <= x (a increasing; 0 when none): a binary search."""
    lo = 0
    while lo < hi:
        mid = (lo + hi + 1) >> 1
        if a[mid] <= x:
            lo = mid
        else:
            hi = mid - 1
    return lo


@_inline
def _ranges(seg_range, cmin, cext, g, a):
    """(lo, ext) of the three components of track a in segment g, flattened to six values."""
    lo0, e0 = _range(cmin[a, 0], cext[a, 0], np.float64(seg_range[g, a, 0]), np.float64(seg_range[g, a, 3]))
    lo1, e1 = _range(cmin[a, 1], cext[a, 1], np.float64(seg_range[g, a, 1]), np.float64(seg_range[g, a, 4]))
    lo2, e2 = _range(cmin[a, 2], cext[a, 2], np.float64(seg_range[g, a, 2]), np.float64(seg_range[g, a, 5]))
    return lo0, e0, lo1, e1, lo2, e2


@_inline
def _key3(stream, base, w, inv, r):
    """The three components of one key of a track, ``w`` bits each from bit ``base``."""
    return (_value(stream, base, w, r[0], r[1], inv), _value(stream, base + w, w, r[2], r[3], inv),
            _value(stream, base + 2 * w, w, r[4], r[5], inv))


@_inline
def _rebuild(v0, v1, v2, L, out, j):
    """Quaternion from three stored components and the index L of the rebuilt one, normalized."""
    ss = v0 * v0 + v1 * v1 + v2 * v2
    big = math.sqrt(max(0.0, 1.0 - ss))
    # unit length by construction unless rounding pushed a² + b² + c² past 1 (the slerp renormalizes)
    inv_n = 1.0 / math.sqrt(ss) if ss > 1.0 else 1.0
    # the stored components fill the other three slots in order (no branch on L)
    out[j, OTHERS[L, 0]] = v0 * inv_n
    out[j, OTHERS[L, 1]] = v1 * inv_n
    out[j, OTHERS[L, 2]] = v2 * inv_n
    out[j, L] = big * inv_n


@_inline
def _put(v0, v1, v2, mode, largest_seg, largest_key, g, a, k, na, out, j):
    """Store one decoded key: a vector as is, a rotation rebuilt at the packing's index."""
    if mode == VECTOR:
        out[j, 0], out[j, 1], out[j, 2] = v0, v1, v2
        return
    if mode == DROP_W:
        L = 3
    elif mode == SEGMENT_LARGEST:
        L = np.int64(largest_seg[g, a])
    else:
        L = np.int64(_read(largest_key, (k * na + a) * 2, 2))
    _rebuild(v0, v1, v2, L, out, j)


@_inline
def _decode(stream, seg_off, seg_starts, bits, seg_range, cmin, cext, g, k0, k1, same, na, out0, out1, anim,
            mode, largest_seg, largest_key):
    """The animated tracks of one kind at key k0 of segment g into out0[anim[a]], and at k1 into out1
    when ``same`` (k1 in segment g too, the usual case: both keys share the ranges). ``mode`` is
    VECTOR for translations and scales, else the rotation packing."""
    nf = seg_starts[g + 1] - seg_starts[g]
    within = k0 - seg_starts[g]
    off = seg_off[g]
    for a in range(na):
        w = np.int64(bits[g, a])
        inv = INV_LEVELS[w]
        base = off + within * 3 * w
        off += 3 * w * nf
        r = _ranges(seg_range, cmin, cext, g, a)
        j = anim[a]
        v0, v1, v2 = _key3(stream, base, w, inv, r)
        _put(v0, v1, v2, mode, largest_seg, largest_key, g, a, k0, na, out0, j)
        if same:
            v0, v1, v2 = _key3(stream, base + 3 * w, w, inv, r)
            _put(v0, v1, v2, mode, largest_seg, largest_key, g, a, k1, na, out1, j)


@_jit
def sample_packed(times, cursor, kt, fps, every_frame, seg_starts,
                  t_fixed, t_anim, t_stream, t_seg_off, t_bits, t_range, t_min, t_ext,
                  r_fixed, r_anim, r_stream, r_seg_off, r_bits, r_range, r_min, r_ext,
                  mode, largest_seg, largest_key,
                  s_fixed, s_anim, s_stream, s_seg_off, s_bits, s_range, s_min, s_ext,
                  oT, oR, oS):
    """Sample N times (clip-local seconds, already wrapped or clamped) into oT, oR, oS (N, J, ...).
    ``cursor`` (N,) holds each slot's last key interval and is updated."""
    N = times.shape[0]
    J = t_fixed.shape[0]
    K = kt.shape[0]
    T0 = np.empty((J, 3), np.float32)
    T1 = np.empty((J, 3), np.float32)
    R0 = np.empty((J, 4), np.float32)
    R1 = np.empty((J, 4), np.float32)
    S0 = np.empty((J, 3), np.float32)
    S1 = np.empty((J, 3), np.float32)
    for j in range(J):             # constant and identity tracks once; animated ones overwritten
        for c in range(3):
            T0[j, c] = T1[j, c] = t_fixed[j, c]
            S0[j, c] = S1[j, c] = s_fixed[j, c]
        for c in range(4):
            R0[j, c] = R1[j, c] = r_fixed[j, c]
    for n in range(N):
        t = times[n]
        if every_frame:                  # no key dropped: the interval is arithmetic
            i0 = min(max(np.int64(t * fps), 0), max(K - 2, 0))
        else:
            i0 = _find_key(kt, t, cursor[n])
        cursor[n] = i0
        i1 = min(i0 + 1, K - 1)
        span = kt[i1] - kt[i0]
        alpha = 1.0 if K > 1 else 0.0     # two keys at one time (a step at the clip end): the later
        if span > 0:
            alpha = min(max((t - kt[i0]) / span, 0.0), 1.0)
        a32 = np.float32(alpha)
        g0 = _last_at_most(seg_starts, i0, seg_starts.shape[0] - 2)
        g1 = g0 if i1 < seg_starts[g0 + 1] else g0 + 1
        same = g1 == g0 and i1 == i0 + 1
        nt, ns, nr = t_anim.shape[0], s_anim.shape[0], r_anim.shape[0]
        _decode(t_stream, t_seg_off, seg_starts, t_bits, t_range, t_min, t_ext, g0, i0, i1, same, nt, T0, T1, t_anim,
                VECTOR, largest_seg, largest_key)
        _decode(s_stream, s_seg_off, seg_starts, s_bits, s_range, s_min, s_ext, g0, i0, i1, same, ns, S0, S1, s_anim,
                VECTOR, largest_seg, largest_key)
        _decode(r_stream, r_seg_off, seg_starts, r_bits, r_range, r_min, r_ext, g0, i0, i1, same, nr, R0, R1, r_anim,
                mode, largest_seg, largest_key)
        if not same:      # k1 starts the next segment
            _decode(t_stream, t_seg_off, seg_starts, t_bits, t_range, t_min, t_ext, g1, i1, i1, False, nt, T1, T1,
                    t_anim, VECTOR, largest_seg, largest_key)
            _decode(s_stream, s_seg_off, seg_starts, s_bits, s_range, s_min, s_ext, g1, i1, i1, False, ns, S1, S1,
                    s_anim, VECTOR, largest_seg, largest_key)
            _decode(r_stream, r_seg_off, seg_starts, r_bits, r_range, r_min, r_ext, g1, i1, i1, False, nr, R1, R1,
                    r_anim, mode, largest_seg, largest_key)
        for j in range(J):
            for c in range(3):
                t0 = T0[j, c]
                oT[n, j, c] = t0 + (T1[j, c] - t0) * a32
                s0 = S0[j, c]
                oS[n, j, c] = s0 + (S1[j, c] - s0) * a32
            oR[n, j, 0], oR[n, j, 1], oR[n, j, 2], oR[n, j, 3] = _slerp(
                R0[j, 0], R0[j, 1], R0[j, 2], R0[j, 3], R1[j, 0], R1[j, 1], R1[j, 2], R1[j, 3], a32)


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
        identity = {"t": (0, 0, 0), "r": (0, 0, 0, 1), "s": (1, 1, 1)}
        self.kinds = {}
        for kind in ("t", "r", "s"):
            state = np.asarray(d[f"{kind}_const_mask"])
            C = 4 if kind == "r" else 3
            fixed = np.zeros((J, C))
            fixed[state == 1] = np.asarray(d[f"{kind}_const"], np.float64)
            fixed[state == 2] = identity[kind]
            anim = np.nonzero(state == 0)[0].astype(np.int64)
            bits = clip.bits(kind).astype(np.uint8)                       # (G, Ja)
            seg_bits = (bits.astype(np.int64) * 3 * nf[:, None]).sum(1)
            seg_off = np.concatenate([[0], np.cumsum(seg_bits)]).astype(np.int64)
            raw = np.asarray(d[f"{kind}_stream"], np.uint8)
            stream = np.zeros(((len(raw) + 3) // 4 + 1) * 4, np.uint8)       # whole words + a zero word
            stream[:len(raw)] = raw
            stream = stream.view("<u4")
            self.kinds[kind] = (fixed, anim, stream, seg_off, bits,
                                np.ascontiguousarray(d[f"{kind}_seg_range"], np.uint8),
                                np.ascontiguousarray(d[f"{kind}_clip_min"], np.float64),
                                np.ascontiguousarray(d[f"{kind}_clip_ext"], np.float64))
        packing = clip.meta.get("packing", "drop_w")
        na = len(self.kinds["r"][1])
        raw = np.asarray(d.get("r_largest", np.zeros(0, np.uint8)), np.uint8)
        self.mode = {"drop_w": DROP_W, "smallest_three": SMALLEST_THREE, "segment_largest": SEGMENT_LARGEST}[packing]
        self.largest_seg = (unpack_bits(raw, 2, G * na).reshape(G, na).astype(np.uint8)
                            if self.mode == SEGMENT_LARGEST else np.zeros((1, 1), np.uint8))
        words = np.zeros(((len(raw) + 3) // 4 + 1) * 4, np.uint8)
        if self.mode == SMALLEST_THREE:
            words[:len(raw)] = raw
        self.largest_key = words.view("<u4")

    def sample(self, times, cursor, out):
        t, r, s = self.kinds["t"], self.kinds["r"], self.kinds["s"]
        sample_packed(times, cursor, self.kt, self.fps, self.every_frame, self.seg_starts, *t, *r, self.mode, self.largest_seg,
                      self.largest_key, *s, *out)
        return out
