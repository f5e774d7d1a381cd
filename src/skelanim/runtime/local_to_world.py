"""Local joint matrices -> world matrices, level by level over the whole batch."""
from __future__ import annotations

import numpy as np

from ..math import trs_to_mat
from . import _kernels
from . import checks


def local_to_world(skeleton, local, out=None, root=None, backend="auto"):
    """World matrices (N, J, 4, 4) from local matrices (N, J, 4, 4); ``root`` (N,4,4) is optional."""
    local = checks.matrices("local matrices", local, skeleton.num_joints)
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
    """Local matrices (N, J, 4, 4) of a TRS pose, with segment scale compensation applied."""
    local = trs_to_mat(*pose)
    ssc = np.nonzero(skeleton.scale_compensate)[0]
    if len(ssc):
        local[:, ssc, :3, :3] /= np.asarray(pose.scales)[:, skeleton.parents[ssc], :, None]
    return local


def pose_to_world(skeleton, pose, out=None, backend="auto"):
    """World matrices (N, J, 4, 4) straight from a local TRS pose (one kernel on the fast path:
    TRS -> matrix -> parent product, no local-matrix array).

    ``pose``: a :class:`Pose` of N characters, translations (N, J, 3) in file units, rotations
    (N, J, 4) unit quaternions x, y, z, w, scales (N, J, 3); J = ``skeleton.num_joints``."""
    checks.pose("pose", pose, skeleton.num_joints)
    if backend != "numpy" and _kernels.available():
        N, J = pose.translations.shape[:2]
        if out is None:
            out = np.empty((N, J, 4, 4), np.float32)
        trs = [np.ascontiguousarray(x, np.float32) for x in pose]
        if skeleton.compensates_scale:
            _kernels.pose_to_world_ssc(*trs, skeleton.parents, skeleton.scale_compensate, out)
        else:
            _kernels.pose_to_world(*trs, skeleton.parents, out)
        return out
    return local_to_world(skeleton, local_matrices(skeleton, pose), out=out, backend="numpy")
