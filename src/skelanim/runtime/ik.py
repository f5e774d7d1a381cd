"""Inverse kinematics after the pose, before skinning: two-bone IK and aim (look-at), batched.

Both solvers read model-space matrices (N, J, 4, 4) and return *local* rotation corrections
(N, 4): the joint's local rotation becomes ``r · correction`` (ozz's IKTwoBoneJob / IKAimJob
outputs), weighted as ``slerp(identity, correction, weight)``. Only rotations change, so bone
lengths are kept.

Two-bone (shoulder–elbow–hand, hip–knee–foot): with a = |mid − start|, b = |end − mid| and the
target at distance d (softened near full extension when ``soft`` < 1, as ozz: past s·(a+b) the
reach approaches a+b exponentially), the mid joint goes to the point of the circle of valid
elbows that lies towards the ``pole`` direction (rotated by ``twist`` about the start→target
axis): start is rotated (shortest arc) to bring mid there, then mid (shortest arc) to bring end
onto the target. Unreachable targets give the straight chain pointing at them (``reached`` False).

Aim: rotates a joint so that its local ``forward`` axis points at the target, then about that
axis so that its local ``up`` axis lies in the plane of forward and ``pole``. Over a chain
(spine → neck → head), each joint turns the chain's tip towards the target by its own weight, the
tip last (weight 1 makes the tip aim exactly).
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import qmul, qconj, qnormalize, slerp, mat3_to_quat, qrotate

__all__ = ["two_bone_ik", "aim_ik", "apply_corrections", "from_to", "weighted"]

_EPS = 1e-9


def _unit(v, fallback=None):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > _EPS
    out = v / np.where(ok, n, 1.0)
    if fallback is not None:
        out = np.where(ok, out, fallback)
    return out, n[..., 0]


def _any_perpendicular(u):
    helper = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    p, _ = _unit(np.cross(u, helper))
    return p


def from_to(a, b):
    """Shortest-arc unit quaternions (..., 4) rotating directions a onto b (..., 3)."""
    a, _ = _unit(np.asarray(a, np.float64))
    b, _ = _unit(np.asarray(b, np.float64))
    d = np.sum(a * b, -1, keepdims=True)
    axis = np.cross(a, b)
    q = np.concatenate([axis, 1.0 + d], -1)
    opposite = (d[..., 0] < -1 + 1e-12)
    if opposite.any():
        q = np.where(opposite[..., None], np.concatenate([_any_perpendicular(a), np.zeros_like(d)], -1), q)
    return qnormalize(q)


def weighted(q, w):
    """slerp(identity, q, w) for corrections q (..., 4) and weights w (...)."""
    w = np.asarray(w, np.float64)
    ident = np.zeros_like(q)
    ident[..., 3] = 1
    return slerp(ident, q, np.broadcast_to(w, q.shape[:-1])[..., None])


def _rot(world, j):
    m = np.asarray(world[:, j, :3, :3], np.float64)
    return mat3_to_quat(m / np.linalg.norm(m, axis=-2, keepdims=True))


def _to_local(C, Q):
    """A world-space rotation C about a joint whose world rotation is Q, as a local correction."""
    return qmul(qconj(Q), qmul(C, Q))


def two_bone_ik(world, start: int, mid: int, end: int, target, pole, weight=1.0, soft=1.0, twist=0.0):
    """Two-bone IK for N characters. world (N, J, 4, 4) model space; target (N, 3) and pole (N, 3)
    (a direction: where the mid joint should point, e.g. the knee forward) in the same space;
    weight (N,) in [0, 1]; soft in (0, 1] (1: off); twist (rad) about the start→target axis.
    Returns (start correction (N, 4), mid correction (N, 4), reached (N,) bool)."""
    world = np.asarray(world)
    N = world.shape[0]
    if not (0 <= start < world.shape[1] and 0 <= mid < world.shape[1] and 0 <= end < world.shape[1]):
        raise DataError(f"two-bone IK joints {start}, {mid}, {end} out of range [0, {world.shape[1]})")
    tgt = np.broadcast_to(np.asarray(target, np.float64), (N, 3))
    pol = np.broadcast_to(np.asarray(pole, np.float64), (N, 3))
    soft = np.broadcast_to(np.asarray(soft, np.float64), (N,))
    if not (np.isfinite(tgt).all() and np.isfinite(pol).all()) or (soft <= 0).any() or (soft > 1).any():
        raise DataError("IK targets and poles must be finite and soft in (0, 1]")
    s = world[:, start, :3, 3].astype(np.float64)
    m = world[:, mid, :3, 3].astype(np.float64)
    e = world[:, end, :3, 3].astype(np.float64)
    a = np.linalg.norm(m - s, axis=-1)
    b = np.linalg.norm(e - m, axis=-1)
    da = a + b
    u, d = _unit(tgt - s, fallback=_unit(e - s, fallback=np.array([0, 1.0, 0]))[0])
    # soften the reach near full extension (ozz IKTwoBoneJob soft ratio)
    ds = soft * da
    span = np.maximum(da - ds, _EPS)
    on = (soft < 1) & (d > ds)
    x = np.where(on, (d - ds) / span, 0.0)
    soft_d = np.where(on, ds + (da - ds) * (1 - np.exp(-x)), d)
    lo, hi = np.abs(a - b) + 1e-7 * da, da * (1 - 1e-9)
    reached = (d >= np.abs(a - b) - 1e-6 * da) & (d <= da + 1e-6 * da)
    dd = np.clip(soft_d, lo, hi)
    # where the mid joint goes: towards the pole, perpendicular to the start -> target axis
    v = pol - np.sum(pol * u, -1, keepdims=True) * u
    cur = (m - s) - np.sum((m - s) * u, -1, keepdims=True) * u
    v, _ = _unit(v, fallback=_unit(cur, fallback=_any_perpendicular(u))[0])
    tw = np.broadcast_to(np.asarray(twist, np.float64), (N,))
    if np.any(tw != 0):
        qt = np.concatenate([u * np.sin(tw / 2)[:, None], np.cos(tw / 2)[:, None]], -1)
        v = qrotate(qt, v)
    cos_a = np.clip((a * a + dd * dd - b * b) / np.maximum(2 * a * dd, _EPS), -1, 1)
    sin_a = np.sqrt(1 - cos_a * cos_a)
    m_new = s + a[:, None] * (cos_a[:, None] * u + sin_a[:, None] * v)
    t_new = s + dd[:, None] * u
    C_s = from_to(m - s, m_new - s)
    e1 = s + qrotate(C_s, e - s)
    C_m = from_to(e1 - m_new, t_new - m_new)
    Qs, Qm = _rot(world, start), _rot(world, mid)
    K_s = _to_local(C_s, Qs)
    K_m = _to_local(C_m, qmul(C_s, Qm))
    w = np.broadcast_to(np.asarray(weight, np.float64), (N,))
    return weighted(K_s, w), weighted(K_m, w), reached


def aim_ik(world, joint: int, target, forward=(0, 0, 1), up=(0, 1, 0), pole=(0, 1, 0), weight=1.0,
           aim_from=None, aim_dir=None):
    """Aim joint ``joint``'s local ``forward`` axis at ``target`` (N, 3), its local ``up`` towards
    ``pole`` (N, 3) (a model-space direction; None: no up alignment). ``aim_from`` (N, 3) / ``aim_dir``
    (N, 3): the ray to turn instead of the joint's own (a chain's tip, for the joints below it).
    Returns the local correction (N, 4)."""
    world = np.asarray(world)
    N = world.shape[0]
    Q = _rot(world, joint)
    p = world[:, joint, :3, 3].astype(np.float64)
    tgt = np.broadcast_to(np.asarray(target, np.float64), (N, 3))
    f_world = qrotate(Q, np.broadcast_to(np.asarray(forward, np.float64), (N, 3))) if aim_dir is None else aim_dir
    origin = p if aim_from is None else aim_from
    C = from_to(f_world, tgt - origin)
    if pole is not None and aim_from is None:
        # twist about the aim so the up axis lies in the plane of the aim and the pole
        aim, _ = _unit(tgt - origin)
        up_w = qrotate(qmul(C, Q), np.broadcast_to(np.asarray(up, np.float64), (N, 3)))
        pol = np.broadcast_to(np.asarray(pole, np.float64), (N, 3))
        a1 = up_w - np.sum(up_w * aim, -1, keepdims=True) * aim
        a2 = pol - np.sum(pol * aim, -1, keepdims=True) * aim
        n1 = np.linalg.norm(a1, axis=-1)
        n2 = np.linalg.norm(a2, axis=-1)
        ok = (n1 > 1e-6) & (n2 > 1e-6)
        T = from_to(np.where(ok[:, None], a1, aim), np.where(ok[:, None], a2, aim))
        C = qmul(T, C)
    w = np.broadcast_to(np.asarray(weight, np.float64), (N,))
    return weighted(_to_local(C, Q), w)


def apply_corrections(rotations, joint: int, correction, out=None):
    """Local rotations (N, J, 4): joint's rotation r becomes r · correction (N, 4) (in place when out
    is rotations)."""
    r = rotations if out is None else out
    r[:, joint] = qnormalize(qmul(np.asarray(rotations[:, joint], np.float64), correction)).astype(r.dtype)
    return r
