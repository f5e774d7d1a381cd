"""Decoders for the bitstreams of the glTF extension EXT_meshopt_compression (and of its successor
KHR_meshopt_compression), written from the extension's specification (Appendix A: bitstream,
Appendix B: filters):

- ``ATTRIBUTES``: the vertex codec, version 0 (header ``0xa0``, the only one EXT_meshopt_compression
  allows) and version 1 (``0xa1``, KHR_meshopt_compression: per-byte control modes, 2-byte and
  4-byte XOR channel deltas);
- ``TRIANGLES``: the index codec (header ``0xe1``) for triangle lists;
- ``INDICES``: the index sequence codec (header ``0xd1``);
- the filters applied in place after ``ATTRIBUTES`` decoding: ``OCTAHEDRAL``, ``QUATERNION``,
  ``EXPONENTIAL`` (and KHR's ``COLOR``).

Every read of the compressed bytes is bounds-checked: corrupt or truncated data (a bad header, a
stream that ends early, bytes left over before the tail, an invalid channel mode, a FIFO entry read
before it was written, an over-long varint) raises :class:`MeshoptError` with what was wrong and
where; nothing is read out of bounds and every loop is bounded by ``count``. Before the output is
allocated, the compressed size is checked against the smallest stream that could hold ``count``
elements, so a tiny stream cannot make the decoder allocate a huge output.

The byte-level loops are Numba kernels (:func:`skelanim._jit.njit`, machine code cached on disk);
they return an error code and the offset it concerns, and the Python layer turns that into the
message. The filters are float32 NumPy arithmetic in the order of meshoptimizer's SIMD decoders
(the ones its WebAssembly build runs), so the output matches that decoder byte for byte; the
rounding is the spec's to within the one unit in the last place that it allows (exact for
``EXPONENTIAL``). Multi-byte values are little-endian, as the spec says.
"""
from __future__ import annotations

import sys

import numpy as np

from .._jit import prepare_numba
from ._meshopt_kernels import (  # noqa: F401  (the kernels and their result codes)
    FILTERS, MODES, _EDGE_FIFO, _INDEX_HEADER, _LEFTOVER, _OK, _SEQUENCE_HEADER, _TRUNCATED, _VARINT,
    _VERTEX_FIFO, _VERTEX_HEADERS, _sequence_kernel, _triangle_kernel, _vertex_kernel,
)

__all__ = ["MeshoptError", "decode_buffer_view"]


class MeshoptError(ValueError):
    """Corrupt or truncated meshopt data (the message says what)."""


# ------------------------------------------------------------------------------ filters
_F = np.float32
_FSNAP = _F(3 << 22)       # adding it rounds a float32 of magnitude < 2^22 to an integer (ties to even)


def _snap(v):
    """The low bits of float32 ``v + 3 << 22``: v rounded to the nearest integer (two's complement),
    as meshoptimizer's SIMD decoders round (callers keep the low 8 or 16 bits)."""
    return (v + _FSNAP).view(np.int32)


def _filter_octahedral(buf, stride):
    if stride == 4:
        v = buf.view(np.int8).reshape(-1, 4)
        zf = v[:, 2].astype(np.int32)                        # 8-bit: sign-extended
        one = _F(127.0)
        mask = 0xff
    else:
        v = buf.view(np.int16).reshape(-1, 4)
        zf = v[:, 2].view(np.uint16).astype(np.int32) & 0x7fff    # 16-bit: the low 15 bits
        one = _F(32767.0)
        mask = 0xffff
    x = v[:, 0].astype(_F)
    y = v[:, 1].astype(_F)
    z = zf.astype(_F) - (np.abs(x) + np.abs(y))
    t = np.minimum(z, _F(0.0))                              # octahedral fixup for z < 0
    x = x + np.where(x < 0, -t, t)
    y = y + np.where(y < 0, -t, t)
    s = one / np.sqrt(x * x + (y * y + z * z))
    for k, c in enumerate((x, y, z)):
        r = _snap(c * s) & mask
        v[:, k] = r.astype(np.uint8 if stride == 4 else np.uint16).view(v.dtype)


