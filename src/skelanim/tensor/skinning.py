"""Skinning on tensors: linear blend and dual quaternions, any leading batch shape, differentiable
in the matrices (and so in the pose through :func:`skelanim.tensor.fk`) and in the rest vertices."""
from __future__ import annotations

import torch

from ..errors import DataError
from .rotations import matrix_to_quat, quat_mul, _safe_normalize

__all__ = ["skin_lbs", "skin_dqs"]


def _inputs(mats, positions, joints, weights):
    positions = torch.as_tensor(positions, dtype=mats.dtype, device=mats.device)
    joints = torch.as_tensor(joints, device=mats.device).long()
    weights = torch.as_tensor(weights, dtype=mats.dtype, device=mats.device)
    if (mats.shape[-2:] != (4, 4) or mats.dim() < 3 or positions.dim() != 2 or positions.shape[1] != 3
            or joints.shape != weights.shape or joints.shape[0] != positions.shape[0]):
        raise DataError(f"skinning: expected matrices (..., J, 4, 4), positions (V, 3), joints and weights (V, K); "
                        f"got {tuple(mats.shape)}, {tuple(positions.shape)}, {tuple(joints.shape)}, {tuple(weights.shape)}")
    if joints.numel() and (int(joints.max()) >= mats.shape[-3] or int(joints.min()) < 0):
        raise DataError(f"skin joint index {int(joints.max())} out of range for {mats.shape[-3]} joints")
    return positions, joints, weights


def skin_lbs(mats, positions, joints, weights):
    """Linear blend skinning: u = Σₖ wₖ · M[jₖ] · p. mats (..., J, 4, 4) skinning matrices
    (``skinning_matrices``), positions (V, 3), joints (V, K), weights (V, K) -> (..., V, 3)."""
    positions, joints, weights = _inputs(mats, positions, joints, weights)
    m = mats[..., :3, :]
    blended = 0
    for k in range(joints.shape[1]):        # over the (few) influence slots, not vertices
        blended = blended + weights[:, k, None, None] * m.index_select(-3, joints[:, k])
    return (blended[..., :3] @ positions[..., None])[..., 0] + blended[..., 3]


def skin_dqs(mats, positions, joints, weights):
    """Dual-quaternion skinning (Kavan et al. 2007) of the rigid part of each skinning matrix:
    (..., J, 4, 4), (V, 3), (V, K), (V, K) -> (..., V, 3). Scale is ignored, as in skelanim.skin_dqs."""
    positions, joints, weights = _inputs(mats, positions, joints, weights)
    a = mats[..., :3, :3]
    a = a / torch.linalg.norm(a, dim=-2, keepdim=True)
    qr = matrix_to_quat(a)                                           # (..., J, 4)
    t = torch.cat([mats[..., :3, 3], torch.zeros_like(mats[..., :1, 3])], -1)
    qd = 0.5 * quat_mul(t, qr)
    R0 = qr.index_select(-2, joints[:, 0])
    br = 0
    bd = 0
    for k in range(joints.shape[1]):
        Rk = qr.index_select(-2, joints[:, k])
        Dk = qd.index_select(-2, joints[:, k])
        sign = torch.where((Rk * R0).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(mats.dtype)
        w = weights[:, k, None] * sign
        br = br + w * Rk
        bd = bd + w * Dk
    n = torch.linalg.norm(br, dim=-1, keepdim=True)
    br, bd = br / n, bd / n
    conj = br * torch.tensor([-1.0, -1.0, -1.0, 1.0], dtype=mats.dtype, device=mats.device)
    trans = 2 * quat_mul(bd, conj)[..., :3]
    u, w_ = br[..., :3], br[..., 3:]
    p = positions.expand(br.shape[:-1] + (3,))
    tt = 2.0 * torch.cross(u, p, dim=-1)
    return p + w_ * tt + torch.cross(u, tt, dim=-1) + trans
