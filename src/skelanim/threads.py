"""Thread count of the compiled kernels: ``set_threads(n)`` / ``SKELANIM_THREADS``, default all cores.

With more than one thread, the per-character kernels (sampling, blending, layer stacks,
local-to-world, skinning matrices) split the characters of a call, and skinning splits
characters × vertices, over Numba's thread pool. Results do not depend on the thread count (each
character is computed by exactly the same code in one thread; skinning agrees to float rounding).
"""
from __future__ import annotations

import os

from .errors import DataError

_threads: int | None = None


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _pool_max() -> int:
    try:
        import numba
        return int(numba.config.NUMBA_NUM_THREADS)
    except Exception:
        return 1


def _configure_layer():
    """Prefer a thread-safe layer (OpenMP, TBB) so that kernels called from several Python threads
    at once stay safe; NUMBA_THREADING_LAYER set by the user wins."""
    if os.environ.get("NUMBA_THREADING_LAYER"):
        return
    # Waiting threads sleep instead of spinning: on a shared or oversubscribed machine a spinning
    # OpenMP barrier costs a whole scheduler slice per kernel call (measured 30 ms vs 7 ms).
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")
    try:
        import numba
        from numba.np.ufunc import omppool  # noqa: F401  (raises when OpenMP is missing)
        numba.config.THREADING_LAYER = "threadsafe"
    except Exception:
        pass


def get_threads() -> int:
    """The number of threads the kernels use (≥ 1)."""
    global _threads
    if _threads is None:
        env = os.environ.get("SKELANIM_THREADS", "").strip()
        n = _cores()
        if env:
            try:
                n = int(env)
            except ValueError:
                raise DataError(f"SKELANIM_THREADS={env!r}: expected a positive integer") from None
            if n < 1:
                raise DataError(f"SKELANIM_THREADS={env!r}: expected a positive integer")
        _apply(n)
    return _threads


def set_threads(n: int | None = None) -> int:
    """Use ``n`` threads in the compiled kernels (None: all cores). Capped at Numba's pool size
    (``NUMBA_NUM_THREADS``, the core count unless set). Returns the count now in use."""
    if n is None:
        n = _cores()
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise DataError(f"set_threads: expected a positive integer, got {n!r}")
    _apply(n)
    return _threads


def _apply(n: int):
    global _threads
    n = max(1, min(int(n), _pool_max()))
    if n > 1:
        _configure_layer()
        try:
            import numba
            numba.set_num_threads(n)
        except Exception:
            n = 1
    _threads = n
