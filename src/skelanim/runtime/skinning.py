"""Skinning: u = Σ wᵢ · Bᵢ(t) · Mᵢ⁻¹ · p (linear blend), and dual-quaternion skinning as an option."""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import mat3_to_quat, qmul, qconj, qrotate
from . import _kernels
from . import checks


def skinning_matrices(skeleton, world, out=None, backend="auto"):
    """Skinning matrices Bᵢ(t) · Mᵢ⁻¹ (N, J, 4, 4) for world matrices ``world`` (N, J, 4, 4) of
    ``skeleton`` (affine: the last rows stay [0 0 0 1]); ``out`` (N, J, 4, 4) is reused if given."""
    world = checks.matrices("world matrices", world, skeleton.num_joints)
    if backend != "numpy" and _kernels.available() and world.dtype == np.float32 and world.flags.c_contiguous:
        if out is None:
            out = np.empty_like(world)
        _kernels.affine_mul(world, skeleton.inverse_bind, out)
        return out
    return np.matmul(world, skeleton.inverse_bind, out=out)


def skin_lbs(mats, positions, joints, weights, normals=None, backend="auto"):
    """Linear blend skinning of V vertices for N characters.

    mats (N, J, 4, 4) skinning matrices; positions (V, 3) in bind space (file units); joints (V, K)
    int in [0, J); weights (V, K) normalized. Returns positions (N, V, 3) and, if ``normals`` (V, 3)
    is given, normals (N, V, 3) (transformed by the blended matrix and renormalized: exact for
    rotation and uniform scale). Shapes and joint indices are checked (DataError) before any kernel runs.
    """
    mats, positions, joints, weights, normals = checks.skin_inputs(mats, positions, joints, weights, normals)
    mats = np.asarray(mats, np.float32)
    positions = np.asarray(positions, np.float32)
    weights = np.asarray(weights, np.float32)
    N, V = mats.shape[0], positions.shape[0]
    if backend != "numpy" and _kernels.available():
        op = np.empty((N, V, 3), np.float32)
        on = np.empty((N, V, 3), np.float32) if normals is not None else np.empty((1, 1, 3), np.float32)
        nrm = np.asarray(normals, np.float32) if normals is not None else positions
        _kernels.skin(np.ascontiguousarray(mats), np.ascontiguousarray(positions), np.ascontiguousarray(nrm),
                      np.ascontiguousarray(joints, np.int32), np.ascontiguousarray(weights),
                      op, on, normals is not None)
        return (op, on) if normals is not None else op
    m34 = mats[:, :, :3, :]
    blended = np.zeros((N, V, 3, 4), np.float32)
    for k in range(joints.shape[1]):  # over the (at most 4) influence slots, not vertices
        blended += weights[None, :, k, None, None] * m34[:, joints[:, k]]
    p = np.einsum("nvij,vj->nvi", blended[..., :3], positions) + blended[..., 3]
    if normals is None:
        return p
    nn = np.einsum("nvij,vj->nvi", blended[..., :3], np.asarray(normals, np.float32))
    nn /= np.maximum(np.linalg.norm(nn, axis=-1, keepdims=True), 1e-20)
    return p, nn


def dual_quaternions(mats):
    """Unit dual quaternions (..., 2, 4) — real part, dual part — of the rigid part of (..., 4, 4)
    skinning matrices (their scale is dropped)."""
    mats = np.asarray(mats, np.float64)
    a = mats[..., :3, :3]
    a = a / np.linalg.norm(a, axis=-2, keepdims=True)
    qr = mat3_to_quat(a)
    t = np.concatenate([mats[..., :3, 3], np.zeros(mats.shape[:-2] + (1,))], -1)
    return np.stack([qr, 0.5 * qmul(t, qr)], -2)


def skin_dqs(mats, positions, joints, weights, normals=None):
    """Dual-quaternion skinning (Kavan et al.): no candy-wrapper collapse at twisted joints.

    Same inputs and outputs as :func:`skin_lbs`: mats (N, J, 4, 4), positions (V, 3), joints (V, K),
    weights (V, K), normals (V, 3) or None -> (N, V, 3). Uses the rigid part of each skinning matrix
    (scale is ignored).
    """
    mats, positions, joints, weights, normals = checks.skin_inputs(mats, positions, joints, weights, normals)
    mats = np.asarray(mats, np.float64)
    weights = np.asarray(weights, np.float64)
    dq = dual_quaternions(mats)
    qr, qd = dq[..., 0, :], dq[..., 1, :]
    R = qr[:, joints]                                           # (N, V, K, 4)
    D = qd[:, joints]
    sign = np.sign(np.sum(R * R[:, :, :1], -1, keepdims=True))
    sign[sign == 0] = 1
    w = weights[None, :, :, None] * sign
    br = (w * R).sum(2)
    bd = (w * D).sum(2)
    n = np.linalg.norm(br, axis=-1, keepdims=True)
    br, bd = br / n, bd / n
    trans = 2 * qmul(bd, qconj(br))[..., :3]
    p = qrotate(br, np.asarray(positions, np.float64)[None]) + trans
    if normals is None:
        return p.astype(np.float32)
    return p.astype(np.float32), qrotate(br, np.asarray(normals, np.float64)[None]).astype(np.float32)
