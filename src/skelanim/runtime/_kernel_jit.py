"""The compile options of the single-threaded runtime kernels (``_numba_kernels``,
``_world_kernels``, ``_stack_kernels``, ``_skin_kernels``), the float32 constants and the aligned
scratch they share."""
from __future__ import annotations

import numpy as np

from .._jit import njit
from . import _scratch  # noqa: F401  (in the cache key of the kernels using empty64)
from ._scratch import stack_empty

_jit = njit(fastmath=True, nogil=True, boundscheck=False)        # skelanim._jit: cached in the user cache folder
_inline = njit(fastmath=True, nogil=True, boundscheck=False, inline="always")
# pose kernels: no ZeroDivisionError check (see _numba_kernels' docstring)
_vjit = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy")
_vinline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")
# the same without Numba's reference counting (``njit(refcounts=False)``): no atomic incref/decref
# around the arrays handed to inlined helpers in the joint and character loops; such a kernel
# allocates nothing (its scratch comes from the stack, ``_scratch``)
_jitn = njit(fastmath=True, nogil=True, boundscheck=False, refcounts=False)
_vjitn = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", refcounts=False)

ONE = np.float32(1.0)
ZERO = np.float32(0.0)


@_vinline
def empty64(n):
    """An uninitialized float32 array (n,) inside a kernel, starting on a 64-byte line (a heap array
    may start on a 32-byte boundary: every 64-byte load or store of the scratch that
    ``local_rows16`` fills, or of a skinning palette's matrix, would split across two lines). It
    lives in the kernel's stack frame (``_scratch.stack_empty``: no allocation, no reference count;
    call it once at the kernel's top, never return it). The NumPy-side counterpart for output
    arrays is ``buffers.empty_aligned``."""
    return stack_empty(n, np.float32)
