"""The compile options of the single-threaded runtime kernels (``_numba_kernels``,
``_world_kernels``) and the float32 constants they share."""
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
