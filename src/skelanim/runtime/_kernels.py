"""Seam to the compiled (Numba) kernels; everything falls back to NumPy when Numba is missing.

Set ``SKELANIM_NO_NUMBA=1`` to force the NumPy reference path.
"""
from __future__ import annotations

import os

_mod = None
_tried = False


def available() -> bool:
    global _mod, _tried
    if not _tried:
        _tried = True
        if os.environ.get("SKELANIM_NO_NUMBA", "") not in ("", "0"):
            return False
        try:
            from . import _numba_kernels as m
            _mod = m
        except Exception:  # numba missing or broken: NumPy path
            _mod = None
    return _mod is not None


# kernels with a multi-threaded wrapper in _parallel_kernels (used when skelanim.threads > 1)
_PARALLEL = frozenset({"sample", "blend", "blend_nlerp", "pose_to_world", "pose_to_world_inherit",
                       "affine_mul", "blend_layers"})


def __getattr__(name):
    if available():
        if name in _PARALLEL:
            from . import _parallel_kernels
            return getattr(_parallel_kernels, name)
        return getattr(_mod, name)
    raise AttributeError(name)
