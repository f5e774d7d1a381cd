"""Rotation conversions on tensors whose gradients stay finite everywhere, the singular points
included: the identity (axis-angle 0, quaternion (0, 0, 0, ±1)), 180° (trace −1) and gimbal lock
(the middle Euler angle at ±90°, or 0 / 180° for proper Euler orders).

How: every square root and division that meets 0 at a singular point is evaluated on a substituted
safe argument and the result picked with ``torch.where`` (the "double where": ``where`` sends
gradients down both branches, so the unused branch must be finite too), small angles use Taylor
series, and matrix -> quaternion picks the best-conditioned of four candidates (Shepperd's method).
These are the failure cases of PyTorch3D #119 (matrix_to_quaternion at the identity), kornia #1653
(at 180°), kornia #1715 / #3949 (axis-angle at 0) and kornia #4237 (the −1 identity), all tested.
"""
from __future__ import annotations

import torch

__all__ = ["quat_to_matrix", "matrix_to_quat", "axis_angle_to_quat", "quat_to_axis_angle",
           "axis_angle_to_matrix", "matrix_to_axis_angle", "sixd_to_matrix", "matrix_to_sixd",
           "euler_to_matrix", "matrix_to_euler", "quat_to_sixd", "sixd_to_quat", "quat_mul",
           "quat_normalize", "EULER_ORDERS"]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ")
_AX = {"X": 0, "Y": 1, "Z": 2}


def _eps(x):
    return 1e-12 if x.dtype == torch.float64 else 1e-7


def _safe_sqrt(x):
    """sqrt(max(x, 0)) with a zero (not infinite) gradient where x <= 0."""
    pos = x > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, x, torch.ones_like(x))), torch.zeros_like(x))


def _safe_atan2(y, x):
    """atan2 with a zero gradient at (0, 0) (its value there is 0)."""
    ok = (x * x + y * y) > 0
    return torch.where(ok, torch.atan2(torch.where(ok, y, torch.zeros_like(y)), torch.where(ok, x, torch.ones_like(x))),
                       torch.zeros_like(x))


def _safe_normalize(v, eps=None):
    n2 = (v * v).sum(-1, keepdim=True)
    ok = n2 > (1e-30 if eps is None else eps)
    n = torch.sqrt(torch.where(ok, n2, torch.ones_like(n2)))
    return torch.where(ok, v / n, v)


def quat_normalize(q):
    """Unit quaternions (..., 4); a zero quaternion stays zero (finite gradient)."""
    return _safe_normalize(q)


def quat_mul(a, b):
    """Hamilton product a * b (..., 4), x, y, z, w (rotate by b first, then by a)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw,
                        aw * bw - ax * bx - ay * by - az * bz], -1)


def quat_to_matrix(q):
    """Quaternions (..., 4), x, y, z, w, to rotation matrices (..., 3, 3); non-unit quaternions are
    normalized (the result depends on the direction of q only)."""
    x, y, z, w = q.unbind(-1)
    n2 = (q * q).sum(-1)
    s = 2.0 / torch.where(n2 > 0, n2, torch.ones_like(n2))
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    return torch.stack([1 - (yy + zz), xy - wz, xz + wy,
                        xy + wz, 1 - (xx + zz), yz - wx,
                        xz - wy, yz + wx, 1 - (xx + yy)], -1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m):
    """Rotation matrices (..., 3, 3) to unit quaternions (..., 4), x, y, z, w (Shepperd's method:
    the best-conditioned of four candidates, so no division by a small number; w >= 0 when w is the
    largest component)."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 2|w|, 2|x|, 2|y|, 2|z|
    a = _safe_sqrt(torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                                1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1))
    cand = torch.stack([
        torch.stack([m21 - m12, m02 - m20, m10 - m01, a[..., 0] ** 2], -1),
        torch.stack([a[..., 1] ** 2, m10 + m01, m02 + m20, m21 - m12], -1),
        torch.stack([m10 + m01, a[..., 2] ** 2, m21 + m12, m02 - m20], -1),
        torch.stack([m02 + m20, m21 + m12, a[..., 3] ** 2, m10 - m01], -1),
    ], -2)                                                            # (..., 4 candidates, 4)
    cand = cand / (2.0 * torch.clamp(a, min=0.1))[..., None]
    best = a.argmax(-1, keepdim=True)                                 # max a >= 1 for a rotation
    q = torch.gather(cand, -2, best[..., None].expand(best.shape + (4,))).squeeze(-2)
    return _safe_normalize(q)


def axis_angle_to_quat(v):
    """Axis-angle vectors (..., 3) (direction = axis, length = angle in radians) to unit
    quaternions (..., 4), x, y, z, w. Taylor series near 0: finite gradient at the identity."""
    t2 = (v * v).sum(-1, keepdim=True)
    small = t2 < 1e-6
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    k = torch.where(small, 0.5 - t2 / 48.0, torch.sin(t * 0.5) / t)      # sin(θ/2) / θ
    c = torch.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, torch.cos(t * 0.5))
    return torch.cat([v * k, c], -1)


