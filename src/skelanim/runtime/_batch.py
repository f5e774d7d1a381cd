"""Leading batch shapes for the runtime: every operation takes poses and matrices with any leading
shape ``(..., J, ...)`` (a padded (clips, frames, joints) array included), flattens it to the kernels'
(N, J, ...) and gives the result back in the caller's shape, or says which shape it wants."""
from __future__ import annotations

import numpy as np

from ..errors import DataError


def check_pose(pose, J, what="pose"):
    """Validate T (..., J, 3), R (..., J, 4), S (..., J, 3); return the leading shape."""
    try:
        T, R, S = (np.asarray(x) for x in pose)
    except (TypeError, ValueError):           # None, one array, a 2-tuple...
        got = f"an array of shape {np.shape(pose)}" if isinstance(pose, np.ndarray) else type(pose).__name__
        raise DataError(f"{what}: expected a pose (translations, rotations, scales): a skelanim.runtime.Pose or "
                        f"a 3-tuple of arrays, got {got}") from None
    lead = T.shape[:-2]
    if (T.ndim < 2 or T.shape[-2:] != (J, 3) or R.shape != lead + (J, 4) or S.shape != lead + (J, 3)):
        raise DataError(f"{what}: expected translations (..., {J}, 3), rotations (..., {J}, 4) and scales "
                        f"(..., {J}, 3) for this {J}-joint skeleton, got {T.shape}, {R.shape}, {S.shape}")
    return lead


def check_mats(m, J, what="matrices"):
    """Validate (..., J, 4, 4); return the leading shape."""
    m = np.asarray(m)
    if m.ndim < 3 or m.shape[-3:] != (J, 4, 4):
        raise DataError(f"{what}: expected (..., {J}, 4, 4) for this {J}-joint skeleton, got {m.shape}")
    return m.shape[:-3]


def flat(x, tail):
    """(..., *tail) -> (N, *tail), a view when possible."""
    x = np.asarray(x)
    return x.reshape((-1,) + tuple(x.shape[x.ndim - tail:]))
