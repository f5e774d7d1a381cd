"""The CLPZ payload's layout: its version-2 header and its section table (what each byte means;
docs/format.md). NumPy only, no Numba, so that ``skelanim info`` reads a compressed clip's header
(:mod:`skelanim.package.clip_summary`) without the sampler's start-up."""
from __future__ import annotations

import json

import numpy as np

from ..errors import CompressionError, FormatError

# the sections of a CLPZ payload, in order: name, dtype, shape (-1: from the element count,
# "G": the number of segments, len(seg_starts) - 1)
SECTIONS = [("keys", "<u4", (-1,)), ("seg_starts", "<u4", (-1,))]
for _k in ("t", "r", "s"):
    SECTIONS += [(f"{_k}_const_mask", "|u1", (-1,)), (f"{_k}_const", "<f4", (-1, 4 if _k == "r" else 3))]
    if _k == "r":
        SECTIONS.append(("r_largest", "|u1", (-1,)))
    SECTIONS += [(f"{_k}_clip_min", "<f4", (-1, 3)), (f"{_k}_clip_ext", "<f4", (-1, 3)),
                 (f"{_k}_seg_range", "|u1", ("G", -1, 6)), (f"{_k}_bits", "|u1", (-1,)),
                 (f"{_k}_stream", "|u1", (-1,))]
# optional, after the 24 above (a clip with uniform keys and no morph weights stores none, and its
# section table keeps 24 entries): the source's key times (F,), as float32 when that is exact (glTF
# times are float32) else float64, the other one empty (both empty: uniform keys at fps); and its
# morph weight tracks (F · W,) float32, stored raw at every source key
EXTRA_SECTIONS = [("frame_times_f4", "<f4", (-1,)), ("frame_times_f8", "<f8", (-1,)), ("morph_weights", "<f4", (-1,))]


def dense_bytes(num_joints, num_frames, has_times=False, morph_values=0) -> int:
    """Bytes of a clip stored dense, what a compression ratio is measured against: 40 per joint and
    key (T, R, S as float32), plus its key times (float64) when they are not a uniform grid and its
    morph weights (float32) when it has them."""
    return 40 * int(num_joints) * int(num_frames) + (8 * int(num_frames) if has_times else 0) + 4 * int(morph_values)


def pack_sections(data) -> tuple[np.ndarray, list[int]]:
    """The arrays of a compressed clip as one byte blob: every section in ``SECTIONS`` order, each
    starting at a multiple of 4 bytes (zero padding); returns the blob and the element counts.

    One blob instead of a typed array each saves ~25 array descriptions and their 16-byte alignment
    (~0.8 KB per clip), which matters for short clips."""
    parts, sizes, off = [], [], 0
    extra = any(data.get(name) is not None and np.size(data[name]) for name, _, _ in EXTRA_SECTIONS)
    for name, dt, _ in SECTIONS + (EXTRA_SECTIONS if extra else []):
        a = np.ascontiguousarray(data[name] if data.get(name) is not None else np.zeros(0), dt)
        raw = a.tobytes()
        parts.append(raw + b"\0" * ((-len(raw)) % 4))
        sizes.append(int(a.size))
    return np.frombuffer(b"".join(parts), np.uint8), sizes


def unpack_sections(blob, sizes) -> dict:
    """Inverse of :func:`pack_sections`: read-only views into ``blob``; checks every length."""
    blob = np.asarray(blob, np.uint8)
    if (not isinstance(sizes, list) or len(sizes) not in (len(SECTIONS), len(SECTIONS) + len(EXTRA_SECTIONS))
            or not all(isinstance(n, int) and n >= 0 for n in sizes)):
        raise CompressionError("section table is damaged")
    out, off, G = {}, 0, None
    for (name, dt, shape), n in zip(SECTIONS + EXTRA_SECTIONS, sizes):
        nb = n * np.dtype(dt).itemsize
        if off + nb > len(blob):
            raise CompressionError(f"section {name} runs past the end of the payload")
        a = blob[off:off + nb].view(dt)
        if name == "seg_starts":
            G = n - 1
        shape = tuple(G if d == "G" else d for d in shape)
        inner = -int(np.prod(shape, dtype=np.int64))          # the product of the known dimensions
        if name in dict((e[0], 1) for e in EXTRA_SECTIONS):
            out[name] = np.array(a) if n else None             # aligned copies (float64 in a 4-aligned blob)
            off += nb + (-nb) % 4
            continue
        if inner <= 0 or n % inner:
            raise CompressionError(f"section {name} has {n} values, which do not fill shape {shape}")
        out[name] = a.reshape(shape)
        off += nb + (-nb) % 4
    if off != len(blob):
        raise CompressionError(f"payload holds {len(blob)} bytes of sections, the table says {off}")
    return out


