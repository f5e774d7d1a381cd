"""Compressed clips for the GPU: the CLPZ bit streams and their small tables in one uint32 buffer
that ``shaders/packed.glsl`` samples directly (no dense frames uploaded for them).

Layout of the buffer (offsets in 32-bit words; floats and doubles by their bits):

- per clip of the bank, a header of HEADER words at ``HEADER * clip``: flags (bit 0 packed, bit 1
  every frame kept, bits 8–15 rotation packing, bits 16–23 segment shift + 1 or 0), kept keys K,
  segments G, and the offsets of the clip's key times (K doubles), segment starts (G + 1), joint
  table (3 per joint: t / r / s track record or 0xFFFFFFFF), constant values (10 per joint: T, R,
  S), per-key rebuilt-component bits (smallest-three), then fps (a double) and the row shift that
  maps the bank's frame rows to the dense T / R / S buffers (dense clips only);
- per animated track a record of TRACK words: clip min (3 floats), clip extent (3 floats), the
  first of its per-segment records, its stream's first word, its index among its kind's tracks
  and their count;
- per (track, segment) 3 words: the block's bit offset in the stream, the 8-bit segment min of
  the three components and the bit width, the 8-bit extents and the rebuilt component;
- the bit streams (little bit order in little-endian words), each followed by a zero word.
"""
from __future__ import annotations

import numpy as np

HEADER = 12
TRACK = 10
NONE = 0xFFFFFFFF


def _f32_bits(x):
    return np.asarray(x, np.float32).view(np.uint32)


def _f64_words(x):
    return np.asarray(x, np.float64).reshape(-1).view(np.uint32)


def packed_buffer(clips, dense_shift):
    """The uint32 buffer for a bank's clips: compressed ones (CompressedClip) packed, None for the
    others, a header only (``dense_shift[c]``: add to the bank's frame row to get the dense
    buffers' row)."""
    from ..compress._sampler import SMALLEST_THREE, PackedTables
    C = len(clips)
    words = [np.zeros(HEADER * C, np.uint32)]
    size = HEADER * C
    head = words[0]

    def put(a):
        """Append uint32 words; returns their offset."""
        nonlocal size
        a = np.ascontiguousarray(a)
        assert a.dtype == np.uint32
        a = a.reshape(-1)
        off = size
        words.append(a)
        size += len(a)
        return off

    for c, clip in enumerate(clips):
        h = head[HEADER * c:HEADER * (c + 1)]
        h[11] = np.int32(dense_shift[c]).view(np.uint32)
        if clip is None:                            # a dense clip: its frames are in the T / R / S buffers
            continue
        tb = PackedTables(clip)
        J = clip.num_joints
        G = len(tb.seg_starts) - 1
        K = len(tb.kt)
        mode = tb.mode
        h[0] = 1 | (2 * int(tb.every_frame)) | (mode << 8) | ((tb.seg_shift + 1) << 16)
        h[1], h[2] = K, G
        h[3] = put(_f64_words(tb.kt))
        h[4] = put(tb.seg_starts.astype(np.uint32))
        joint = np.full((J, 3), NONE, np.uint32)
        fixed = np.zeros((J, 10), np.float32)
        fixed[:, 3:7] = (0, 0, 0, 1)
        fixed[:, 7:10] = 1
        nf = np.diff(tb.seg_starts)
        d = clip.data
        raw_largest = np.asarray(d.get("r_largest", np.zeros(0, np.uint8)), np.uint8)
        tracks, recs, streams = [], [], []
        for kind, (k0, C4) in zip("trs", ((0, 3), (3, 4), (7, 3))):
            fixed_j, fixed_v, anim, stream, seg_off, wl, rng_, cr, _ = tb.kinds[kind]
            fixed[fixed_j, k0:k0 + C4] = fixed_v.reshape(-1, C4)
            na = len(anim)
            if not na:
                continue
            wl = wl.reshape(G, na, 2)
            rng_ = rng_.reshape(G, na, 6).astype(np.uint32)
            bits = wl[..., 0].astype(np.int64)
            # bit offset of each (segment, track) block: the segment's, then the tracks before it
            block = seg_off[:-1, None] + np.cumsum(bits * 3 * nf[:, None], 1) - bits * 3 * nf[:, None]
            L = wl[..., 1].astype(np.uint32)
            rec = np.stack([block.astype(np.uint32),
                            rng_[..., 0] | (rng_[..., 1] << 8) | (rng_[..., 2] << 16) | (bits.astype(np.uint32) << 24),
                            rng_[..., 3] | (rng_[..., 4] << 8) | (rng_[..., 5] << 16) | (L << 24)], -1)   # (G, na, 3)
            raw = np.asarray(d[f"{kind}_stream"], np.uint8)
            sw = np.zeros((len(raw) + 3) // 4 + 1, np.uint32)
            sw.view(np.uint8)[:len(raw)] = raw
            cr = cr.reshape(na, 6)
            for a in range(na):                     # offline: a loop over the clip's tracks
                tracks.append((kind, int(anim[a]), cr[a], a, na, len(streams)))
            recs.append(rec.transpose(1, 0, 2))    # (na, G, 3): each track's segments together
            streams.append(sw)
        rec_all = np.concatenate(recs) if recs else np.zeros((0, G, 3), np.uint32)
        rec_off = put(rec_all)
        stream_off = [put(s) for s in streams]
        tr = np.zeros((len(tracks), TRACK), np.uint32)
        for i, (kind, j, cr_a, a, na, si) in enumerate(tracks):
            tr[i, 0:6] = _f32_bits(cr_a)
            tr[i, 6] = rec_off + 3 * G * i
            tr[i, 7] = stream_off[si]
            tr[i, 8], tr[i, 9] = a, na
        tr_off = put(tr)
        for i, (kind, j, *_rest) in enumerate(tracks):
            joint[j, "trs".index(kind)] = tr_off + TRACK * i
        h[5] = put(joint)
        h[6] = put(fixed.view(np.uint32))
        if mode == SMALLEST_THREE:
            lw = np.zeros((len(raw_largest) + 3) // 4 + 1, np.uint32)
            lw.view(np.uint8)[:len(raw_largest)] = raw_largest
            h[7] = put(lw)
        h[8:10] = _f64_words(clip.fps)
    out = np.concatenate(words + [np.zeros(1, np.uint32)])
    return out