def _filter_quaternion(buf):
    v = buf.view(np.int16).reshape(-1, 4)
    cf = v[:, 3].astype(np.int32)
    s = (cf | 3).astype(_F)                                  # 1.0 at the element's bit count
    x = v[:, 0].astype(_F)
    y = v[:, 1].astype(_F)
    z = v[:, 2].astype(_F)
    ws = s * s
    ww = (ws + ws) - (x * x + (y * y + z * z))
    w = np.sqrt(np.where(ww.view(np.int32) > 0, ww, _F(0.0)))
    ss = (_F(32767.0) / np.sqrt(_F(2.0))) / s
    qc = (cf & 3).astype(np.int64)
    rows = np.arange(v.shape[0])
    res = [_snap(c * ss) & 0xffff for c in (w, x, y, z)]     # output slots qc, qc+1, qc+2, qc+3
    for k in range(4):
        v[rows, (qc + k) & 3] = res[k].astype(np.uint16).view(np.int16)


def _filter_exponential(buf):
    v = buf.view(np.int32)
    e = v >> 24
    m = (v << 8) >> 8
    scale = ((e + np.int32(127)) << np.int32(23)).astype(np.int32).view(_F)     # 2^e as float32 bits
    v[:] = (scale * m.astype(_F)).view(np.int32)


def _filter_color(buf, stride):
    if stride == 4:
        u = buf.reshape(-1, 4)
        co = u[:, 1].view(np.int8).astype(np.int32)
        cg = u[:, 2].view(np.int8).astype(np.int32)
        top, mask = _F(255.0), 0xff
    else:
        u = buf.view(np.uint16).reshape(-1, 4)
        co = u[:, 1].view(np.int16).astype(np.int32)
        cg = u[:, 2].view(np.int16).astype(np.int32)
        top, mask = _F(65535.0), 0xffff
    y = u[:, 0].astype(np.int32)
    a = u[:, 3].astype(np.int32)
    sc = a | (a >> 1)
    sc |= sc >> 2
    sc |= sc >> 4
    sc |= sc >> 8
    a = ((a << 1) & sc) | (a & 1)                            # alpha widened by one bit
    ss = top / sc.astype(_F)
    chans = (y + (co - cg), y + cg, y - (co + cg), a)
    for k, c in enumerate(chans):
        u[:, k] = (_snap(c.astype(_F) * ss) & mask).astype(u.dtype)


def _apply_filter(out, stride, filt):
    with np.errstate(all="ignore"):
        if filt == "OCTAHEDRAL":
            _filter_octahedral(out, stride)
        elif filt == "QUATERNION":
            _filter_quaternion(out)
        elif filt == "EXPONENTIAL":
            _filter_exponential(out)
        elif filt == "COLOR":
            _filter_color(out, stride)


# ------------------------------------------------------------------------------ Python layer
def _as_bytes(data) -> np.ndarray:
    if isinstance(data, np.ndarray):
        data = data.tobytes() if not data.flags.c_contiguous else data
    try:
        mv = memoryview(data)
    except TypeError:
        raise MeshoptError(f"compressed data must be bytes-like, got {type(data).__name__}") from None
    if not mv.c_contiguous:
        mv = memoryview(mv.tobytes())
    if mv.ndim != 1 or mv.itemsize != 1:
        mv = mv.cast("B")
    return np.frombuffer(mv, np.uint8)


def _whole(value, name) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MeshoptError(f"{name} must be a whole number, got {value!r:.40}")
    value = int(value)
    if value < 0:
        raise MeshoptError(f"{name} must not be negative, got {value}")
    return value