# -- the CLPZ header (version 2): proportional to what the clip needs, not a JSON description
MAGIC_V2 = b"\xffCZ2"          # as version 1's u32 JSON length this reads 844 MB: never a valid v1 payload
PACKINGS = ("drop_w", "smallest_three", "segment_largest")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _read_varint(buf, off):
    n = shift = 0
    while True:
        if off >= len(buf) or shift > 63:
            raise CompressionError("header is truncated")
        b = int(buf[off])
        off += 1
        n |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return n, off


def pack_header(fps, num_frames, num_joints, meta, sizes) -> bytes:
    """``magic \\xffCZ2 | u8 packing | u8 flags | f32 or f64 fps | [f32 or f64 threshold_deg] |
    varints: num_frames, num_joints, segment, section count, each section's element count, length of
    a JSON object of any further meta (0: none) | that JSON | zero padding to a multiple of 4``.
    flags: bit 0 fps is f64 (else f32, exact), bit 1 threshold_deg present, bit 2 it is f64."""
    m = dict(meta)
    packing = m.pop("packing", "segment_largest")
    thr = m.pop("threshold_deg", None)
    segment = int(m.pop("segment", 16))
    fps = float(fps)
    f64 = float(np.float32(fps)) != fps
    flags = int(f64)
    head = bytearray(MAGIC_V2) + bytes([PACKINGS.index(packing) if packing in PACKINGS else 255, 0])
    head += np.float64(fps).tobytes() if f64 else np.float32(fps).tobytes()
    if packing not in PACKINGS:
        m["packing"] = packing
    if thr is not None:
        thr = float(thr)
        t64 = float(np.float32(thr)) != thr
        flags |= 2 | (4 * t64)
        head += np.float64(thr).tobytes() if t64 else np.float32(thr).tobytes()
    head[5] = flags
    extra = json.dumps(m, separators=(",", ":")).encode() if m else b""
    for n in (num_frames, num_joints, segment, len(sizes), *sizes, len(extra)):
        head += _varint(int(n))
    head += extra
    head += b"\0" * ((-len(head)) % 4)
    return bytes(head)


def unpack_header(name, payload, where=None):
    """Inverse of :func:`pack_header`: (fps, num_frames, num_joints, meta, sizes, blob) with blob a
    read-only uint8 view of the sections."""
    buf = np.frombuffer(payload, np.uint8)
    try:
        if len(buf) < 10:
            raise CompressionError("header is truncated")
        code, flags = int(buf[4]), int(buf[5])
        if flags & ~7:
            raise CompressionError(f"header flags {flags:#x} are unknown (written by a newer skelanim?)")
        off = 6
        fps = float(buf[off:off + 8].view("<f8")[0]) if flags & 1 else float(buf[off:off + 4].view("<f4")[0])
        off += 8 if flags & 1 else 4
        meta = {}
        if flags & 2:
            t64 = bool(flags & 4)
            if off + (8 if t64 else 4) > len(buf):
                raise CompressionError("header is truncated")
            meta["threshold_deg"] = float(buf[off:off + 8].view("<f8")[0]) if t64 else float(buf[off:off + 4].view("<f4")[0])
            off += 8 if t64 else 4
        nf, off = _read_varint(buf, off)
        nj, off = _read_varint(buf, off)
        seg, off = _read_varint(buf, off)
        ns, off = _read_varint(buf, off)
        if ns not in (len(SECTIONS), len(SECTIONS) + len(EXTRA_SECTIONS)):
            raise CompressionError("section table is damaged")
        sizes = []
        for _ in range(ns):
            n, off = _read_varint(buf, off)
            sizes.append(n)
        ne, off = _read_varint(buf, off)
        if off + ne > len(buf):
            raise CompressionError("header is truncated")
        if ne:
            extra = json.loads(bytes(buf[off:off + ne]).decode("utf-8"))
            if not isinstance(extra, dict):
                raise CompressionError("header meta is damaged")
            meta.update(extra)
        off += ne
        off += (-off) % 4
        if code < len(PACKINGS):
            meta["packing"] = PACKINGS[code]
        elif "packing" not in meta:
            raise CompressionError(f"unknown rotation packing {code}")
        meta["segment"] = seg
        return fps, nf, nj, meta, sizes, buf[off:]
    except CompressionError as e:
        raise FormatError(f"compressed clip {name!r}: {e.problem if hasattr(e, 'problem') else e}", where) from None
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise FormatError(f"compressed clip {name!r}: header meta is damaged", where) from None


