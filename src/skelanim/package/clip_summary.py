"""What a compressed clip (CLPZ chunk) holds, read from its header alone: no decoding, no Numba.

``skelanim info`` prints a compressed clip's timing, kept keys, size and packing. Building a
:class:`~skelanim.compress.CompressedClip` for that validates every bit-width table with a Numba
kernel (~1 s of import and cache load in a fresh process); this reads the version-2 header
(``compress.clip.pack_header``: magic, packing, flags, fps, threshold, varint counts, section sizes)
and, when the clip has them, its key-time section. Anything else (a version-1 payload, a header
this reader does not know) returns None and the caller loads the clip in full, so a newer header
costs time, never a wrong line. ``tests/test_info_fast.py`` checks every field against the
decoded clip.
"""
from __future__ import annotations

import json

import numpy as np

MAGIC_V2 = b"\xffCZ2"                              # compress.clip.MAGIC_V2
PACKINGS = ("drop_w", "smallest_three", "segment_largest")
# bytes per element of each section of the blob after the header (compress.clip.SECTIONS, then
# EXTRA_SECTIONS): keys, seg_starts, then per track kind t / r / s: const_mask, const,
# (r_largest), clip_min, clip_ext, seg_range, bits, stream; then frame_times_f4, _f8, morph_weights
_KIND = [1, 4, 4, 4, 1, 1, 1]
ITEMSIZES = [4, 4] + _KIND + [1, 4, 1, 4, 4, 1, 1, 1] + _KIND
EXTRA_ITEMSIZES = [4, 8, 4]


class ClipSummary:
    """A compressed clip as ``info`` sees it: ``name``, ``num_joints`` and ``info`` (the dict
    :func:`skelanim.info.clip_info` gives for the decoded clip). Stands in for the clip in an
    Asset that is only described, never sampled."""

    def __init__(self, name, num_joints, info):
        self.name, self.num_joints, self.info = name, int(num_joints), info


def _varint(buf, off):
    n = shift = 0
    while True:
        if off >= len(buf) or shift > 63:
            raise ValueError("truncated")
        b = int(buf[off])
        off += 1
        n |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return n, off


def summarize_compressed(name, payload) -> ClipSummary | None:
    """The summary of a CLPZ payload, or None where only a full load can tell (version 1, an
    unknown flag or section count, anything inconsistent)."""
    buf = np.frombuffer(payload, np.uint8)
    try:
        if bytes(buf[:4]) != MAGIC_V2 or len(buf) < 10:
            return None
        code, flags = int(buf[4]), int(buf[5])
        if flags & ~7:
            return None
        off = 6
        fps = float(buf[off:off + 8].view("<f8")[0]) if flags & 1 else float(buf[off:off + 4].view("<f4")[0])
        off += 8 if flags & 1 else 4
        thr = None
        if flags & 2:
            t64 = bool(flags & 4)
            thr = float(buf[off:off + 8].view("<f8")[0]) if t64 else float(buf[off:off + 4].view("<f4")[0])
            off += 8 if t64 else 4
        nf, off = _varint(buf, off)
        nj, off = _varint(buf, off)
        _, off = _varint(buf, off)                     # segment length
        ns, off = _varint(buf, off)
        if ns not in (len(ITEMSIZES), len(ITEMSIZES) + len(EXTRA_ITEMSIZES)):
            return None
        sizes = []
        for _ in range(ns):
            n, off = _varint(buf, off)
            sizes.append(n)
        ne, off = _varint(buf, off)
        extra = json.loads(bytes(buf[off:off + ne]).decode("utf-8")) if ne else {}
        off += ne
        off += (-off) % 4
        packing = PACKINGS[code] if code < len(PACKINGS) else extra.get("packing")
        if not isinstance(extra, dict) or packing is None or nf < 1 or not fps > 0:
            return None
        starts, pos = [], off                          # where each section begins (4-byte aligned)
        for n, size in zip(sizes, ITEMSIZES + EXTRA_ITEMSIZES):
            starts.append(pos)
            pos += n * size + (-(n * size)) % 4
        if pos > len(buf):
            return None
        times = None
        if ns > len(ITEMSIZES):
            k = len(ITEMSIZES)
            for j, dt in ((k, "<f4"), (k + 1, "<f8")):
                if sizes[j]:
                    times = buf[starts[j]:starts[j] + sizes[j] * np.dtype(dt).itemsize].view(dt).astype(np.float64)
            if times is not None and len(times) != nf:
                return None
        mw = sizes[len(ITEMSIZES) + 2] if ns > len(ITEMSIZES) else 0
    except (ValueError, IndexError, UnicodeDecodeError):
        return None
    keys = sizes[0] or nf                              # no key table: every frame kept
    d = {"name": name, "duration": round(float(times[-1]) if times is not None else (nf - 1) / fps, 6),
         "fps": fps, "frames": nf, "kind": "CompressedClip",
         "key_times": "uniform" if times is None else "explicit"}
    if times is not None:
        d["steps"] = int((np.diff(times) == 0).sum())
    d["morph_weights"] = mw // nf
    size = len(buf)
    d["compressed"] = {"keys": int(keys), "bytes": size, "ratio": round(40 * nj * nf / size, 3),
                       "packing": packing, "threshold_deg": thr if thr is not None else extra.get("threshold_deg")}
    return ClipSummary(name, nj, d)
