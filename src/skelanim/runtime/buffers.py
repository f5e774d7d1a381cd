"""Output buffers on 64-byte lines.

NumPy places a large array 16 bytes past a 64-byte boundary, so every (4, 4) float32 matrix of a
world or skinning-matrix array straddles two cache lines. Starting the array on a line puts each
matrix in exactly one: ``pose_to_world`` writes 1000 × 67 worlds in 4.92 instead of 5.19 ns/joint
(one thread, medians of 300 calls alternated, quiet 2-core machine). The arrays are ordinary
C-contiguous, writeable NumPy arrays (views of a slightly larger byte buffer).
"""
from __future__ import annotations

import numpy as np

LINE = 64


def empty_aligned(shape, dtype=np.float32, align: int = LINE) -> np.ndarray:
    """An uninitialized C-contiguous array of ``shape`` and ``dtype`` whose data starts on an
    ``align``-byte boundary."""
    dt = np.dtype(dtype)
    shape = tuple(int(s) for s in (shape if isinstance(shape, (tuple, list)) else (shape,)))
    nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
    if nbytes == 0:                            # nothing to place
        return np.empty(shape, dt)
    raw = np.empty(nbytes + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + nbytes].view(dt).reshape(shape)
