"""skelanim.offline.meshopt without node: streams built by hand from the EXT_meshopt_compression
spec's text (its 4-bit sentinel example, a literal version-0 encoder written here, version-1
control and channel modes, triangle and sequence codes, each filter's formula on chosen values) and
the parameter rules (strides, counts, modes, filters, headers). The checks against meshoptimizer's
own encoder and decoder are tests/test_meshopt.py."""
import time

import numpy as np
import pytest

from skelanim.offline.meshopt import MeshoptError, decode_buffer_view


def _zigzag8(d):
    d &= 0xff
    return ((d << 1) ^ (0xff if d & 0x80 else 0)) & 0xff


def _encode_v0(raw: bytes, count: int, stride: int, rng=None) -> bytes:
    """A small version 0 vertex encoder written from the spec: each group of 16 deltas stored with
    the smallest of its encodings (zero, 2-bit, 4-bit sentinel, verbatim), or, with ``rng``, a
    random one that fits."""
    a = np.frombuffer(raw, np.uint8).reshape(count, stride).astype(np.int64)
    out = bytearray([0xa0])
    max_block = min((8192 // stride) & ~15, 256)
    last = np.zeros(stride, np.int64)          # baseline element: zeros
    for base in range(0, count, max_block):
        blk = a[base:base + max_block]
        groups = (len(blk) + 15) // 16
        for k in range(stride):
            col = np.concatenate([[last[k]], blk[:, k]])
            deltas = [_zigzag8(int(d)) for d in np.diff(col)] + [0] * (groups * 16 - len(blk))
            header = bytearray((groups + 3) // 4)
            body = bytearray()
            for g in range(groups):
                d = deltas[16 * g:16 * g + 16]
                options = [m for m, bits in ((0, 0), (1, 2), (2, 4), (3, 8)) if bits or not any(d)]
                m = int(rng.choice(options)) if rng is not None else (0 if not any(d) else min(
                    options, key=lambda m: {1: 4 + sum(x >= 3 for x in d), 2: 8 + sum(x >= 15 for x in d), 3: 16}.get(m, 0)))
                header[g // 4] |= m << (2 * (g % 4))
                if m == 3:
                    body += bytes(d)
                elif m in (1, 2):
                    bits = 2 if m == 1 else 4
                    sentinel = (1 << bits) - 1
                    per = 8 // bits
                    for i in range(0, 16, per):
                        byte = 0
                        for x in d[i:i + per]:
                            byte = (byte << bits) | min(x, sentinel)
                        body.append(byte)
                    body += bytes(x for x in d if x >= sentinel)
            out += header + body
        last = blk[-1].copy()
    tail = bytes(stride)
    out += bytes(max(0, 32 - len(tail))) + tail
    return bytes(out)


@pytest.mark.parametrize("stride", [4, 8, 12, 36, 256])
def test_spec_encoder_round_trip(stride):
    rng = np.random.default_rng(stride)
    # blocks hold min(8192 // stride rounded down to 16, 256) elements: 256, 224 (stride 36), 32 (256)
    for count in ((0, 1, 15, 16, 17, 255, 256, 257, 700) if stride <= 36 else (0, 1, 17, 32, 33, 70)):
        for kind in range(3):
            if kind == 0:
                raw = rng.integers(0, 256, count * stride, dtype=np.uint8).tobytes()
            elif kind == 1:
                raw = np.cumsum(rng.integers(-1, 2, (count, stride)), 0).astype(np.uint8).tobytes()
            else:
                raw = np.cumsum(rng.integers(-9, 10, (count, stride)), 0).astype(np.uint8).tobytes()
            for r in (None, rng):
                enc = _encode_v0(raw, count, stride, r)
                assert decode_buffer_view(enc, count, stride, "ATTRIBUTES") == raw, (count, kind)


def test_spec_sentinel_example():
    """Appendix A's example: 4-bit deltas 0x17 0x5f 0xf0 0xbc 0x77 0xa9 0x21 0x00 and the explicit
    0x34 0xb5 for elements 3 and 4 decode to -1 -4 -3 26 -91 0 -6 6 -4 -4 5 -5 1 -1 0 0."""
    group = bytes([0x17, 0x5f, 0xf0, 0xbc, 0x77, 0xa9, 0x21, 0x00, 0x34, 0xb5])
    stream = bytes([0xa0, 0b10]) + group + bytes([0, 0, 0]) + bytes(28) + bytes([100, 1, 2, 3])
    out = np.frombuffer(decode_buffer_view(stream, 16, 4, "ATTRIBUTES"), np.uint8).reshape(16, 4)
    deltas = [-1, -4, -3, 26, -91, 0, -6, 6, -4, -4, 5, -5, 1, -1, 0, 0]
    assert out[:, 0].tolist() == [(100 + s) % 256 for s in np.cumsum(deltas)]
    assert (out[:, 1:] == [1, 2, 3]).all()
    with pytest.raises(MeshoptError, match="unused"):          # a byte left before the tail
        decode_buffer_view(stream[:15] + b"\0" + stream[15:], 16, 4, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="truncated"):       # the sentinel bytes cut off
        decode_buffer_view(stream[:2] + group[:8] + bytes([0, 0, 0]) + stream[-32:], 16, 4, "ATTRIBUTES")


def test_spec_empty_streams():
    assert decode_buffer_view(bytes([0xa0]) + bytes(32), 0, 4, "ATTRIBUTES") == b""
    assert decode_buffer_view(bytes([0xa0]) + bytes(256), 0, 256, "ATTRIBUTES") == b""
    assert decode_buffer_view(bytes([0xa1]) + bytes(24), 0, 16, "ATTRIBUTES") == b""   # 16 + 4 padded to 24
    assert decode_buffer_view(bytes([0xe1]) + bytes(16), 0, 2, "TRIANGLES") == b""
    assert decode_buffer_view(bytes([0xd1]) + bytes(4), 0, 4, "INDICES") == b""
    with pytest.raises(MeshoptError, match="truncated"):
        decode_buffer_view(bytes([0xa0]) + bytes(31), 0, 4, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xa0]) + bytes(33), 0, 4, "ATTRIBUTES")


def test_spec_version1_control_and_channel_modes():
    """Version 1: control mode 3 (literal bytes) for byte 0, 2 (all zero) for bytes 1-3; channel
    mode 0 (byte deltas)."""
    lits = bytes(_zigzag8(d) for d in (5, 1, 1, -2))          # 5, 6, 7, 5
    stream = bytes([0xa1, 0b10101011]) + lits + bytes(24 - 5) + bytes([0, 9, 9, 9]) + bytes([0x00])
    out = np.frombuffer(decode_buffer_view(stream, 4, 4, "ATTRIBUTES"), np.uint8).reshape(4, 4)
    assert out.tolist() == [[5, 9, 9, 9], [6, 9, 9, 9], [7, 9, 9, 9], [5, 9, 9, 9]]
    # channel mode 1: 16-bit deltas over bytes (0, 1): +300 each step from 0xfff0 wraps
    z = 300 << 1                                             # zigzag16(+300)
    lo, hi = z & 0xff, z >> 8
    stream = (bytes([0xa1, 0b10101111]) + bytes([lo, lo]) + bytes([hi, hi]) + bytes(24 - 5)
              + bytes([0xf0, 0xff, 0, 0]) + bytes([0x01]))
    out = np.frombuffer(decode_buffer_view(stream, 2, 4, "ATTRIBUTES"), "<u2").reshape(2, 2)
    assert out.tolist() == [[(0xfff0 + 300) & 0xffff, 0], [(0xfff0 + 600) & 0xffff, 0]]
    for bad in (0x03, 0x11, 0x05):                             # mode 3, mode 1 with a rotation, mode 5
        with pytest.raises(MeshoptError, match="channel 0"):
            decode_buffer_view(stream[:-1] + bytes([bad]), 2, 4, "ATTRIBUTES")


def test_spec_triangle_codes():
    table = bytes(16)
    # 0xf0: three new vertices (codeaux[0] = 0x00); 0x00: edge 0 (a, c) and the next vertex
    stream = bytes([0xe1, 0xf0, 0x00]) + table
    assert np.frombuffer(decode_buffer_view(stream, 6, 4, "TRIANGLES"), "<u4").tolist() == [0, 1, 2, 0, 2, 3]
    assert np.frombuffer(decode_buffer_view(stream, 6, 2, "TRIANGLES"), "<u2").tolist() == [0, 1, 2, 0, 2, 3]
    # 0xff: explicit: data byte 0xff -> a, b, c all as zigzag deltas from last: +7, -2, +70000
    def leb(v):
        out = bytearray()
        while True:
            out.append((v & 127) | (128 if v > 127 else 0))
            v >>= 7
            if not out[-1] & 128:
                return bytes(out)
    zz = lambda d: (d << 1) if d >= 0 else ((-d << 1) - 1)
    stream = bytes([0xe1, 0xff, 0xff]) + leb(zz(7)) + leb(zz(-2)) + leb(zz(70000)) + table
    assert np.frombuffer(decode_buffer_view(stream, 3, 4, "TRIANGLES"), "<u4").tolist() == [7, 5, 70005]
    assert np.frombuffer(decode_buffer_view(stream, 3, 2, "TRIANGLES"), "<u2").tolist() == [7, 5, 70005 & 0xffff]
    with pytest.raises(MeshoptError, match="edge FIFO"):       # an edge read before any was written
        decode_buffer_view(bytes([0xe1, 0x00]) + table, 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="vertex FIFO"):     # 0x05: vertex 5 of the 3 written
        decode_buffer_view(bytes([0xe1, 0xf0, 0x05]) + table, 6, 4, "TRIANGLES")
    assert np.frombuffer(decode_buffer_view(bytes([0xe1, 0xf0, 0x02]) + table, 6, 4, "TRIANGLES"),
                         "<u4").tolist() == [0, 1, 2, 0, 2, 0]      # 0x02: edge (0, 2), vertex 2 back = 0
    with pytest.raises(MeshoptError, match="vertex FIFO"):     # codeaux 0x10: vertex 0 of an empty FIFO
        decode_buffer_view(bytes([0xe1, 0xf0]) + bytes([0x10]) + bytes(15), 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="code table"):
        decode_buffer_view(bytes([0xe1, 0xf0]) + bytes([0xf0]) + bytes(15), 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xe1, 0xf0, 0x05]) + table, 3, 4, "TRIANGLES")
    with pytest.raises(MeshoptError, match="truncated"):
        decode_buffer_view(bytes([0xe1, 0xff, 0xff]) + leb(zz(7)) + table, 3, 4, "TRIANGLES")


