"""The byte-level loops of the meshopt bitstream decoders (:mod:`.meshopt`): the vertex codec,
the triangle index codec and the index sequence codec as Numba kernels (machine code cached on
disk). Each returns (code, offset); :mod:`.meshopt` turns a code into its message. Every read is
bounds-checked against the data section, and every loop is bounded by the element count."""
from __future__ import annotations

import numpy as np

from .._jit import njit


MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL", "COLOR")

_VERTEX_HEADERS = (0xa0, 0xa1)   # version 0 (EXT and KHR), version 1 (KHR only)
_INDEX_HEADER = 0xe1
_SEQUENCE_HEADER = 0xd1

# kernel results: (code, offset)
_OK = 0
_TRUNCATED = 1         # a read would pass the end of the data section (the tail starts there)
_LEFTOVER = 2          # the data section holds bytes that no element used
_EDGE_FIFO = 3         # an edge FIFO entry read before it was written
_VERTEX_FIFO = 4       # a vertex FIFO entry read before it was written
_VARINT = 5            # a varint of more than 5 bytes

_kernel = njit(cache=True, nogil=True, boundscheck=False)


# ------------------------------------------------------------------------------ vertex codec
@_kernel
def _vertex_kernel(src, count, stride, version, limit, last, chmode, chrot, out):
    """Decode ``count`` elements of ``stride`` bytes from ``src[1:limit]`` into ``out``.

    ``last`` is the baseline element (int64, from the tail), ``chmode``/``chrot`` the channel mode
    and rotation of each 4-byte channel (all 0 in version 0). Returns (code, offset)."""
    max_block = (8192 // stride) & ~15
    if max_block > 256:
        max_block = 256
    nch = stride >> 2
    deltas = np.zeros(stride * 256, np.uint8)
    pos = 1
    for base in range(0, count, max_block):
        bc = count - base
        if bc > max_block:
            bc = max_block
        groups = (bc + 15) >> 4
        aligned = groups << 4
        hdr = (groups + 3) >> 2
        ctrl_pos = pos
        if version == 1:
            if limit - pos < nch:
                return _TRUNCATED, pos
            pos += nch
        for k in range(stride):
            row = k * aligned
            ctrl = 0
            if version == 1:
                ctrl = (src[ctrl_pos + (k >> 2)] >> ((k & 3) << 1)) & 3
            if ctrl == 2:                    # all deltas 0, nothing stored
                for i in range(aligned):
                    deltas[row + i] = 0
                continue
            if ctrl == 3:                    # literal deltas, no header bits
                if limit - pos < bc:
                    return _TRUNCATED, pos
                for i in range(bc):
                    deltas[row + i] = src[pos + i]
                pos += bc
                continue
            if limit - pos < hdr:
                return _TRUNCATED, pos
            hpos = pos
            pos += hdr
            for g in range(groups):
                m = (src[hpos + (g >> 2)] >> ((g & 3) << 1)) & 3
                if version == 0:
                    bits = 0 if m == 0 else (2 if m == 1 else (4 if m == 2 else 8))
                elif ctrl == 0:
                    bits = 0 if m == 0 else (1 if m == 1 else (2 if m == 2 else 4))
                else:
                    bits = 1 if m == 0 else (2 if m == 1 else (4 if m == 2 else 8))
                d = row + (g << 4)
                if bits == 0:
                    for i in range(16):
                        deltas[d + i] = 0
                elif bits == 8:
                    if limit - pos < 16:
                        return _TRUNCATED, pos
                    for i in range(16):
                        deltas[d + i] = src[pos + i]
                    pos += 16
                else:
                    fixed = bits << 1            # 16 deltas of `bits` bits
                    if limit - pos < fixed:
                        return _TRUNCATED, pos
                    var = pos + fixed
                    sentinel = (1 << bits) - 1
                    for i in range(16):
                        if bits == 1:            # least significant bit first
                            v = (src[pos + (i >> 3)] >> (i & 7)) & 1
                        elif bits == 2:          # most significant bits first
                            v = (src[pos + (i >> 2)] >> (6 - ((i & 3) << 1))) & 3
                        else:
                            v = (src[pos + (i >> 1)] >> (4 - ((i & 1) << 2))) & 15
                        if v == sentinel:
                            if var >= limit:
                                return _TRUNCATED, var
                            v = src[var]
                            var += 1
                        deltas[d + i] = v
                    pos = var
        # deltas -> values, element by element
        for i in range(bc):
            o = (base + i) * stride
            for c in range(nch):
                kb = c << 2
                mode = chmode[c]
                if mode == 0:                    # byte deltas, zigzag
                    for j in range(4):
                        dv = np.int64(deltas[(kb + j) * aligned + i])
                        v = (last[kb + j] + ((dv >> 1) ^ -(dv & 1))) & 0xff
                        last[kb + j] = v
                        out[o + kb + j] = v
                elif mode == 1:                  # 16-bit deltas, zigzag, little-endian
                    for j in range(0, 4, 2):
                        dv = (np.int64(deltas[(kb + j) * aligned + i])
                              | (np.int64(deltas[(kb + j + 1) * aligned + i]) << 8))
                        p = last[kb + j] | (last[kb + j + 1] << 8)
                        v = (p + ((dv >> 1) ^ -(dv & 1))) & 0xffff
                        last[kb + j] = v & 0xff
                        last[kb + j + 1] = v >> 8
                        out[o + kb + j] = v & 0xff
                        out[o + kb + j + 1] = v >> 8
                else:                            # 32-bit XOR deltas, rotated
                    dv = (np.int64(deltas[kb * aligned + i])
                          | (np.int64(deltas[(kb + 1) * aligned + i]) << 8)
                          | (np.int64(deltas[(kb + 2) * aligned + i]) << 16)
                          | (np.int64(deltas[(kb + 3) * aligned + i]) << 24))
                    r = chrot[c]                 # the encoder rotated left by r: rotate right
                    if r != 0:
                        dv = ((dv >> r) | (dv << (32 - r))) & 0xffffffff
                    for j in range(4):
                        v = last[kb + j] ^ ((dv >> (8 * j)) & 0xff)
                        last[kb + j] = v
                        out[o + kb + j] = v
    if pos != limit:
        return _LEFTOVER, pos
    return _OK, pos


# ------------------------------------------------------------------------------ index codecs
@_kernel
def _varint(src, pos, limit):
    """(value, next offset) of the LEB128 varint at ``pos``; the offset is -1 when the data ends
    first, -2 when the 5th byte still has its continuation bit."""
    result = 0
    shift = 0
    for _ in range(5):
        if pos >= limit:
            return 0, -1
        b = np.int64(src[pos])
        pos += 1
        result |= (b & 127) << shift
        if b < 128:
            return result & 0xffffffff, pos
        shift += 7
    return 0, -2


@_kernel
def _next_index(src, pos, limit, last):
    """(last + the zigzag varint delta at ``pos``, the position after it) as a 32-bit index, or
    (last, -1 / -2) where the varint is truncated / longer than 5 bytes (as ``_varint``)."""
    v, p = _varint(src, pos, limit)
    if p < 0:
        return last, p
    return (last + ((v >> 1) ^ -(v & 1))) & 0xffffffff, p


@_kernel
def _push_vertex(vfifo, voff, vcount, v):
    """Push vertex ``v`` onto the 16-entry vertex FIFO: (its next offset, its entry count)."""
    vfifo[voff] = v
    return (voff + 1) & 15, min(vcount + 1, 16)


@_kernel
def _push_edge(edge_a, edge_b, eoff, x, y):
    """Push edge (x, y) onto the 16-entry edge FIFO: its next offset."""
    edge_a[eoff] = x
    edge_b[eoff] = y
    return (eoff + 1) & 15


@_kernel
def _corner(k, nxt, last, vfifo, voff, vcount, src, data, limit):
    """The vertex a triangle code's nibble ``k`` names: 0 the next new one, 1-14 one from the vertex
    FIFO, 15 one coded as a delta from ``last``. Returns (index, nxt, last, position after it,
    error: 0, _VERTEX_FIFO (an entry never written), _TRUNCATED or _VARINT)."""
    if k == 0:
        return nxt, (nxt + 1) & 0xffffffff, last, data, 0
    if k < 15:
        if k - 1 >= vcount:
            return np.int64(0), nxt, last, data, _VERTEX_FIFO
        return vfifo[(voff - k) & 15], nxt, last, data, 0
    last, p = _next_index(src, data, limit, last)
    if p < 0:
        return np.int64(0), nxt, last, data, (_TRUNCATED if p == -1 else _VARINT)
    return last, nxt, last, p, 0


@_kernel
def _triangle_kernel(src, tri_count, out):
    """Decode ``tri_count`` triangles into ``out`` (uint32, 3 per triangle). Returns (code, offset)."""
    n = src.shape[0]
    limit = n - 16                  # the data section ends at the 16-byte codeaux table
    aux = n - 16
    code = 1
    data = 1 + tri_count
    edge_a = np.zeros(16, np.int64)
    edge_b = np.zeros(16, np.int64)
    vfifo = np.zeros(16, np.int64)
    eoff = 0
    ecount = 0
    voff = 0
    vcount = 0
    nxt = 0
    last = 0
    for t in range(tri_count):
        c = np.int64(src[code + t])
        hi = c >> 4
        lo = c & 15
        if hi < 15:
            if hi >= ecount:
                return _EDGE_FIFO, code + t
            e = (eoff - 1 - hi) & 15
            a = edge_a[e]
            b = edge_b[e]
            if lo == 0:
                cc = nxt
                nxt = (nxt + 1) & 0xffffffff
                voff, vcount = _push_vertex(vfifo, voff, vcount, cc)
            elif lo < 13:
                if lo >= vcount:
                    return _VERTEX_FIFO, code + t
                cc = vfifo[(voff - 1 - lo) & 15]
            else:
                if lo == 13:
                    last = (last - 1) & 0xffffffff
                elif lo == 14:
                    last = (last + 1) & 0xffffffff
                else:
                    last, p = _next_index(src, data, limit, last)
                    if p < 0:
                        return (_TRUNCATED if p == -1 else _VARINT), data
                    data = p
                cc = last
                voff, vcount = _push_vertex(vfifo, voff, vcount, cc)
            # edges (c, b) then (a, c)
            eoff = _push_edge(edge_a, edge_b, eoff, cc, b)
            eoff = _push_edge(edge_a, edge_b, eoff, a, cc)
            ecount = min(ecount + 2, 16)
        else:
            if lo < 14:
                e = np.int64(src[aux + lo])
                z = e >> 4
                w = e & 15
                a = nxt
                nxt = (nxt + 1) & 0xffffffff
                if z == 0:
                    b = nxt
                    nxt = (nxt + 1) & 0xffffffff
                else:
                    if z - 1 >= vcount:
                        return _VERTEX_FIFO, code + t
                    b = vfifo[(voff - z) & 15]
                if w == 0:
                    cc = nxt
                    nxt = (nxt + 1) & 0xffffffff
                else:
                    if w - 1 >= vcount:
                        return _VERTEX_FIFO, code + t
                    cc = vfifo[(voff - w) & 15]
                push_b = z == 0
                push_c = w == 0
            else:
                if data >= limit:
                    return _TRUNCATED, data
                e = np.int64(src[data])
                data += 1
                if e == 0:
                    nxt = 0
                z = e >> 4
                w = e & 15
                if lo == 14:
                    a = nxt
                    nxt = (nxt + 1) & 0xffffffff
                else:
                    last, p = _next_index(src, data, limit, last)
                    if p < 0:
                        return (_TRUNCATED if p == -1 else _VARINT), data
                    data, a = p, last
                b, nxt, last, at, err = _corner(z, nxt, last, vfifo, voff, vcount, src, data, limit)
                if err:
                    return err, (code + t if err == _VERTEX_FIFO else data)
                data = at
                cc, nxt, last, at, err = _corner(w, nxt, last, vfifo, voff, vcount, src, data, limit)
                if err:
                    return err, (code + t if err == _VERTEX_FIFO else data)
                data = at
                push_b = z == 0 or z == 15
                push_c = w == 0 or w == 15
            voff, vcount = _push_vertex(vfifo, voff, vcount, a)
            if push_b:
                voff, vcount = _push_vertex(vfifo, voff, vcount, b)
            if push_c:
                voff, vcount = _push_vertex(vfifo, voff, vcount, cc)
            # edges (b, a), (c, b), (a, c)
            eoff = _push_edge(edge_a, edge_b, eoff, b, a)
            eoff = _push_edge(edge_a, edge_b, eoff, cc, b)
            eoff = _push_edge(edge_a, edge_b, eoff, a, cc)
            ecount = min(ecount + 3, 16)
        out[3 * t] = a
        out[3 * t + 1] = b
        out[3 * t + 2] = cc
    if data != limit:
        return _LEFTOVER, data
    return _OK, data


@_kernel
def _sequence_kernel(src, count, out):
    """Decode ``count`` indices into ``out`` (uint32). Returns (code, offset)."""
    limit = src.shape[0] - 4          # 4 tail bytes
    pos = 1
    last0 = 0
    last1 = 0
    for i in range(count):
        v, p = _varint(src, pos, limit)
        if p < 0:
            return (_TRUNCATED if p == -1 else _VARINT), pos
        pos = p
        d = v >> 1
        delta = (d >> 1) ^ -(d & 1)
        if v & 1:
            last1 = (last1 + delta) & 0xffffffff
            out[i] = last1
        else:
            last0 = (last0 + delta) & 0xffffffff
            out[i] = last0
    if pos != limit:
        return _LEFTOVER, pos
    return _OK, pos