def quat_to_axis_angle(q):
    """Quaternions (..., 4), x, y, z, w (any length, either sign) to axis-angle (..., 3), angle in
    [0, π]. Finite gradients at the identity (either sign, any length) and at 180°."""
    sign = torch.where(q[..., 3:] < 0, -torch.ones_like(q[..., 3:]), torch.ones_like(q[..., 3:]))
    q = q * sign
    v, w = q[..., :3], q[..., 3:]
    s2 = (v * v).sum(-1, keepdim=True)
    small = s2 < 1e-8 * torch.clamp(w * w, min=1e-30)          # |v| / w below 1e-4
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    w_safe = torch.where(small, w, torch.ones_like(w))
    x2 = s2 / (w_safe * w_safe)
    k = torch.where(small, 2.0 / w_safe * (1.0 - x2 / 3.0), 2.0 * torch.atan2(s, w) / s)   # θ / |v|
    return v * k


def axis_angle_to_matrix(v):
    """Axis-angle (..., 3) to rotation matrices (..., 3, 3)."""
    return quat_to_matrix(axis_angle_to_quat(v))


def matrix_to_axis_angle(m):
    """Rotation matrices (..., 3, 3) to axis-angle (..., 3) (through the quaternion, which keeps
    the gradients finite at the identity and at 180°, unlike acos((trace − 1) / 2))."""
    return quat_to_axis_angle(matrix_to_quat(m))


def sixd_to_matrix(d):
    """The continuous 6D representation of Zhou et al. (CVPR 2019), (..., 6) = the first two columns
    of the matrix, to rotation matrices (..., 3, 3) by Gram-Schmidt."""
    a1, a2 = d[..., 0:3], d[..., 3:6]
    b1 = _safe_normalize(a1)
    b2 = _safe_normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


def matrix_to_sixd(m):
    """Rotation matrices (..., 3, 3) to 6D (..., 6): the first column, then the second."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], -1)


def quat_to_sixd(q):
    return matrix_to_sixd(quat_to_matrix(q))


def sixd_to_quat(d):
    return matrix_to_quat(sixd_to_matrix(d))


def _axis_matrix(axis, angle):
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = [o, z, z, z, c, -s, z, s, c]
    elif axis == 1:
        rows = [c, z, s, z, o, z, -s, z, c]
    else:
        rows = [c, -s, z, s, c, z, z, z, o]
    return torch.stack(rows, -1).reshape(angle.shape + (3, 3))


def _order(order):
    o = str(order).upper()
    if o not in EULER_ORDERS:
        from ..errors import DataError
        raise DataError(f"Euler order {order!r} is not one of {', '.join(EULER_ORDERS)}")
    return [_AX[c] for c in o]


def euler_to_matrix(angles, order="XYZ"):
    """Euler angles (..., 3) in radians to rotation matrices (..., 3, 3):
    R = R[order[0]](a0) @ R[order[1]](a1) @ R[order[2]](a2)."""
    i, j, k = _order(order)
    return _axis_matrix(i, angles[..., 0]) @ _axis_matrix(j, angles[..., 1]) @ _axis_matrix(k, angles[..., 2])


def matrix_to_euler(m, order="XYZ"):
    """Rotation matrices (..., 3, 3) to Euler angles (..., 3) in radians for ``order`` (inverse of
    :func:`euler_to_matrix`). The middle angle is in [−π/2, π/2] (Tait-Bryan) or [0, π] (proper
    Euler). At gimbal lock the last angle is set to 0 and the first carries the whole rotation; the
    gradients stay finite there."""
    i, j, k = _order(order)
    eps = _eps(m)
    if i != k:                                            # Tait-Bryan
        s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
        cb = _safe_sqrt(m[..., i, i] ** 2 + m[..., i, j] ** 2)
        b = torch.atan2(s * m[..., i, k], cb)
        lock = cb < 1e3 * eps
        a_free = _safe_atan2(-s * m[..., j, k], m[..., k, k])
        g_free = _safe_atan2(-s * m[..., i, j], m[..., i, i])
        a_lock = _safe_atan2(s * m[..., k, j], m[..., j, j])
    else:                                                 # proper Euler: R_i R_j R_i
        k2 = 3 - i - j
        s = 1.0 if (i, j, k2) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
        sb = _safe_sqrt(m[..., i, j] ** 2 + m[..., i, k2] ** 2)
        b = torch.atan2(sb, m[..., i, i])
        lock = sb < 1e3 * eps
        a_free = _safe_atan2(m[..., j, i], -s * m[..., k2, i])
        g_free = _safe_atan2(m[..., i, j], s * m[..., i, k2])
        # locked at β = 0 (R = R_i(α)) or β = π (R = R_i(α) R_j(π), which negates column k2)
        flip = torch.where(m[..., i, i] > 0, -s * torch.ones_like(b), s * torch.ones_like(b))
        a_lock = _safe_atan2(flip * m[..., j, k2], m[..., j, j])
    a = torch.where(lock, a_lock, a_free)
    g = torch.where(lock, torch.zeros_like(g_free), g_free)
    return torch.stack([a, b, g], -1)
