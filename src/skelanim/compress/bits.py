"""Variable-width bit streams (little bit order): write_bits / read_bits.

Value i occupies ``widths[i]`` bits (0..24) starting at bit ``sum(widths[:i])``; bit k of a value
is bit (offset + k) of the stream, and bit b of the stream is bit b % 8 of byte b // 8. The
loops are Numba kernels (one pass, no per-bit temporaries); tests check them against a plain
Python reference.
"""
from __future__ import annotations

import numpy as np

from .._jit import njit
from ..errors import CompressionError
from .layout import MAX_BITS  # noqa: F401  (a value plus its bit offset (< 8) fits the 32-bit word read_bits gathers)

_jit = njit(nogil=True, boundscheck=False)        # skelanim._jit: cached in the user cache folder


@_jit
def _write(values, widths, out):
    acc = np.uint64(0)     # pending bits, least significant first
    n = 0                  # how many are pending (< 8 after each flush)
    o = 0
    for i in range(values.shape[0]):
        w = widths[i]
        if w == 0:
            continue
        acc |= (np.uint64(values[i]) & ((np.uint64(1) << np.uint64(w)) - np.uint64(1))) << np.uint64(n)
        n += w
        while n >= 8:
            out[o] = np.uint8(acc & np.uint64(0xFF))
            acc >>= np.uint64(8)
            n -= 8
            o += 1
    if n > 0:
        out[o] = np.uint8(acc & np.uint64(0xFF))


@_jit
def _read(stream, widths, out):
    off = 0
    for i in range(widths.shape[0]):
        w = widths[i]
        if w == 0:
            out[i] = 0
            continue
        b = off >> 3
        word = (np.uint64(stream[b]) | (np.uint64(stream[b + 1]) << np.uint64(8))
                | (np.uint64(stream[b + 2]) << np.uint64(16)) | (np.uint64(stream[b + 3]) << np.uint64(24)))
        out[i] = np.int64((word >> np.uint64(off & 7)) & ((np.uint64(1) << np.uint64(w)) - np.uint64(1)))
        off += w


def write_bits(values, widths) -> np.ndarray:
    """Concatenate ``values[i]`` in ``widths[i]`` bits (0..24) each; returns a uint8 stream."""
    values = np.ascontiguousarray(values, np.int64).ravel()
    widths = np.ascontiguousarray(widths, np.int64).ravel()
    if values.shape != widths.shape:
        raise ValueError(f"{values.size} values but {widths.size} widths")
    if widths.size and (widths.min() < 0 or widths.max() > MAX_BITS):
        raise ValueError("bit widths must be in 0..24")
    total = int(widths.sum())
    out = np.zeros((total + 7) // 8, np.uint8)
    if total:
        _write(values, widths, out)
    return out


def read_bits(stream, widths) -> np.ndarray:
    """Inverse of :func:`write_bits` for the same widths."""
    widths = np.ascontiguousarray(widths, np.int64).ravel()
    if widths.size and (widths.min() < 0 or widths.max() > MAX_BITS):
        raise CompressionError("bit width out of range 0..24 (damaged track)")
    total = int(widths.sum())
    s = np.asarray(stream, np.uint8).ravel()
    if len(s) < (total + 7) // 8:
        raise CompressionError(f"packed track is truncated: {len(s)} of {(total + 7) // 8} bytes")
    out = np.zeros(len(widths), np.int64)
    if total:
        padded = np.zeros(len(s) + 4, np.uint8)    # the 32-bit gather may read past the last byte
        padded[:len(s)] = s
        _read(padded, widths, out)
    return out


def pack_bits(values, width) -> np.ndarray:
    """Fixed-width packing (e.g. 2-bit component indices, 5-bit bit rates)."""
    v = np.asarray(values, np.int64).ravel()
    return write_bits(v, np.full(len(v), width))


def unpack_bits(stream, width, count) -> np.ndarray:
    return read_bits(stream, np.full(int(count), width))
