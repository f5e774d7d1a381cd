"""The encoder's lever arms: how far each joint gets from each joint at or below it over a clip
(``_Plan``'s error shares, ``_Analysis.reach``), one thread or over ranges of frames in parallel."""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._jit import njit


@njit(nogil=True, boundscheck=False, refcounts=False, inline="always")
def _reach_rows(world, parents, f0, f1, part):
    """part[k] = max(part[k], max over frames f0..f1-1 and the joints j at or below k of |p[f, j] -
    p[f, k]|) (:func:`max_reach`'s inner loops over a range of frames)."""
    J = world.shape[1]
    for j in range(J):
        k = j
        while k >= 0:
            m = part[k]
            for f in range(f0, f1):
                x = np.float64(world[f, j, 0, 3]) - np.float64(world[f, k, 0, 3])
                y = np.float64(world[f, j, 1, 3]) - np.float64(world[f, k, 1, 3])
                z = np.float64(world[f, j, 2, 3]) - np.float64(world[f, k, 2, 3])
                m = max(m, math.sqrt(x * x + y * y + z * z))
            part[k] = m
            k = parents[k]


@njit(nogil=True, boundscheck=False)
def max_reach(world, parents, shell, reach):
    """reach[k] = max(reach[k], max over frames and over the joints j at or below k of |p[f, j] -
    p[f, k]| + shell), p the translation column of the world matrices world (F, J, 3 or 4, 4),
    each value widened to float64 (the encoder's lever arms; not fastmath: the same rounding as
    NumPy's norm of the float64 differences, x² + y² + z² in order, then the square root)."""
    J = world.shape[1]
    part = np.zeros(J)
    _reach_rows(world, parents, 0, world.shape[0], part)
    for k in range(J):
        reach[k] = max(reach[k], part[k] + shell)


@njit(nogil=True, boundscheck=False, parallel=True)
def max_reach_par(world, parents, shell, reach, chunks):
    """:func:`max_reach` over ``chunks`` ranges of frames in parallel, the same values (a maximum
    of maxima, and m + shell grows with m: max(m) + shell is the largest m + shell)."""
    F, J = world.shape[0], world.shape[1]
    part = np.zeros((chunks, J))
    for c in nb.prange(chunks):
        _reach_rows(world, parents, c * F // chunks, (c + 1) * F // chunks, part[c])
    for k in range(J):
        m = 0.0
        for c in range(chunks):
            m = max(m, part[c, k])
        reach[k] = max(reach[k], m + shell)
