"""Sampling a compressed clip straight from its packed bit streams (no decoded copy of the keys).

For each sample: the key interval around its time (arithmetic when every frame is kept, else the
slot's cursor, then a branch-free binary search: ``_key_search``) and its segment (a shift:
segments are 16 keys). Constant and identity tracks come first, the sample's whole row copied from
a template. Rotation tracks go in blocks of LANES (``_rotation_blocks``): a scalar pass reads every
track's two keys (one unaligned 64-bit load per key: three components of up to 19 bits; wider ones
one load each, ``_bit_reads``) and looks up 1 / (2^w − 1), then branch-free loops over the block
dequantize them (float64, through the clip and segment ranges), rebuild the fourth component and
slerp (the runtime's polynomial slerp, in the packed component order: slerp does not care),
several tracks per vector instruction, ending with the components moved to their slots by selects;
a last pass copies each track's quaternion to its joint (one 16-byte move). Keys in two segments
take the same loops, each key with its own segment's widths and ranges. Smallest-three packing (a
packing per key) and the translation and scale tracks go one track at a time (``_per_track``,
``_dequantize``). The arithmetic is the decoder's (``CompressedClip.decode_keys``) but for the
rebuilt component's square root (float32 within a segment) and the order of sums: rotations agree
within 2e-7, translations and scales exactly. The kernels: ``_packed_kernel``; raw array access:
``_intrinsics``. This module keeps the tables and the entry point (every name above is importable
from here, as before the split).

Memory kept beside the file's own arrays (the streams and ranges are read where they are): per
track kind the segments' bit offsets (G + 1 int64), the bit widths and
rebuilt-component indices unpacked to bytes (G × Ja × 2), the constant tracks as float32 (and as a
row template, J × 3 or 4 floats), and for the rotation blocks the segment ranges, widths and
packings as rows (G × 8 bytes per track, the last block padded to LANES tracks). The unaligned
loads read the stream as little-endian words (x86, ARM).

With ``skelanim.threads`` > 1 and enough samples (``_parallel_kernels._blocks``), contiguous blocks
of the samples go to the threads, each through the one-thread kernel: the same poses bit for bit.
"""
from __future__ import annotations

import functools

import numpy as np

# the sampler's pieces, one concept per module (every name is still importable from here)
from ._bit_reads import PAD, WIDE, _bits, _padded, _q3, _stream, _word  # noqa: F401
from ._dequantize import (DROP_W, HALF, INV255, INV_LEVELS, OTHERS, SEGMENT_LARGEST, SMALLEST_THREE,  # noqa: F401
                          _key, _largest, _quat, _ranges)
from ._intrinsics import _copy4, _get, _load_u64, _set  # noqa: F401
from ._key_search import _find_key, _last_at_most  # noqa: F401
from ._packed_kernel import _fixed, sample_packed, sample_packed_par  # noqa: F401
from ._per_track import _rotations_general, _vectors  # noqa: F401
from ._rotation_blocks import (LANE_BITS, LANES, NEAR, ONE, _keys_vec, _keys_vec_cross, _read_keys,  # noqa: F401
                               _read_keys_cross, _sel, _slerp_vec)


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
