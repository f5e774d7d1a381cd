"""Local joint matrices -> world matrices, level by level over the whole batch."""
from __future__ import annotations

import numpy as np

from ..math import trs_to_mat
from . import _kernels
from ._batch import check_mats, check_pose, flat
from .buffers import empty_aligned


def local_to_world(skeleton, local, out=None, root=None, backend="auto"):
    """World matrices (..., J, 4, 4) from local matrices (..., J, 4, 4), any leading batch shape;
    ``root`` (..., 4, 4) is optional. Plain parent products: a skeleton with other inheritance
    modes needs its TRS pose (``pose_to_world``). The dtype of ``local`` is kept: float32 (the
    storage type) takes the compiled kernel; float64 gives float64 worlds by the NumPy path, for
    a caller who built its matrices in double precision on purpose."""
    local = np.asarray(local)
    lead = check_mats(local, skeleton.num_joints, "local_to_world")
    if local.ndim != 4:
        res = local_to_world(skeleton, flat(local, 3), None, None if root is None else flat(root, 2), backend)
        res = res.reshape(lead + res.shape[1:])
        if out is not None:
            out[...] = res
            return out
        return res
    if out is None:
        out = np.empty_like(local)
    if backend != "numpy" and _kernels.available() and root is None and local.dtype == np.float32:
        _kernels.local_to_world(np.ascontiguousarray(local), skeleton.parents, out)
        return out
    p = skeleton.parents
    lv0 = skeleton.levels[0]
    out[:, lv0] = local[:, lv0] if root is None else np.asarray(root)[:, None] @ local[:, lv0]
    for lv in skeleton.levels[1:]:
        out[:, lv] = out[:, p[lv]] @ local[:, lv]
    return out


def local_matrices(skeleton, pose):
    """Local matrices (N, J, 4, 4) T · R · S of a TRS pose (normal inheritance; see
    ``inherit_to_world`` for the other modes)."""
    return trs_to_mat(*pose)


def inherit_to_world(skeleton, pose, out=None):
    """NumPy reference of the inheritance modes (``Skeleton.inherit_mode``), level by level:
    unscaled worlds U (N, J, 4, 4) and inherited scales s̃ (N, J, 3), world = U · diag(s̃)."""
    T, R, S = (np.asarray(x) for x in pose)
    N, J = T.shape[:2]
    dt = np.result_type(T.dtype, np.float32)
    U = trs_to_mat(T, R, np.ones_like(S)).astype(dt)
    inh = np.asarray(S, dt).copy()
    p, mode, src = skeleton.parents, skeleton.inherit_mode, skeleton.inherit_source
    for lv in skeleton.levels[1:]:
        sp = inh[:, p[lv]]                                       # (N, L, 3) parents' inherited scale
        loc = U[:, lv].copy()                                    # [R | t]
        loc[..., :3, 3] *= sp
        normal = mode[lv] == 0
        loc[:, normal, :3, :3] *= sp[:, normal, :, None]         # diag(s̃_p) · R
        k = src[lv]
        has = (~normal) & (k >= 0)
        inh[:, lv[has]] *= inh[:, k[has]]
        U[:, lv] = U[:, p[lv]] @ loc
    if out is None:
        out = np.empty((N, J, 4, 4), dt)
    out[...] = U
    out[..., :3, :3] *= inh[:, :, None, :]
    return out


def pose_to_world(skeleton, pose, out=None, backend="auto"):
    """World matrices (..., J, 4, 4) float32 straight from a local TRS pose with any leading batch
    shape (translations (..., J, 3), rotations (..., J, 4), scales (..., J, 3); one kernel on the
    fast path: TRS -> matrix -> parent product in float32, no local-matrix array). Rotations are
    taken as unit quaternions, as clips, blends and layers give them: they are not normalized here
    (a quaternion of length k scales its matrix by k²; ``skelanim.math.qnormalize`` first if a pose
    is built by hand)."""
    return _pose_to_world(skeleton, pose, out, backend, "pose_to_world")


def pose_to_world_f64(skeleton, pose, out=None, backend="auto"):
    """As ``pose_to_world``, with each joint's local 3x3 and its parent product evaluated in float64
    (rounded to float32 per joint): the worlds compression measures its error on (``compress.error``,
    the encoder's search mirrors this arithmetic), kept apart so that its figures and encoded bytes
    do not move with the float32 kernel's rounding. Inheritance modes and the NumPy path are
    ``pose_to_world``'s."""
    return _pose_to_world(skeleton, pose, out, backend, "pose_to_world_f64")


def _pose_to_world(skeleton, pose, out, backend, kernel):
    lead = check_pose(pose, skeleton.num_joints, "pose_to_world")
    from .pose import Pose
    if not isinstance(pose, Pose):                  # a (T, R, S) tuple or list
        pose = Pose(*pose)
    if len(lead) != 1:
        res = _pose_to_world(skeleton, Pose(*(flat(x, 2) for x in pose)), None, backend, kernel)
        res = res.reshape(lead + res.shape[1:])
        if out is not None:
            out[...] = res
            return out
        return res
    if backend != "numpy" and _kernels.available():
        N, J = pose.translations.shape[:2]
        if out is None:
            out = empty_aligned((N, J, 4, 4))          # one matrix per cache line
        trs = [np.ascontiguousarray(x, np.float32) for x in pose]
        if skeleton.compensates_scale:
            _kernels.pose_to_world_inherit(*trs, skeleton.parents, skeleton.inherit_mode, skeleton.inherit_source, out)
        else:
            getattr(_kernels, kernel)(*trs, skeleton.parents, out)
        return out
    if skeleton.compensates_scale:
        return inherit_to_world(skeleton, pose, out=out)
    return local_to_world(skeleton, local_matrices(skeleton, pose), out=out, backend="numpy")
