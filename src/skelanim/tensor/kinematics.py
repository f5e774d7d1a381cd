"""Forward kinematics on tensors, level by level over the hierarchy: one batched matrix product per
depth level (the joints of a level all have their parents in the level before), never a Python
loop over joints. Any leading batch shape; autograd flows to rotations, translations and scales."""
from __future__ import annotations

import numpy as np
import torch

from ..errors import DataError
from .rotations import quat_to_matrix, sixd_to_matrix, axis_angle_to_matrix, euler_to_matrix

__all__ = ["fk", "fk_positions", "to_matrix", "skinning_matrices"]

_plans = {}


def _parents(skeleton):
    p = getattr(skeleton, "parents", skeleton)
    p = np.asarray(p.detach().cpu() if isinstance(p, torch.Tensor) else p, np.int64)
    if p.ndim != 1 or not all(-1 <= q < j for j, q in enumerate(p.tolist())):
        raise DataError("parents must be a (J,) table sorted parent-first (parents[j] < j, -1 for roots)")
    return p


def _plan(parents, device):
    key = (parents.tobytes(), str(device))
    plan = _plans.get(key)
    if plan is None:
        depth = np.zeros(len(parents), np.int64)
        for j, q in enumerate(parents.tolist()):
            depth[j] = 0 if q < 0 else depth[q] + 1
        levels = [np.nonzero(depth == d)[0] for d in range(int(depth.max(initial=-1)) + 1)]
        slot = np.empty(len(parents), np.int64)          # a joint's position inside its level
        for lv in levels:
            slot[lv] = np.arange(len(lv))
        order = np.concatenate(levels)
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        t = lambda a: torch.as_tensor(a, dtype=torch.long, device=device)
        bounds = np.concatenate([[0], np.cumsum([len(lv) for lv in levels])]).tolist()
        plan = (t(order), bounds, [None] + [t(slot[parents[lv]]) for lv in levels[1:]], t(inverse))
        if len(_plans) > 64:
            _plans.clear()
        _plans[key] = plan
    return plan


def to_matrix(rotations, rotation="auto"):
    """Rotation matrices (..., 3, 3) from rotations in any representation: ``"quat"`` (..., 4)
    x, y, z, w; ``"6d"`` (..., 6); ``"matrix"`` (..., 3, 3); ``"axis_angle"`` (..., 3); or
    ``"euler:ORDER"`` (..., 3) radians (e.g. ``"euler:ZYX"``). ``"auto"`` tells quat / 6d / matrix
    apart by shape (a 3-vector is ambiguous: name it). NumPy arrays are taken as tensors."""
    r = rotations if isinstance(rotations, torch.Tensor) else torch.as_tensor(np.asarray(rotations))
    if not (r.is_floating_point() and r.ndim >= 1):
        raise DataError(f"rotations must be floating point (..., R), got {r.dtype} of shape {tuple(r.shape)}")
    if rotation == "auto":
        if r.shape[-2:] == (3, 3):
            rotation = "matrix"
        elif r.shape[-1] == 4:
            rotation = "quat"
        elif r.shape[-1] == 6:
            rotation = "6d"
        else:
            raise DataError(f"rotations of shape {tuple(r.shape)}: say rotation='axis_angle' or 'euler:ORDER'")
    if rotation == "quat":
        return quat_to_matrix(r)
    if rotation == "6d":
        return sixd_to_matrix(r)
    if rotation == "matrix":
        return r
    if rotation == "axis_angle":
        return axis_angle_to_matrix(r)
    if isinstance(rotation, str) and rotation.startswith("euler:"):
        return euler_to_matrix(r, rotation.split(":", 1)[1])
    raise DataError(f"unknown rotation representation {rotation!r} (quat, 6d, matrix, axis_angle, euler:ORDER)")


def fk(skeleton, rotations, translations=None, scales=None, rotation="auto", root=None):
    """World matrices (..., J, 4, 4) of local poses: ``rotations`` (..., J, R) in the representation
    ``rotation`` (see :func:`to_matrix`), ``translations`` (..., J, 3) (default: the skeleton's rest
    translations), ``scales`` (..., J, 3) (default 1). ``skeleton`` is a :class:`skelanim.Skeleton`
    or a parent table. Local matrix = T · R · S, world = parent world @ local (skelanim's
    ``pose_to_world``; segment scale compensation is not applied). ``root`` (..., 4, 4) optional.
    """
    parents = _parents(skeleton)
    J = len(parents)
    R = to_matrix(rotations, rotation)
    if R.shape[-3] != J:
        raise DataError(f"fk: rotations have {R.shape[-3]} joints, the skeleton {J}")
    dev, dt = R.device, R.dtype
    if translations is None:
        rest = getattr(skeleton, "rest_translations", None)
        if rest is None:
            raise DataError("fk: translations are required when a parent table is given")
        translations = torch.as_tensor(np.asarray(rest), dtype=dt, device=dev)
    t = torch.as_tensor(translations, dtype=dt, device=dev)
    if t.shape[-2:] != (J, 3):
        raise DataError(f"fk: translations have shape {tuple(t.shape)}, expected (..., {J}, 3)")
    A = R if scales is None else R * torch.as_tensor(scales, dtype=dt, device=dev)[..., None, :]
    lead = torch.broadcast_shapes(A.shape[:-3], t.shape[:-2])
    A = A.expand(lead + (J, 3, 3))
    t = t.expand(lead + (J, 3))
    order, bounds, pslot, inverse = _plan(parents, dev)
    A = A.index_select(-3, order)              # joints in level order: each level is one slice
    t = t.index_select(-2, order)
    wA, wt = [], []
    for k in range(len(bounds) - 1):
        a = A[..., bounds[k]:bounds[k + 1], :, :]
        b = t[..., bounds[k]:bounds[k + 1], :]
        if k == 0:
            if root is not None:
                root = torch.as_tensor(root, dtype=dt, device=dev)
                b = (root[..., None, :3, :3] @ b[..., None])[..., 0] + root[..., None, :3, 3]
                a = root[..., None, :3, :3] @ a
        else:
            pa = wA[-1].index_select(-3, pslot[k])
            pb = wt[-1].index_select(-2, pslot[k])
            b = (pa @ b[..., None])[..., 0] + pb
            a = pa @ a
        wA.append(a)
        wt.append(b)
    A = torch.cat(wA, -3).index_select(-3, inverse)
    t = torch.cat(wt, -2).index_select(-2, inverse)
    top = torch.cat([A, t[..., None]], -1)
    bottom = torch.zeros(lead + (J, 1, 4), dtype=dt, device=dev)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], -2)


def fk_positions(skeleton, rotations, translations=None, scales=None, rotation="auto", root=None):
    """World joint positions (..., J, 3) (the translation column of :func:`fk`)."""
    return fk(skeleton, rotations, translations, scales, rotation, root)[..., :3, 3]


def skinning_matrices(skeleton, world):
    """Bᵢ · Mᵢ⁻¹ (..., J, 4, 4) from world matrices and the skeleton's inverse bind matrices."""
    ib = torch.as_tensor(np.asarray(skeleton.inverse_bind), dtype=world.dtype, device=world.device)
    return world @ ib
