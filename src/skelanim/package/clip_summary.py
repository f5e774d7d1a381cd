"""What a compressed clip (CLPZ chunk) holds, read from its header alone: no decoding, no Numba.

``skelanim info`` prints a compressed clip's timing, kept keys, size and packing. Building a
:class:`~skelanim.compress.CompressedClip` for that validates every bit-width table with a Numba
kernel (~1 s of import and cache load in a fresh process); this reads the version-2 header
(``compress.clip.pack_header``: magic, packing, flags, fps, threshold, varint counts, section sizes)
and, when the clip has them, its key-time section; it checks the tables against each other in
NumPy as strictly as ``CompressedClip.validate`` does (section lengths, key and segment tables,
track masks, bit widths against stream lengths). Anything else (a version-1 payload, a header this
reader does not know, any inconsistency) returns None and the caller loads the clip in full, which
reports the damage in its own words: a newer header costs time, never a wrong line.
``tests/test_info_fast.py`` checks every field against the decoded clip.
"""
from __future__ import annotations

import json

import numpy as np

MAGIC_V2 = b"\xffCZ2"                              # compress.clip.MAGIC_V2
PACKINGS = ("drop_w", "smallest_three", "segment_largest")
MAX_BITS = 24                                      # compress.bits.MAX_BITS
# the sections of the blob after the header, as compress.clip.SECTIONS then EXTRA_SECTIONS:
# (name, dtype, shape; -1 from the count, "G" the number of segments)
SECTIONS = [("keys", "<u4", (-1,)), ("seg_starts", "<u4", (-1,))]
for _k in "trs":
    SECTIONS += [(f"{_k}_const_mask", "|u1", (-1,)), (f"{_k}_const", "<f4", (-1, 4 if _k == "r" else 3))]
    if _k == "r":
        SECTIONS.append(("r_largest", "|u1", (-1,)))
    SECTIONS += [(f"{_k}_clip_min", "<f4", (-1, 3)), (f"{_k}_clip_ext", "<f4", (-1, 3)),
                 (f"{_k}_seg_range", "|u1", ("G", -1, 6)), (f"{_k}_bits", "|u1", (-1,)), (f"{_k}_stream", "|u1", (-1,))]
EXTRA_SECTIONS = [("frame_times_f4", "<f4", (-1,)), ("frame_times_f8", "<f8", (-1,)), ("morph_weights", "<f4", (-1,))]
ITEMSIZES = [np.dtype(dt).itemsize for _, dt, _ in SECTIONS]
EXTRA_ITEMSIZES = [np.dtype(dt).itemsize for _, dt, _ in EXTRA_SECTIONS]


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
        if not isinstance(extra, dict):
            return None
        packing = PACKINGS[code] if code < len(PACKINGS) else extra.get("packing")
        if packing is None or nf < 1 or not fps > 0:
            return None
        d = _sections(buf[off:], sizes)
        if d is None or not _consistent(d, nf, nj, packing):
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
                       "packing": packing, "threshold_deg": thr if thr is not None else extra.get("threshold_deg")}
    return ClipSummary(name, nj, d)


def _sections(blob, sizes):
    """The section arrays of the blob (as ``compress.clip.unpack_sections``), or None when the
    lengths do not add up."""
    out, off, G = {}, 0, None
    for (name, dt, shape), n in zip(SECTIONS + EXTRA_SECTIONS, sizes):
        nb = n * np.dtype(dt).itemsize
        if off + nb > len(blob):
            return None
        a = blob[off:off + nb].view(dt)
        off += nb + (-nb) % 4
        if name == "seg_starts":
            G = n - 1
        if name in ("frame_times_f4", "frame_times_f8", "morph_weights"):
            out[name] = a if n else None
            continue
        shape = tuple(G if x == "G" else x for x in shape)
        inner = -int(np.prod(shape, dtype=np.int64))
        if inner <= 0 or n % inner:
            return None
        out[name] = a.reshape(shape)
    return out if off == len(blob) else None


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