def test_spec_index_sequence():
    # baseline 0: +5 -> 5; baseline 1: +1000 -> 1000; baseline 0: -3 -> 2
    vals = [(10 << 1) | 0, (2000 << 1) | 1, (5 << 1) | 0]
    data = bytearray([0xd1])
    for v in vals:
        while v > 127:
            data.append((v & 127) | 128)
            v >>= 7
        data.append(v)
    data += bytes(4)
    assert np.frombuffer(decode_buffer_view(bytes(data), 3, 4, "INDICES"), "<u4").tolist() == [5, 1000, 2]
    with pytest.raises(MeshoptError, match="longer than 5"):
        decode_buffer_view(bytes([0xd1]) + bytes([0x80] * 5) + bytes([0]) + bytes(4), 1, 4, "INDICES")
    with pytest.raises(MeshoptError, match="unused"):
        decode_buffer_view(bytes([0xd1, 0x02, 0x02]) + bytes(4), 1, 4, "INDICES")


def _literal_stream(raw: bytes, count: int, stride: int) -> bytes:
    return _encode_v0(raw, count, stride)


def test_spec_filter_formulas():
    # exponential: 2^e * m, exactly
    vals = [(-2, 3), (5, -1), (0, 0), (-20, 8388607), (10, -8388608), (100, 1)]
    raw = np.array([((e & 0xff) << 24) | (m & 0xffffff) for e, m in vals], "<u4").tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 6, 4), 6, 4, "ATTRIBUTES", "EXPONENTIAL"), "<f4")
    assert out.tolist() == [np.float32(2.0 ** e * m) for e, m in vals]
    # octahedral: (0, 0, one) is +z, (one, 0, one) is +x, (0, 0, -one...) folds to -z; w passes through
    raw = np.array([[0, 0, 127, 5], [127, 0, 127, -7], [0, -127, 127, 0], [-64, 63, 127, 1]], np.int8).tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 4, 4), 4, 4, "ATTRIBUTES", "OCTAHEDRAL"), np.int8)
    assert out.reshape(4, 4)[:3].tolist() == [[0, 0, 127, 5], [127, 0, 0, -7], [0, -127, 0, 0]]
    x, y, z = out.reshape(4, 4)[3, :3] / 127.0
    assert abs(x * x + y * y + z * z - 1) < 0.03 and x < 0 < y and abs(z) < 0.02
    raw = np.array([[0, 0, 1023, 77], [-1023, 0, 1023, 0]], np.int16).tobytes()          # K = 11 bits
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 2, 8), 2, 8, "ATTRIBUTES", "OCTAHEDRAL"), "<i2")
    assert out.reshape(2, 4).tolist() == [[0, 0, 32767, 77], [-32767, 0, 0, 0]]
    # quaternion: only the largest component (index qc, from the low bits of input[3]) is 1
    for qc in range(4):
        raw = np.array([[0, 0, 0, 0x7ffc | qc]], np.int16).tobytes()
        out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 1, 8), 1, 8, "ATTRIBUTES", "QUATERNION"), "<i2")
        assert out.tolist() == [32767 if i == qc else 0 for i in range(4)]
    # input[0] = one / sqrt(2) scaled by sqrt(2) = one: x = w = 1/sqrt(2)
    raw = np.array([[4095, 0, 0, 4095 & ~3 | 2]], np.int16).tobytes()                   # K = 13
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 1, 8), 1, 8, "ATTRIBUTES", "QUATERNION"), "<i2")
    assert np.abs(out - np.array([0, 0, 23170, 23170])).max() <= 1 and out[3] > 0
    # color: Y = 100, Co = Cg = 0 -> grey 100 at K = 8 (alpha 0x80 | 0x7f); K = 6 scales up
    raw = np.array([[100, 0, 0, 0xff], [31, 0, 0, 0x3f]], np.uint8).tobytes()
    out = np.frombuffer(decode_buffer_view(_literal_stream(raw, 2, 4), 2, 4, "ATTRIBUTES", "COLOR"), np.uint8)
    assert out.reshape(2, 4).tolist() == [[100, 100, 100, 255], [125, 125, 125, 255]]


