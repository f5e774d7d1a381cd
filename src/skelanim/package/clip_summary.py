"""What a compressed clip (CLPZ chunk) holds, read from its header alone: no decoding, no Numba.

``skelanim info`` prints a compressed clip's timing, kept keys, size and packing. Building a
:class:`~skelanim.compress.CompressedClip` for that validates every bit-width table with a Numba
kernel (~1 s of import and cache load in a fresh process); this reads the version-2 header and
the sections with the codec's own reader (:mod:`skelanim.compress.layout`, NumPy only); it checks the tables against each other in
NumPy as strictly as ``CompressedClip.validate`` does (section lengths, key and segment tables,
track masks, bit widths against stream lengths). Anything else (a version-1 payload, a header this
reader does not know, any inconsistency) returns None and the caller loads the clip in full, which
reports the damage in its own words: a newer header costs time, never a wrong line.
``tests/test_info_fast.py`` checks every field against the decoded clip.
"""
from __future__ import annotations


import numpy as np

from ..compress.layout import MAGIC_V2, unpack_header, unpack_sections
from ..errors import CompressionError, FormatError

MAX_BITS = 24                                      # compress.bits.MAX_BITS (that module loads Numba)


class ClipSummary:
    """A compressed clip as ``info`` sees it: ``name``, ``num_joints`` and ``info`` (the dict
    :func:`skelanim.info.clip_info` gives for the decoded clip). Stands in for the clip in an
    Asset that is only described, never sampled."""

    def __init__(self, name, num_joints, info):
        self.name, self.num_joints, self.info = name, int(num_joints), info


def summarize_compressed(name, payload) -> ClipSummary | None:
    """The summary of a CLPZ payload, or None where only a full load can tell (version 1, an
    unknown flag or section count, anything inconsistent)."""
    buf = np.frombuffer(payload, np.uint8)
    if bytes(buf[:4]) != MAGIC_V2:
        return None
    try:
        fps, nf, nj, meta, sizes, blob = unpack_header(name, payload)
        d = unpack_sections(blob, sizes)
    except (CompressionError, FormatError):
        return None
    try:
        packing, thr = meta["packing"], meta.get("threshold_deg")
        if nf < 1 or not fps > 0 or not _consistent(d, nf, nj, packing):
            return None
        ft = d.get("frame_times_f4") if d.get("frame_times_f4") is not None else d.get("frame_times_f8")
        times = None if ft is None else np.asarray(ft, np.float64)
        mw = 0 if d.get("morph_weights") is None else d["morph_weights"].size
    except (ValueError, IndexError, TypeError, UnicodeDecodeError):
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
                       "packing": packing, "threshold_deg": thr}
    return ClipSummary(name, nj, d)


def _unpack(stream, width, count):
    """``count`` fixed-width little-bit-order values (compress.bits.unpack_bits), or None when the
    stream is too short."""
    if len(stream) * 8 < width * count:
        return None
    bits = np.unpackbits(np.asarray(stream, np.uint8), bitorder="little")[:width * count]
    return bits.reshape(count, width).astype(np.int64) @ (1 << np.arange(width))


def _consistent(d, F, J, packing) -> bool:
    """Whether the tables agree with each other: every check of the CompressedClip constructor and
    ``validate`` (keys, key times, morph weights, segments, masks, constants, ranges, bit widths,
    stream lengths, rotation component indices)."""
    k = np.asarray(d["keys"], np.int64)
    if len(k) == 0:
        k = np.arange(F)
    if F < 1 or k[0] != 0 or k[-1] != F - 1 or (np.diff(k) <= 0).any():
        return False
    for key in ("frame_times_f4", "frame_times_f8"):
        ft = d.get(key)
        if ft is not None:
            ft = np.asarray(ft, np.float64)
            if (ft.shape != (F,) or not np.isfinite(ft).all() or ft[0] != 0 or (np.diff(ft) < 0).any()
                    or (F > 2 and (ft[2:] == ft[:-2]).any())):
                return False
    mw = d.get("morph_weights")
    if mw is not None and (mw.size % F or not np.isfinite(mw).all()):
        return False
    K = len(k)
    seg = np.asarray(d["seg_starts"], np.int64)
    if len(seg) < 2 or seg[0] != 0 or seg[-1] != K or (np.diff(seg) <= 0).any():
        return False
    G, nf = len(seg) - 1, np.diff(seg)
    for kind in "trs":
        state = np.asarray(d[f"{kind}_const_mask"])
        if state.shape != (J,) or state.max(initial=0) > 2:
            return False
        na = int((state == 0).sum())
        const = np.asarray(d[f"{kind}_const"])
        if const.shape != (int((state == 1).sum()), 4 if kind == "r" else 3) or not np.isfinite(const).all():
            return False
        cmin, cext = np.asarray(d[f"{kind}_clip_min"]), np.asarray(d[f"{kind}_clip_ext"])
        if (cmin.shape != (na, 3) or cext.shape != (na, 3) or np.asarray(d[f"{kind}_seg_range"]).shape != (G, na, 6)
                or not (np.isfinite(cmin).all() and np.isfinite(cext).all())):
            return False
        bits = _unpack(d[f"{kind}_bits"], 5, G * na)
        if bits is None or (bits.size and bits.max() > MAX_BITS):
            return False
        if int((bits.reshape(G, na) * 3 * nf[:, None]).sum()) > 8 * len(d[f"{kind}_stream"]):
            return False
    na = int((np.asarray(d["r_const_mask"]) == 0).sum())
    want = {"drop_w": 0, "smallest_three": K * na, "segment_largest": G * na}.get(packing)
    return want is not None and 8 * len(d["r_largest"]) >= 2 * want
