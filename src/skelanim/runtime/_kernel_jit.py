"""The compile options of the single-threaded runtime kernels (``_numba_kernels``,
``_world_kernels``, ``_stack_kernels``, ``_skin_kernels``), the float32 constants and the aligned
scratch they share."""
from __future__ import annotations

import numpy as np

from .._jit import njit

_jit = njit(fastmath=True, nogil=True, boundscheck=False)        # skelanim._jit: cached in the user cache folder
_inline = njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
# pose kernels: no ZeroDivisionError check (see _numba_kernels' docstring)
_vjit = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy")
_vinline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")

ONE = np.float32(1.0)
ZERO = np.float32(0.0)


@_vinline
def empty64(n):
    """An uninitialized float32 array (n,) inside a kernel, starting on a 64-byte line (Numba may
    place a fresh array on a 32-byte boundary: every 64-byte load or store of the scratch that
    ``local_rows16`` fills, or of a skinning palette's matrix, would split across two lines). The
    NumPy-side counterpart for output arrays is ``buffers.empty_aligned``."""
    a = np.empty(n + 16, np.float32)
    s = (16 - (a.ctypes.data // 4) % 16) % 16
    return a[s:s + n]
