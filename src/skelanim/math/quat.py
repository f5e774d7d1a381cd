"""Quaternion kernels over arrays of shape (..., 4), components x, y, z, w.

All functions broadcast over leading axes and keep the input dtype (float32 storage,
float64 when asked for by passing float64 arrays).
"""
from __future__ import annotations

import numpy as np

from ..errors import UsageError

_SMALL_ANGLE_DOT = 0.9995  # above this cosine, slerp falls back to normalized lerp


def qmul(a, b):
    """Hamilton product a * b (rotate by b first, then by a)."""
    a = np.asarray(a)
    b = np.asarray(b)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def qconj(q):
    q = np.asarray(q)
    out = q.copy()
    out[..., :3] *= -1
    return out


def qnormalize(q, eps=1e-12):
    q = np.asarray(q)
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    return q / np.maximum(n, eps).astype(q.dtype)


def qrotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q)
    v = np.asarray(v)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_mat3(q):
    """Unit quaternions (..., 4) to rotation matrices (..., 3, 3)."""
    q = np.asarray(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty(q.shape[:-1] + (3, 3), q.dtype if q.dtype.kind == "f" else np.float64)
    m[..., 0, 0] = 1 - 2 * (yy + zz)
    m[..., 0, 1] = 2 * (xy - wz)
    m[..., 0, 2] = 2 * (xz + wy)
    m[..., 1, 0] = 2 * (xy + wz)
    m[..., 1, 1] = 1 - 2 * (xx + zz)
    m[..., 1, 2] = 2 * (yz - wx)
    m[..., 2, 0] = 2 * (xz - wy)
    m[..., 2, 1] = 2 * (yz + wx)
    m[..., 2, 2] = 1 - 2 * (xx + yy)
    return m


def mat3_to_quat(m):
    """Rotation matrices (..., 3, 3) to unit quaternions (..., 4) with w >= 0 (Shepperd's method)."""
    m = np.asarray(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(m.shape[:-2] + (4,), m.dtype)
    # case w largest
    s = np.sqrt(np.maximum(1 + tr, 1e-30)) * 2
    qw = np.stack([(m[..., 2, 1] - m[..., 1, 2]) / s, (m[..., 0, 2] - m[..., 2, 0]) / s,
                   (m[..., 1, 0] - m[..., 0, 1]) / s, 0.25 * s], -1)
    s = np.sqrt(np.maximum(1 + m00 - m11 - m22, 1e-30)) * 2
    qx = np.stack([0.25 * s, (m[..., 0, 1] + m[..., 1, 0]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s,
                   (m[..., 2, 1] - m[..., 1, 2]) / s], -1)
    s = np.sqrt(np.maximum(1 - m00 + m11 - m22, 1e-30)) * 2
    qy = np.stack([(m[..., 0, 1] + m[..., 1, 0]) / s, 0.25 * s, (m[..., 1, 2] + m[..., 2, 1]) / s,
                   (m[..., 0, 2] - m[..., 2, 0]) / s], -1)
    s = np.sqrt(np.maximum(1 - m00 - m11 + m22, 1e-30)) * 2
    qz = np.stack([(m[..., 0, 2] + m[..., 2, 0]) / s, (m[..., 1, 2] + m[..., 2, 1]) / s, 0.25 * s,
                   (m[..., 1, 0] - m[..., 0, 1]) / s], -1)
    kk = k[..., None]
    q = np.where(kk == 0, qw, np.where(kk == 1, qx, np.where(kk == 2, qy, qz)))
    q = np.where(q[..., 3:4] < 0, -q, q)
    return qnormalize(q)


def hemisphere_align(q, ref):
    """Flip q to the hemisphere of ref (same rotation, dot(q, ref) >= 0)."""
    d = np.sum(q * ref, axis=-1, keepdims=True)
    return np.where(d < 0, -q, q)


def nlerp(a, b, t):
    """Normalized lerp along the shortest path; t broadcasts against a[..., :1]."""
    t = np.asarray(t, dtype=a.dtype)
    b = hemisphere_align(b, a)
    return qnormalize(a + (b - a) * t)


def slerp(a, b, t):
    """Spherical linear interpolation along the shortest path, stable at small angles.

    ``t`` broadcasts against ``a[..., :1]`` (pass shape (..., 1) for per-item factors).
    """
    a = np.asarray(a)
    b = np.asarray(b)
    t = np.asarray(t, dtype=a.dtype)
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    small = d > _SMALL_ANGLE_DOT
    theta = np.arccos(np.minimum(d, 1))
    sin_t = np.sin(theta)
    safe = np.where(small, 1, sin_t)
    wa = np.where(small, 1 - t, np.sin((1 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    q = wa * a + wb * b
    return qnormalize(q).astype(a.dtype, copy=False)


def qangle(a, b):
    """Rotation angle (radians) between unit quaternions a and b, in [0, pi]."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    r = qmul(qconj(a), b)          # atan2 form: accurate for tiny angles too
    return 2 * np.arctan2(np.linalg.norm(r[..., :3], axis=-1), np.abs(r[..., 3]))


def quat_from_axis_angle(axis, angle):
    """Unit quaternions (..., 4) of rotations by ``angle`` (..., **radians**) about ``axis`` (..., 3;
    normalized here). (:func:`quat_from_euler` and :func:`quat_to_euler` take degrees, as BVH does.)"""
    axis = np.asarray(axis, np.float64)
    angle = np.asarray(angle, np.float64)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-30)
    h = angle[..., None] * 0.5
    return np.concatenate([axis * np.sin(h), np.cos(h)], axis=-1)


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def quat_from_euler(angles_deg, order: str):
    """Euler angles (..., k) in **degrees** (BVH's unit; :func:`quat_from_axis_angle` and
    ``skelanim.tensor`` take radians) applied as R = R[order[0]] @ R[order[1]] @ ... (BVH convention).
    The inverse: :func:`quat_to_euler`."""
    angles = np.asarray(angles_deg, np.float64)
    q = None
    for i, ax in enumerate(order.upper()):
        qi = quat_from_axis_angle(np.broadcast_to(_AXES[ax], angles.shape[:-1] + (3,)),
                                  np.radians(angles[..., i]))
        q = qi if q is None else qmul(q, qi)
    return q


def quat_to_euler(q, order: str) -> np.ndarray:
    """Unit quaternions (..., 4) -> Euler angles (..., 3) in degrees with
    R = R[order[0]](a0) · R[order[1]](a1) · R[order[2]](a2) (the BVH convention,
    inverse of :func:`skelanim.math.quat_from_euler`)."""
    if not isinstance(order, str) or sorted(order.upper()) != ["X", "Y", "Z"]:
        raise UsageError(f"rotation order {order!r} is not a permutation of XYZ")
    order = order.upper()
    if np.ndim(q) < 1 or np.shape(q)[-1] != 4:
        raise UsageError(f"quat_to_euler: quaternions must be (..., 4) x, y, z, w, got shape {np.shape(q)}")
    i, j, k = ("XYZ".index(c) for c in order)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)    # float32 keys are unit to ~1e-7 only
    R = quat_to_mat3(q)
    sj = np.clip(e * R[..., i, k], -1.0, 1.0)
    # the middle angle from atan2 (its cosine is the length of the row's other two entries): arcsin
    # alone turned a 1e-8 error in a -90 degree quaternion's length into 0.015 degrees
    aj = np.arctan2(sj, np.hypot(R[..., i, i], R[..., i, j]))
    ai = np.arctan2(-e * R[..., j, k], R[..., k, k])
    ak = np.arctan2(-e * R[..., i, j], R[..., i, i])
    lock = np.abs(sj) > 1 - 1e-12                        # gimbal lock: put the freedom on the first axis
    if lock.any():
        ai = np.where(lock, np.arctan2(e * R[..., k, j], R[..., j, j]), ai)
        ak = np.where(lock, 0.0, ak)
    return np.degrees(np.stack([ai, aj, ak], -1))
