"""Variable-width bit streams (little bit order): write_bits / read_bits, vectorized."""
from __future__ import annotations

import numpy as np

from ..errors import CompressionError

MAX_BITS = 24   # a value plus its bit offset (< 8) always fits the 32-bit word read_bits gathers


def write_bits(values, widths) -> np.ndarray:
    """Concatenate ``values[i]`` in ``widths[i]`` bits (0..24) each; returns a uint8 stream."""
    values = np.asarray(values, np.int64).ravel()
    widths = np.asarray(widths, np.int64).ravel()
    total = int(widths.sum())
    if total == 0:
        return np.zeros(0, np.uint8)
    offsets = np.cumsum(widths) - widths
    rep = np.repeat(values, widths)
    k = np.arange(total, dtype=np.int64) - np.repeat(offsets, widths)
    return np.packbits(((rep >> k) & 1).astype(np.uint8), bitorder="little")


def read_bits(stream, widths) -> np.ndarray:
    """Inverse of :func:`write_bits` for the same widths."""
    widths = np.asarray(widths, np.int64).ravel()
    if widths.size and (widths.min() < 0 or widths.max() > MAX_BITS):
        raise CompressionError("bit width out of range 0..24 (damaged track)")
    total = int(widths.sum())
    s = np.asarray(stream, np.uint8)
    if len(s) < (total + 7) // 8:
        raise CompressionError(f"packed track is truncated: {len(s)} of {(total + 7) // 8} bytes")
    if total == 0:
        return np.zeros(len(widths), np.int64)
    s = np.concatenate([s, np.zeros(4, np.uint8)]).astype(np.uint64)
    off = np.cumsum(widths) - widths
    b = off >> 3
    word = s[b] | (s[b + 1] << np.uint64(8)) | (s[b + 2] << np.uint64(16)) | (s[b + 3] << np.uint64(24))
    val = (word >> (off & 7).astype(np.uint64)) & ((np.uint64(1) << widths.astype(np.uint64)) - np.uint64(1))
    return val.astype(np.int64)


def pack_bits(values, width) -> np.ndarray:
    """Fixed-width packing (e.g. 2-bit component indices, 5-bit bit rates)."""
    v = np.asarray(values, np.int64).ravel()
    return write_bits(v, np.full(len(v), width))


def unpack_bits(stream, width, count) -> np.ndarray:
    return read_bits(stream, np.full(int(count), width))
