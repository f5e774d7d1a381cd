"""Reading quantized values out of a packed bit stream (little-endian bit order, the file's own bytes):
one unaligned 64-bit word per read, clamped at the stream's end, and a key's three components from
one word up to WIDE bits each."""
from __future__ import annotations

import numpy as np

from .._jit import njit
from . import _intrinsics  # noqa: F401
from ._intrinsics import _load_u64

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")

WIDE = 19           # up to this many bits per component, one 64-bit load gives a key's three
PAD = 8             # zero bytes after the smallest-three index stream (its 64-bit loads stay inside)


@_inline
def _word(stream, byte):
    """The 8 bytes of the stream from ``byte`` as a little-endian uint64, zeros past its end: the
    load moves back to stay inside (the stream is the file's own array, at least 8 bytes; no
    padded copy) and the shift puts the bytes where they belong. Branch-free."""
    b = min(byte, stream.shape[0] - 8)
    return _load_u64(stream, b) >> np.uint64(min(8 * (byte - b), 56))   # (past the end: 0 bits wanted)


@_inline
def _bits(stream, off, w):
    """``w`` (<= 57) bits at bit ``off`` of a little-bit-order byte stream."""
    x = _word(stream, off >> 3) >> np.uint64(off & 7)
    return x & ((np.uint64(1) << np.uint64(w)) - np.uint64(1))


@_inline
def _q3(stream, off, w):
    """The three quantized components of one key, ``w`` bits each from bit ``off`` (int64)."""
    if w <= WIDE:
        x = _word(stream, off >> 3) >> np.uint64(off & 7)
        m = (np.uint64(1) << np.uint64(w)) - np.uint64(1)
        return np.int64(x & m), np.int64((x >> np.uint64(w)) & m), np.int64((x >> np.uint64(2 * w)) & m)
    return np.int64(_bits(stream, off, w)), np.int64(_bits(stream, off + w, w)), np.int64(_bits(stream, off + 2 * w, w))


def _stream(raw):
    """A bit stream as the sampler reads it: the file's own bytes, or a zero-padded copy of a stream
    under 8 bytes (``_word`` loads 8)."""
    raw = np.ascontiguousarray(raw, np.uint8).ravel()
    return raw if len(raw) >= 8 else _padded(raw, 8)


def _padded(raw, nbytes=0):
    """A uint8 copy of ``raw`` with PAD zero bytes after it (and at least ``nbytes`` before them)."""
    raw = np.asarray(raw, np.uint8).ravel()
    out = np.zeros(max(len(raw), nbytes) + PAD, np.uint8)
    out[:len(raw)] = raw
    return out
