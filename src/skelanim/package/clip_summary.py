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

from ..compress.layout import MAGIC_V2, dense_bytes, frame_table_problem, track_table_problem, unpack_header, unpack_sections
from ..errors import CompressionError, FormatError
from ..resample import key_times_kind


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
         "key_times": key_times_kind(times, fps)}
    if times is not None:
        d["steps"] = int((np.diff(times) == 0).sum())
    d["morph_weights"] = mw // nf
    size = len(buf)
    raw = dense_bytes(nj, nf, times is not None, mw)
    d["compressed"] = {"keys": int(keys), "bytes": size, "raw_bytes": raw, "ratio": round(raw / size, 3),
                       "packing": packing, "threshold_deg": thr}
    return ClipSummary(name, nj, d)


def _consistent(d, F, J, packing) -> bool:
    """Whether the tables agree with each other: the very checks of the CompressedClip constructor
    and ``validate`` (compress.layout's frame and track table checks)."""
    if frame_table_problem(d, F):
        return False
    K = len(d["keys"]) or F
    return track_table_problem(d, K, J, packing) is None