def _fail(mode, code, where, n, end):
    """Raise the MeshoptError of a kernel's result: ``where`` the offset concerned, ``end`` where the
    data section ends (the tail starts)."""
    what = {
        _TRUNCATED: f"is truncated: a read at byte {where} would pass the end of its data section "
                    f"(byte {end}, where the tail starts)",
        _LEFTOVER: f"has {end - where} unused bytes between the last element (byte {where}) and the tail "
                   f"(byte {end})",
        _EDGE_FIFO: f"is corrupt: the triangle code at byte {where} reads an edge FIFO entry never written",
        _VERTEX_FIFO: f"is corrupt: the triangle code at byte {where} reads a vertex FIFO entry never written",
        _VARINT: f"is corrupt: the varint at byte {where} is longer than 5 bytes",
    }[code]
    raise MeshoptError(f"{mode} data ({n} bytes) {what}")


def _decode_attributes(src, count, stride):
    n = src.shape[0]
    if n < 1:
        raise MeshoptError("ATTRIBUTES data is empty (expected a 0xa0 or 0xa1 header byte)")
    if src[0] not in _VERTEX_HEADERS:
        raise MeshoptError(f"ATTRIBUTES data starts with 0x{src[0]:02x}, not a vertex codec header "
                           f"(0xa0 for version 0, 0xa1 for version 1)")
    version = int(src[0] & 0x0f)
    nch = stride // 4
    tail = stride + (nch if version == 1 else 0)
    tail_padded = max(tail, 24 if version == 1 else 32)
    # smallest possible stream: per block, version 0 stores header bits for each byte, version 1
    # one control byte per 4 bytes of the element
    max_block = min((8192 // stride) & ~15, 256)
    blocks, rest = divmod(count, max_block)
    if version == 0:
        least = blocks * stride * ((max_block // 16 + 3) // 4)
        if rest:
            least += stride * (((rest + 15) // 16 + 3) // 4)
    else:
        least = (blocks + (rest > 0)) * nch
    if n < 1 + least + tail_padded:
        raise MeshoptError(f"ATTRIBUTES data is truncated: {n} bytes, but {count} elements of {stride} "
                           f"bytes (version {version}) need at least {1 + least + tail_padded}")
    last = src[n - tail:n - tail + stride].astype(np.int64)
    chmode = np.zeros(nch, np.int64)
    chrot = np.zeros(nch, np.int64)
    if version == 1:
        ch = src[n - tail + stride:n].astype(np.int64)
        chmode[:] = ch & 0x0f
        chrot[:] = ch >> 4
        bad = np.nonzero((chmode > 2) | ((chmode < 2) & (chrot != 0)))[0]
        if bad.size:
            c = int(bad[0])
            raise MeshoptError(f"ATTRIBUTES data is corrupt: channel {c} has mode byte 0x{int(ch[c]):02x} "
                               f"(valid: 0x00 byte deltas, 0x01 16-bit deltas, 0xR2 32-bit XOR deltas rotated by R)")
    out = np.empty(count * stride, np.uint8)
    code, where = _vertex_kernel(src, count, stride, version, n - tail_padded, last, chmode, chrot, out)
    if code != _OK:
        _fail("ATTRIBUTES", code, int(where), n, n - tail_padded)
    return out


def _decode_triangles(src, count, stride):
    n = src.shape[0]
    if n < 1:
        raise MeshoptError("TRIANGLES data is empty (expected the 0xe1 header byte)")
    if src[0] != _INDEX_HEADER:
        raise MeshoptError(f"TRIANGLES data starts with 0x{src[0]:02x}, not the index codec header 0xe1")
    tris = count // 3
    if n < 1 + tris + 16:
        raise MeshoptError(f"TRIANGLES data is truncated: {n} bytes, but {tris} triangles need at least "
                           f"{1 + tris + 16} (a code byte each and the 16-byte table)")
    aux = src[n - 16:]
    if aux[14] or aux[15] or np.any((aux >> 4) == 15) or np.any((aux & 15) == 15):
        raise MeshoptError("TRIANGLES data is corrupt: its 16-byte code table (the last 16 bytes) is "
                           "invalid (the last two bytes must be 0 and no nibble 0xf)")
    out = np.empty(count, np.uint32)
    code, where = _triangle_kernel(src, tris, out)
    if code != _OK:
        _fail("TRIANGLES", code, int(where), n, n - 16)
    return out


def _decode_indices(src, count, stride):
    n = src.shape[0]
    if n < 1:
        raise MeshoptError("INDICES data is empty (expected the 0xd1 header byte)")
    if src[0] != _SEQUENCE_HEADER:
        raise MeshoptError(f"INDICES data starts with 0x{src[0]:02x}, not the index sequence header 0xd1")
    if n < 1 + count + 4:
        raise MeshoptError(f"INDICES data is truncated: {n} bytes, but {count} indices need at least "
                           f"{1 + count + 4} (a byte each and the 4-byte tail)")
    out = np.empty(count, np.uint32)
    code, where = _sequence_kernel(src, count, out)
    if code != _OK:
        _fail("INDICES", code, int(where), n, n - 4)
    return out


def decode_buffer_view(data, count: int, stride: int, mode: str, filter: str = "NONE") -> bytes:
    """Decode one EXT_meshopt_compression bufferView: ``data`` the compressed bytes (bytes or memoryview),
    ``count`` elements of ``stride`` bytes, ``mode`` "ATTRIBUTES" | "TRIANGLES" | "INDICES",
    ``filter`` "NONE" | "OCTAHEDRAL" | "QUATERNION" | "EXPONENTIAL" (ATTRIBUTES only; applied after
    decoding, in place, as the extension specifies). Returns exactly count * stride bytes.

    Also decodes KHR_meshopt_compression's additions: the version 1 vertex stream (header 0xa1) and
    the ``COLOR`` filter. Raises :class:`MeshoptError` for invalid parameters (the spec's stride
    rules) and for corrupt or truncated data."""
    count = _whole(count, "count")
    stride = _whole(stride, "stride")
    if filter is None:
        filter = "NONE"
    if not isinstance(mode, str) or mode not in MODES:
        raise MeshoptError(f"mode must be one of {', '.join(MODES)}, got {mode!r:.40}")
    if not isinstance(filter, str) or filter not in FILTERS:
        raise MeshoptError(f"filter must be one of {', '.join(FILTERS)}, got {filter!r:.40}")
    if mode == "ATTRIBUTES":
        if stride % 4 or not 4 <= stride <= 256:
            raise MeshoptError(f"ATTRIBUTES byteStride must be a multiple of 4 from 4 to 256, got {stride}")
        if filter in ("OCTAHEDRAL", "COLOR") and stride not in (4, 8):
            raise MeshoptError(f"the {filter} filter needs byteStride 4 or 8, got {stride}")
        if filter == "QUATERNION" and stride != 8:
            raise MeshoptError(f"the QUATERNION filter needs byteStride 8, got {stride}")
    else:
        if stride not in (2, 4):
            raise MeshoptError(f"{mode} byteStride must be 2 or 4, got {stride}")
        if filter != "NONE":
            raise MeshoptError(f"{mode} data takes no filter, got {filter}")
        if mode == "TRIANGLES" and count % 3:
            raise MeshoptError(f"TRIANGLES count must be a multiple of 3, got {count}")
    src = _as_bytes(data)
    prepare_numba()            # once: Numba's target without its scipy.linalg import (0.5 s)
    if mode == "ATTRIBUTES":
        out = _decode_attributes(src, count, stride)
        if filter != "NONE" and count:
            _apply_filter(out, stride, filter)
        return out.tobytes()
    idx = (_decode_triangles if mode == "TRIANGLES" else _decode_indices)(src, count, stride)
    return idx.astype("<u2" if stride == 2 else "<u4").tobytes()


if sys.byteorder != "little":     # the filters view the decoded bytes as native integers and floats
    raise ImportError("skelanim.offline.meshopt needs a little-endian machine")