@pytest.mark.parametrize("args, match", [
    ((0, "ATTRIBUTES"), "multiple of 4"), ((6, "ATTRIBUTES"), "multiple of 4"), ((260, "ATTRIBUTES"), "multiple of 4"),
    ((1, "TRIANGLES"), "2 or 4"), ((8, "INDICES"), "2 or 4"), ((3, "INDICES"), "2 or 4"),
    ((12, "ATTRIBUTES", "OCTAHEDRAL"), "4 or 8"), ((4, "ATTRIBUTES", "QUATERNION"), "byteStride 8"),
    ((16, "ATTRIBUTES", "COLOR"), "4 or 8"), ((4, "TRIANGLES", "OCTAHEDRAL"), "no filter"),
    ((4, "INDICES", "EXPONENTIAL"), "no filter"), ((4, "POINTS"), "mode"), ((4, "ATTRIBUTES", "ZIP"), "filter"),
    ((4, None), "mode"), ((4, "ATTRIBUTES", 3), "filter"),
])
def test_parameter_rules(args, match):
    count = 3
    with pytest.raises(MeshoptError, match=match):
        decode_buffer_view(bytes(64), count, *args)


def test_parameter_values_and_headers():
    v0 = bytes([0xa0]) + bytes(32)
    for bad in (-1, 1.5, "3", None, True):
        with pytest.raises(MeshoptError, match="count"):
            decode_buffer_view(v0, bad, 4, "ATTRIBUTES")
        with pytest.raises(MeshoptError, match="stride"):
            decode_buffer_view(v0, 0, bad, "ATTRIBUTES")
    with pytest.raises(MeshoptError, match="multiple of 3"):
        decode_buffer_view(bytes([0xe1]) + bytes(40), 4, 2, "TRIANGLES")
    with pytest.raises(MeshoptError, match="bytes-like"):
        decode_buffer_view(12345, 0, 4, "ATTRIBUTES")
    for mode, stride, heads in (("ATTRIBUTES", 4, (0xa2, 0xb0, 0x00, 0xe1)), ("TRIANGLES", 2, (0xe0, 0xe2, 0xa0)),
                                ("INDICES", 2, (0xd0, 0xd2, 0xe1))):
        for h in heads:
            with pytest.raises(MeshoptError, match="header|starts with"):
                decode_buffer_view(bytes([h]) + bytes(40), 0, stride, mode)
        with pytest.raises(MeshoptError, match="empty"):
            decode_buffer_view(b"", 0, stride, mode)
    # memoryview / numpy inputs, contiguous or not
    raw = bytes(range(64))
    enc = _encode_v0(raw, 16, 4)
    wide = np.zeros(2 * len(enc), np.uint8)
    wide[::2] = np.frombuffer(enc, np.uint8)
    assert decode_buffer_view(wide[::2], 16, 4, "ATTRIBUTES") == raw
    assert decode_buffer_view(memoryview(wide)[::2], 16, 4, "ATTRIBUTES") == raw
    assert decode_buffer_view(np.frombuffer(enc, np.uint8), np.int64(16), np.int32(4), "ATTRIBUTES") == raw


def test_huge_count_with_little_data_fails_before_allocating():
    """A stream far too short for its count is refused before the output is allocated."""
    for mode, head, stride in (("ATTRIBUTES", 0xa0, 256), ("ATTRIBUTES", 0xa1, 256), ("TRIANGLES", 0xe1, 4),
                               ("INDICES", 0xd1, 4)):
        t = time.perf_counter()
        with pytest.raises(MeshoptError, match="truncated"):
            decode_buffer_view(bytes([head]) + bytes(200), 3 * 10**9, stride, mode)
        assert time.perf_counter() - t < 0.5
