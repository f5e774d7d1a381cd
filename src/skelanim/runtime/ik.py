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

Both run as Numba kernels over the N characters (:mod:`._ik_kernels`; ``backend="numpy"`` or no
Numba: the NumPy reference, same results to float rounding), and :func:`aim_chain` turns a whole
chain in one kernel, keeping the chain's world matrices current itself between its joints.
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import qmul, qconj, qnormalize, slerp, mat3_to_quat, qrotate

__all__ = ["two_bone_ik", "aim_ik", "aim_chain", "chain_path", "apply_corrections", "from_to", "weighted"]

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


def _kern(backend):
    """The compiled IK kernels, or None (NumPy reference) for backend "numpy" / without Numba."""
    if backend == "numpy":
        return None
    if backend not in ("auto", "numba"):
        raise DataError(f"unknown IK backend {backend!r} (auto, numba, numpy)")
    from . import _kernels
    if not _kernels.available():
        return None
    try:
        from . import _ik_kernels
    except Exception:       # a broken Numba install: the reference path
        return None
    return _ik_kernels


def _two_bone_args(world, start, mid, end, target, pole, weight, soft, twist):
    world = np.asarray(world)
    N = world.shape[0]
    if not (0 <= start < world.shape[1] and 0 <= mid < world.shape[1] and 0 <= end < world.shape[1]):
        raise DataError(f"two-bone IK joints {start}, {mid}, {end} out of range [0, {world.shape[1]})")
    tgt = np.broadcast_to(np.asarray(target, np.float64), (N, 3))
    pol = np.broadcast_to(np.asarray(pole, np.float64), (N, 3))
    soft = np.broadcast_to(np.asarray(soft, np.float64), (N,))
    if not (np.isfinite(tgt).all() and np.isfinite(pol).all()) or (soft <= 0).any() or (soft > 1).any():
        raise DataError("IK targets and poles must be finite and soft in (0, 1]")
    w = np.broadcast_to(np.asarray(weight, np.float64), (N,))
    tw = np.broadcast_to(np.asarray(twist, np.float64), (N,))
    return world, tgt, pol, w, soft, tw


def two_bone_ik(world, start: int, mid: int, end: int, target, pole, weight=1.0, soft=1.0, twist=0.0,
                backend="auto"):
    """Two-bone IK for N characters. world (N, J, 4, 4) model space; target (N, 3) and pole (N, 3)
    (a direction: where the mid joint should point, e.g. the knee forward) in the same space;
    weight (N,) in [0, 1]; soft in (0, 1] (1: off); twist (rad) about the start→target axis.
    Returns (start correction (N, 4), mid correction (N, 4), reached (N,) bool)."""
    world, tgt, pol, w, soft, tw = _two_bone_args(world, start, mid, end, target, pole, weight, soft, twist)
    k = _kern(backend)
    if k is None:
        return _two_bone_numpy(world, start, mid, end, tgt, pol, w, soft, tw)
    N = world.shape[0]
    ks, km, reached = np.empty((N, 4)), np.empty((N, 4)), np.empty(N, bool)
    k.two_bone(np.ascontiguousarray(world), int(start), int(mid), int(end), np.ascontiguousarray(tgt),
               np.ascontiguousarray(pol), np.ascontiguousarray(w), np.ascontiguousarray(soft),
               np.ascontiguousarray(tw), ks, km, reached)
    return ks, km, reached


def two_bone_apply(world, rotations, start: int, mid: int, end: int, target, pole, weight=1.0, soft=1.0,
                   twist=0.0, backend="auto"):
    """:func:`two_bone_ik` with the corrections applied to the local ``rotations`` (N, J, 4) float32 in
    place (one kernel). Returns reached (N,) bool."""
    world, tgt, pol, w, soft, tw = _two_bone_args(world, start, mid, end, target, pole, weight, soft, twist)
    k = _kern(backend)
    if k is None or rotations.dtype != np.float32 or not rotations.flags.c_contiguous:
        ks, km, reached = _two_bone_numpy(world, start, mid, end, tgt, pol, w, soft, tw)
        apply_corrections(rotations, start, ks)
        apply_corrections(rotations, mid, km)
        return reached
    reached = np.empty(world.shape[0], bool)
    k.two_bone_apply(np.ascontiguousarray(world), rotations, int(start), int(mid), int(end), np.ascontiguousarray(tgt),
                     np.ascontiguousarray(pol), np.ascontiguousarray(w), np.ascontiguousarray(soft),
                     np.ascontiguousarray(tw), reached)
    return reached


