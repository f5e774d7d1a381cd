"""TRS <-> 4x4 column-vector matrices, batched."""
from __future__ import annotations

import numpy as np

from .quat import quat_to_mat3, mat3_to_quat


def trs_to_mat(t, r, s, out=None):
    """Translations (...,3), unit quaternions (...,4), scales (...,3) -> (...,4,4) = T @ R @ S."""
    t = np.asarray(t)
    rm = quat_to_mat3(r)
    shape = rm.shape[:-2]
    if out is None:
        out = np.empty(shape + (4, 4), rm.dtype)
    out[..., :3, :3] = rm * np.asarray(s)[..., None, :]
    out[..., :3, 3] = t
    out[..., 3, :3] = 0
    out[..., 3, 3] = 1
    return out


def mat_to_trs(m):
    """Decompose affine (...,4,4) without shear into translation, rotation (w >= 0), scale.

    A negative determinant is carried by the sign of the x scale.
    """
    m = np.asarray(m)
    t = m[..., :3, 3].copy()
    a = m[..., :3, :3]
    s = np.linalg.norm(a, axis=-2)
    det = np.linalg.det(a)
    s[..., 0] = np.where(det < 0, -s[..., 0], s[..., 0])
    rot = a / np.where(s == 0, 1, s)[..., None, :]
    return t, mat3_to_quat(rot), s


def invert_affine(m):
    """Inverse of affine matrices (...,4,4) (general 3x3 inverse, so scale is fine)."""
    m = np.asarray(m)
    out = np.zeros_like(m)
    ai = np.linalg.inv(m[..., :3, :3])
    out[..., :3, :3] = ai
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", ai, m[..., :3, 3])
    out[..., 3, 3] = 1
    return out
