"""Typed payloads: a JSON header describing named arrays, followed by the 16-byte aligned arrays.

Layout: u32 header_length | header (UTF-8 JSON) zero-padded so arrays start 16-aligned | arrays.
Header: {"kind": ..., "meta": {...}, "arrays": {name: [dtype, shape, offset]}}, e.g. ["<f4", [3, 4], 0]
with offsets relative to the data block, which starts at the first 16-aligned byte after the header. Arrays come back as zero-copy NumPy views.
"""
from __future__ import annotations

import json
import struct

import numpy as np

from ..errors import FormatError

_ALLOWED = {"<f4", "<f8", "<u1", "<u2", "<u4", "<i4", "<i8", "|u1", "|i1", "<i2"}


def encode(kind: str, arrays: dict, meta: dict | None = None) -> bytes:
    arrs = {k: np.ascontiguousarray(v) for k, v in arrays.items() if v is not None}
    desc, off = {}, 0
    for k, a in arrs.items():
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        desc[k] = [dt.str, list(a.shape), off]
        off += a.nbytes + (-a.nbytes) % 16
    hb = json.dumps({"kind": kind, "meta": meta or {}, "arrays": desc}, separators=(",", ":")).encode()
    out = bytearray(struct.pack("<I", len(hb)) + hb)
    out += b"\0" * ((-len(out)) % 16)
    for k, a in arrs.items():
        out += a.astype(desc[k][0], copy=False).tobytes()
        out += b"\0" * ((-a.nbytes) % 16)
    return bytes(out)


def _nbytes(shape, itemsize):
    """Bytes of an array of ``shape``, or None past 2^62 (a shape of 10^30 overflowed int64)."""
    n = itemsize
    for s in shape:
        n *= s
        if n > 1 << 62:
            return None
    return n


def decode(payload, expect_kind: str | None = None, where=None, kinds=None):
    """Returns (meta, arrays) with arrays as read-only views of ``payload``. ``kinds`` {name: NumPy
    dtype kinds, e.g. "f" or "iu"}: an array of another kind is a FormatError (translations stored
    as ``<i4`` were read as integers)."""
    buf = memoryview(payload).cast("B")
    if len(buf) < 4:
        raise FormatError("payload truncated (no header)", where)
    (hl,) = struct.unpack_from("<I", buf, 0)
    if 4 + hl > len(buf):
        raise FormatError("payload header runs past the payload", where)
    try:
        head = json.loads(bytes(buf[4:4 + hl]).decode("utf-8"))
        kind, meta, desc = head["kind"], head["meta"], head["arrays"]
        if not isinstance(meta, dict) or not isinstance(desc, dict):
            raise TypeError
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, RecursionError):
        raise FormatError("payload header is not valid", where) from None
    if expect_kind and kind != expect_kind:
        raise FormatError(f"payload is a {kind!r}, expected {expect_kind!r}", where)
    arrays = {}
    base = 4 + hl + (-(4 + hl)) % 16
    for k, d in desc.items():
        try:
            dt, shape, off = d
            if not isinstance(shape, list) or isinstance(off, bool):
                raise TypeError
            dt = str(dt)
            shape = tuple(int(s) for s in shape)
            off = base + int(off)
        except (KeyError, TypeError, ValueError, OverflowError):      # (OverflowError: an offset Infinity)
            raise FormatError(f"array {k!r}: bad description", where) from None
        if dt not in _ALLOWED or any(s < 0 for s in shape) or off < 0:
            raise FormatError(f"array {k!r}: unsupported dtype {dt!r} or bad shape", where)
        if (off - base) % 16:                        # the writer aligns every array to 16 bytes
            raise FormatError(f"array {k!r}: offset {off - base} is not 16-byte aligned", where)
        if kinds and k in kinds and np.dtype(dt).kind not in kinds[k]:
            what = {"f": "floats", "iu": "integers", "u": "bytes"}.get(kinds[k], kinds[k])
            raise FormatError(f"array {k!r} holds {dt}, expected {what}", where)
        n = _nbytes(shape, np.dtype(dt).itemsize)
        if n is None:
            raise FormatError(f"array {k!r} runs past the end of the payload", where)
        if off + n > len(buf):
            raise FormatError(f"array {k!r} runs past the end of the payload", where)
        arrays[k] = np.frombuffer(buf, dtype=dt, count=n // np.dtype(dt).itemsize, offset=off).reshape(shape)
    return meta, arrays