def _two_bone_numpy(world, start, mid, end, tgt, pol, weight, soft, twist):
    """The NumPy reference of :func:`two_bone_ik` (validated arguments)."""
    N = world.shape[0]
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
           aim_from=None, aim_dir=None, backend="auto"):
    """Aim joint ``joint``'s local ``forward`` axis at ``target`` (N, 3), its local ``up`` towards
    ``pole`` (N, 3) (a model-space direction; None: no up alignment). ``aim_from`` (N, 3) / ``aim_dir``
    (N, 3): the ray to turn instead of the joint's own (a chain's tip, for the joints below it).
    Returns the local correction (N, 4)."""
    world = np.asarray(world)
    N = world.shape[0]
    if not 0 <= joint < world.shape[1]:
        raise DataError(f"aim IK joint {joint} out of range [0, {world.shape[1]})")
    tgt = np.broadcast_to(np.asarray(target, np.float64), (N, 3))
    if not np.isfinite(tgt).all():
        raise DataError("IK targets must be finite")
    k = _kern(backend)
    if k is None or (aim_from is None) != (aim_dir is None):
        return _aim_numpy(world, joint, tgt, forward, up, pole, weight, aim_from, aim_dir)
    ray = aim_from is not None
    z = np.zeros((N, 3))
    out = np.empty((N, 4))
    c = np.ascontiguousarray
    k.aim(c(world), int(joint), c(tgt), c(np.asarray(forward, np.float64).reshape(3)),
          c(np.asarray(up, np.float64).reshape(3)),
          c(np.broadcast_to(np.asarray(pole if pole is not None else (0, 1, 0), np.float64), (N, 3))),
          pole is not None, c(np.broadcast_to(np.asarray(weight, np.float64), (N,))), ray,
          c(np.broadcast_to(np.asarray(aim_from, np.float64), (N, 3))) if ray else z,
          c(np.broadcast_to(np.asarray(aim_dir, np.float64), (N, 3))) if ray else z, out)
    return out


def _aim_numpy(world, joint, tgt, forward, up, pole, weight, aim_from, aim_dir):
    """The NumPy reference of :func:`aim_ik`."""
    N = world.shape[0]
    Q = _rot(world, joint)
    p = world[:, joint, :3, 3].astype(np.float64)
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


def chain_path(parents, chain):
    """The joints from ``chain[0]`` down to ``chain[-1]`` (each the parent of the next) and the
    position in it of every chain joint, or None when a chain joint is not below the one before."""
    path = [int(chain[-1])]
    while path[-1] != int(chain[0]):
        p = int(parents[path[-1]])
        if p < 0:
            return None
        path.append(p)
    path.reverse()
    pos = {j: i for i, j in enumerate(path)}
    idx = [pos.get(int(j), -1) for j in chain]
    if min(idx) < 0 or any(b <= a for a, b in zip(idx, idx[1:])):
        return None
    return np.array(path, np.int64), np.array(idx, np.int64)


def aim_chain(skeleton, world, pose, chain, target, chain_weights, forward=(0, 0, 1), up=(0, 1, 0),
              pole=(0, 1, 0), weight=1.0, backend="auto"):
    """Turn a joint chain (base → tip joint indices) towards ``target`` (N, 3): each joint turns the
    tip's forward ray by ``chain_weights[k] · weight`` (N,), the tip last with its ``up`` towards
    ``pole`` (N, 3) (None: no twist). ``pose`` (N, J) is corrected in place (rotations float32);
    ``world`` (N, J, 4, 4) its model-space matrices on entry, left as they were (stale below the
    chain). With the kernels the chain's own world matrices are updated inside; the reference
    recomputes the whole pose after each joint."""
    from .local_to_world import pose_to_world
    N = world.shape[0]
    tgt = np.ascontiguousarray(np.broadcast_to(np.asarray(target, np.float64), (N, 3)))
    if not np.isfinite(tgt).all():
        raise DataError("IK targets must be finite")
    cw = np.asarray(chain_weights, np.float64).reshape(-1)
    w = np.ascontiguousarray(np.broadcast_to(np.asarray(weight, np.float64), (N,)))
    fwd = np.asarray(forward, np.float64).reshape(3)
    k = _kern(backend)
    pp = chain_path(skeleton.parents, chain) if k is not None else None
    R = pose.rotations
    if pp is not None and not skeleton.compensates_scale and R.dtype == np.float32 and R.flags.c_contiguous \
            and all(x.dtype == np.float32 and x.flags.c_contiguous for x in pose):
        path, idx = pp
        pol = np.ascontiguousarray(np.broadcast_to(np.asarray(pole if pole is not None else (0, 1, 0), np.float64), (N, 3)))
        k.aim_chain(np.ascontiguousarray(world, np.float32), pose.translations, R, pose.scales, path,
                    int(skeleton.parents[path[0]]), idx, cw, w, tgt, fwd, np.asarray(up, np.float64).reshape(3),
                    pol, pole is not None)
        return
    tip = int(chain[-1])
    for kk, jk in enumerate(chain):      # the reference: one full local-to-world per joint
        if kk < len(chain) - 1:
            m3 = world[:, tip, :3, :3].astype(np.float64)
            q = mat3_to_quat(m3 / np.linalg.norm(m3, axis=-2, keepdims=True))
            f = qrotate(q, np.broadcast_to(fwd, (N, 3)))
            corr = _aim_numpy(world, int(jk), tgt, fwd, up, None, cw[kk] * w,
                              world[:, tip, :3, 3].astype(np.float64), f)
        else:
            corr = _aim_numpy(world, int(jk), tgt, fwd, up, pole, cw[kk] * w, None, None)
        apply_corrections(R, int(jk), corr)
        world = pose_to_world(skeleton, pose)