# -- consistency of the tables (NumPy only: ``info`` checks with it without loading Numba)

MAX_BITS = 24   # a value plus its bit offset (< 8) always fits the 32-bit word compress.bits reads


def unpack_fixed(stream, width, count):
    """``count`` values of ``width`` bits (little bit order, as compress.bits writes them) as int64,
    or None when the stream is too short."""
    if len(stream) * 8 < width * count:
        return None
    bits = np.unpackbits(np.asarray(stream, np.uint8), bitorder="little")[:width * count]
    return bits.reshape(count, width).astype(np.int64) @ (1 << np.arange(width, dtype=np.int64))


MAX_FRAMES = 1 << 24     # frames of a compressed clip at most (38.8 hours at 120 fps): a clip whose
                         # tracks are all constant needs no byte per frame, so a header's frame count
                         # is not backed by the file's bytes (2^28 claimed frames took 4.4 GB to open)


def frame_table_problem(d, F):
    """The first damage of the per-frame tables (kept keys, key times, morph weights) of a CLPZ
    payload ``d`` of ``F`` frames, as the words of a CompressionError, or None."""
    if not 1 <= F <= MAX_FRAMES:
        return f"its header claims {F} frames (1 to {MAX_FRAMES} allowed)"
    k = np.asarray(d["keys"], np.int64)
    if len(k) == 0:                                    # every frame kept
        k = np.arange(F)
    if F < 1 or k[0] != 0 or k[-1] != F - 1 or (np.diff(k) <= 0).any():
        return "kept keys are damaged"
    for key in ("frame_times", "frame_times_f4", "frame_times_f8"):
        ft = d.get(key)
        if ft is not None:
            ft = np.asarray(ft, np.float64).reshape(-1)
            if (ft.shape != (F,) or not np.isfinite(ft).all() or ft[0] != 0 or (np.diff(ft) < 0).any()
                    or (F > 2 and (ft[2:] == ft[:-2]).any())):
                return "key times are damaged"
            break
    mw = d.get("morph_weights")
    if mw is not None and (np.asarray(mw).size % F or not np.isfinite(np.asarray(mw, np.float32)).all()):
        return "morph weights are damaged"
    return None


def track_table_problem(d, K, J, packing):
    """The first damage of the track tables of a CLPZ payload ``d`` with ``K`` kept keys and ``J``
    joints (segments, track masks, constants, ranges, bit widths against stream lengths, rotation
    component indices), as the words of a CompressionError, or None. Decodes nothing."""
    seg = np.asarray(d["seg_starts"], np.int64)
    if len(seg) < 2 or seg[0] != 0 or seg[-1] != K or (np.diff(seg) <= 0).any():
        return "segment table is damaged"
    G, nf = len(seg) - 1, np.diff(seg)
    for kind in "trs":
        state = np.asarray(d[f"{kind}_const_mask"])
        if state.shape != (J,) or state.max(initial=0) > 2:
            return f"{kind} track mask is damaged"
        na = int((state == 0).sum())
        const = np.asarray(d[f"{kind}_const"])
        if const.shape != (int((state == 1).sum()), 4 if kind == "r" else 3) or not np.isfinite(const).all():
            return f"constant {kind} tracks are damaged"
        cmin, cext = np.asarray(d[f"{kind}_clip_min"]), np.asarray(d[f"{kind}_clip_ext"])
        if (cmin.shape != (na, 3) or cext.shape != (na, 3) or np.asarray(d[f"{kind}_seg_range"]).shape != (G, na, 6)
                or not (np.isfinite(cmin).all() and np.isfinite(cext).all())):
            return f"{kind} ranges are damaged"
        bits = unpack_fixed(d[f"{kind}_bits"], 5, G * na)
        if bits is None:
            return f"{kind} bit widths are truncated"
        if bits.size and bits.max() > MAX_BITS:
            return f"{kind} bit width over {MAX_BITS}"
        need, have = int((bits.reshape(G, na) * 3 * nf[:, None]).sum()), 8 * len(d[f"{kind}_stream"])
        if need > have:
            return f"{kind} stream is truncated ({have // 8} of {(need + 7) // 8} bytes)"
    na = int((np.asarray(d["r_const_mask"]) == 0).sum())
    want = {"drop_w": 0, "smallest_three": K * na, "segment_largest": G * na}.get(packing)
    if want is None:
        return f"unknown rotation packing {packing!r}"
    if 8 * len(d.get("r_largest", ())) < 2 * want:
        return "rotation component indices are truncated"
    return None
