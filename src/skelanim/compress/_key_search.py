"""The key interval holding a time: from a cached cursor (the same or the next interval when
playing forward), else a branch-free binary search."""
from __future__ import annotations

from .._jit import njit
from . import _intrinsics  # noqa: F401
from ._intrinsics import _get

# the kernel cache's key follows the modules in a kernel file's globals (and the modules of the
# kernels there): intrinsics and constant tables are neither, so their modules are named too

# skelanim._jit: cached in the user cache folder; error_model="numpy": no ZeroDivisionError branch
# (the vector loops vectorize only without it)
_inline = njit(fastmath=True, nogil=True, boundscheck=False, error_model="numpy", inline="always")


@_inline
def _find_key(kt, t, guess, last):
    """Index i of the key interval [kt[i], kt[i+1]) holding t (the last one ends at the clip end),
    starting from a cached guess: that interval, or the next one when playing forward, else a
    binary search."""
    i = min(max(guess, 0), last)
    if kt[i] <= t and (i == last or t < kt[i + 1]):
        return i
    if i < last and kt[i + 1] <= t and (i + 1 == last or t < kt[i + 2]):
        return i + 1
    return _last_at_most(kt, t, last)


@_inline
def _last_at_most(a, x, hi):
    """Largest i in [0, hi] with a[i] <= x (a non-decreasing; 0 when none): a binary search whose
    steps compile to conditional moves (no branch to mispredict at random times)."""
    base = 0
    n = hi + 1
    while n > 1:
        half = n >> 1
        base = base + half if _get(a, base + half) <= x else base
        n -= half
    return base
