"""Motion features for research, on NumPy arrays with any leading batch shape and frames on the
axis before the joints: positions (..., F, J, 3), rotations (..., F, J, 4) x, y, z, w.

- :func:`world_positions` / :func:`world_rotations`: FK of a clip or pose (Numba path)
- :func:`velocities` (units/s) and :func:`angular_velocities` (rad/s, world or local frame)
- :func:`root_relative`: positions relative to the root joint
- :func:`facing_yaw` / :func:`canonicalize_facing`: the body's heading from the hips and
  shoulders, and positions rotated about the up axis so that it faces +Z at a frame (or every frame)
- :func:`foot_contacts`: a joint is in contact when it is low (height threshold) and slow
  (speed threshold)
- :func:`find_joints`: the hips, shoulders and feet of common rigs by name
"""
from __future__ import annotations

import re

import numpy as np

from .errors import DataError
from .math import mat3_to_quat, qmul, qconj

__all__ = ["world_positions", "world_rotations", "velocities", "angular_velocities", "root_relative",
           "facing_yaw", "canonicalize_facing", "foot_contacts", "find_joints", "UP_AXES"]

UP_AXES = {"x": 0, "y": 1, "z": 2}


def _up(up) -> int:
    """The index of the up axis ``up`` ("x", "y" or "z", any case), or a DataError."""
    k = up.lower() if isinstance(up, str) else up
    if k not in UP_AXES:
        raise DataError(f"up must be one of 'x', 'y', 'z', got {up!r}")
    return UP_AXES[k]


def _pose_of(clip_or_pose):
    from .runtime import Pose
    if hasattr(clip_or_pose, "frame_times"):
        c = clip_or_pose
        return Pose(*c.sample(c.frame_times(), loop=False))
    if isinstance(clip_or_pose, (str, bytes)) or not hasattr(clip_or_pose, "__len__") or len(clip_or_pose) != 3:
        what = f"the string {clip_or_pose!r} (a clip's name? asset.clip(name) or group.clip(i) gives the clip)" \
            if isinstance(clip_or_pose, str) else type(clip_or_pose).__name__
        raise DataError(f"expected a clip or a Pose (translations, rotations, scales), got {what}")
    return Pose(*clip_or_pose)


def _skeleton(skeleton, what):
    if not hasattr(skeleton, "parents") or not hasattr(skeleton, "num_joints"):
        raise DataError(f"{what}: expected a Skeleton (asset.skeleton), got {type(skeleton).__name__}")


def world_positions(skeleton, clip_or_pose) -> np.ndarray:
    """World joint positions (..., J, 3) of a clip (at its keys: (F, J, 3)) or a pose (..., J, ...)."""
    from .runtime import pose_to_world
    _skeleton(skeleton, "world_positions")
    return pose_to_world(skeleton, _pose_of(clip_or_pose))[..., :3, 3]


def world_rotations(skeleton, clip_or_pose, continuous=None) -> np.ndarray:
    """World joint rotations (..., J, 4) (scale removed from the world matrices). ``continuous``
    (default: for a clip, not for a batch of poses): along the frames (..., F, J, 4) each
    quaternion takes the sign nearer the previous frame's (the same rotations; a per-frame
    conversion's w >= 0 flipped sign 264 times on cmu_01_01, which a network target would see)."""
    from .runtime import pose_to_world
    _skeleton(skeleton, "world_rotations")
    w = pose_to_world(skeleton, _pose_of(clip_or_pose)).astype(np.float64)
    a = w[..., :3, :3] / np.linalg.norm(w[..., :3, :3], axis=-2, keepdims=True)
    q = mat3_to_quat(a)
    if continuous is None:
        continuous = hasattr(clip_or_pose, "frame_times")
    if continuous and q.ndim >= 3 and q.shape[-3] > 1:
        flip = np.where(np.sum(q[..., 1:, :, :] * q[..., :-1, :, :], axis=-1) < 0, -1.0, 1.0)
        sign = np.concatenate([np.ones_like(flip[..., :1, :]), np.cumprod(flip, axis=-2)], axis=-2)
        q = q * sign[..., None]
    return q.astype(np.float32)


def _lengths(lengths, batch, F, what):
    """(batch..., F) bool: True on each sequence's real frames (its first ``lengths`` ones), or None."""
    if lengths is None:
        return None
    L = np.asarray(lengths)
    if L.dtype.kind not in "iu" or L.shape != tuple(batch):
        raise DataError(f"{what}: lengths must be whole numbers of shape {tuple(batch)} (one per sequence of a "
                        f"padded batch), got {L.dtype} {L.shape}")
    if L.size and (L.min() < 0 or L.max() > F):
        raise DataError(f"{what}: lengths must be in 0..{F} (the padded frame count), got {int(L.min())}..{int(L.max())}")
    return np.arange(F) < L[..., None]


def _fps(fps, batch, what):
    """``fps`` as a float, or per sequence (batch...) for broadcasting after the frame axis."""
    f = np.asarray(fps, np.float64)
    if f.ndim and f.shape != tuple(batch):
        raise DataError(f"{what}: fps must be a number or one per sequence {tuple(batch)}, got shape {f.shape}")
    if not np.all(np.isfinite(f) & (f > 0)):
        raise DataError(f"{what}: fps must be > 0, got {fps!r}")
    return f


def velocities(positions, fps=None, axis=-3, lengths=None, times=None) -> np.ndarray:
    """Time derivative (units/s) along the frame axis (default: (..., F, J, 3) -> the F axis):
    central differences inside, one-sided at the ends (``np.gradient``). ``times`` (F,) seconds
    instead of ``fps``: frames at those times (a clip with its own key times, or one resampled by
    ``load(fps=)``, whose last interval ends at the clip's end: ``clip.frame_times()``).

    A padded batch (``MotionGroup.arrays()``): ``lengths`` (the dims before the frame axis) says each
    sequence's real frames; each is then differenced as if alone (one-sided at its own last frame,
    never reading the padding) and padded frames are 0. ``fps`` may be one per sequence."""
    x = np.asarray(positions, np.float64)
    if x.ndim == 0 or not -x.ndim <= axis < x.ndim:
        raise DataError(f"velocities: positions of shape {x.shape} have no frame axis {axis}")
    ax = axis % x.ndim
    F = x.shape[ax]
    if times is not None and fps is not None:
        raise DataError("velocities: give fps (frames per second) or times (seconds per frame), not both")
    if times is not None:
        t = np.asarray(times, np.float64)
        if lengths is not None or t.shape != (F,) or (F > 1 and not np.all(np.diff(t) > 0)):
            raise DataError(f"velocities: times must be ({F},) increasing seconds, one per frame (not with lengths=), "
                            f"got shape {t.shape}")
        if F < 2:
            return np.zeros_like(x, dtype=np.float32)
        return np.gradient(x, t, axis=ax).astype(np.float32)
    if fps is None:
        raise DataError("velocities: give fps (frames per second) or times (seconds per frame)")
    mask = _lengths(lengths, x.shape[:ax], F, "velocities")
    f = _fps(fps, x.shape[:ax], "velocities")
    f = f.reshape(f.shape + (1,) * (x.ndim - f.ndim)) if f.ndim else float(f)
    if F < 2:
        return np.zeros_like(x, dtype=np.float32)
    v = np.gradient(x, axis=ax) * f
    if mask is not None:
        L = np.asarray(lengths, np.int64)
        where = L.reshape(L.shape + (1,) * (x.ndim - ax))
        last = np.take_along_axis(x, np.maximum(where - 1, 0), axis=ax)
        prev = np.take_along_axis(x, np.maximum(where - 2, 0), axis=ax)
        ff = f if np.ndim(f) == 0 else np.take_along_axis(np.broadcast_to(f, x.shape), np.maximum(where - 1, 0), axis=ax)
        np.put_along_axis(v, np.maximum(where - 1, 0), np.where(where >= 2, (last - prev) * ff, 0.0), axis=ax)
        v = np.where(mask.reshape(mask.shape + (1,) * (x.ndim - ax - 1)), v, 0.0)
    return v.astype(np.float32)


def _log(q):
    """Unit quaternions (..., 4) to rotation vectors (..., 3) (angle in [0, π])."""
    q = np.where(q[..., 3:] < 0, -q, q)
    v, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    ang = 2 * np.arctan2(s, w)
    k = np.where(s > 1e-12, ang / np.where(s > 1e-12, s, 1), 2.0)
    return v * k[..., None]


def angular_velocities(rotations, fps, frame="world", lengths=None) -> np.ndarray:
    """Angular velocity (rad/s, a rotation vector per frame) of rotations (..., F, J, 4).

    ``frame="world"``: ω with q(t+h) ≈ exp(ω h) q(t) (for world rotations, the world-space angular
    velocity); ``"local"``: q(t+h) ≈ q(t) exp(ω h), the body-frame angular velocity (in the
    rotating frame). Central differences (over two frames) inside, one-sided at the ends.
    ``lengths`` (...,): a padded batch's real frames per sequence, as :func:`velocities` (each
    sequence one-sided at its own last frame, padded frames 0); ``fps`` may be one per sequence."""
    q = np.asarray(rotations, np.float64)
    if frame not in ("world", "local"):
        raise DataError(f"frame must be 'world' or 'local', got {frame!r}")
    if q.ndim < 3 or q.shape[-1] != 4:
        raise DataError(f"angular_velocities: rotations must be (..., F, J, 4) quaternions, got shape {q.shape}")
    F = q.shape[-3]
    mask = _lengths(lengths, q.shape[:-3], F, "angular_velocities")
    f = _fps(fps, q.shape[:-3], "angular_velocities")
    f = f[..., None, None, None] if f.ndim else float(f)
    if F < 2:
        return np.zeros(q.shape[:-1] + (3,), np.float32)
    n = np.arange(F)
    last = np.full(q.shape[:-3], F - 1) if mask is None else np.maximum(np.asarray(lengths, np.int64) - 1, 0)
    i1 = np.minimum(n + 1, last[..., None])            # (..., F): within each sequence
    i0 = np.minimum(np.maximum(n - 1, 0), last[..., None])
    take = lambda i: np.take_along_axis(q, np.broadcast_to(i[..., None, None], i.shape + (1, 1)), axis=-3)  # noqa: E731
    a, b = take(i0), take(i1)
    d = qmul(b, qconj(a)) if frame == "world" else qmul(qconj(a), b)
    span = np.maximum(i1 - i0, 1).astype(np.float64)[..., None, None]
    w = _log(d) * f / span
    if mask is not None:
        w = np.where(mask[..., None, None], w, 0.0)
    return w.astype(np.float32)


def root_relative(positions, root=0) -> np.ndarray:
    """Positions (..., J, 3) minus the root joint's (index ``root``)."""
    p = np.asarray(positions)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise DataError(f"root_relative: positions must be (..., J, 3), got shape {p.shape}")
    J = p.shape[-2]
    if isinstance(root, bool) or not isinstance(root, (int, np.integer)) or not -J <= root < J:
        raise DataError(f"root_relative: root must be a joint index in 0..{J - 1}, got {root!r}")
    root = int(root) % J
    return p - p[..., root:root + 1, :]


_PATTERNS = {
    "left_hip": [r"^left.?up.?leg$", r"^left.?(thigh|hip)$", r"^l.?(thigh|hip|upleg|up_leg)$", r"(^|_)l_?(thigh|hip)$",
                 r"left.?(up.?leg|thigh|hip)",
                 r"^(thigh|hip|up.?leg)[_.]l$"],
    "left_shoulder": [r"^left.?arm$", r"^left.?shoulder$", r"^l.?(upperarm|upper_arm|arm|shoulder)$",
                      r"(^|_)l_?(upperarm|shoulder)$", r"left.?(upper.?arm|arm|shoulder)",
                      r"^(upper.?arm|arm)[_.]l$"],
    "left_foot": [r"^left.?foot$", r"^left.?ankle$", r"^l.?(foot|ankle)$", r"(^|_)l_?(foot|ankle)$", r"left.?(foot|ankle)",
                  r"^(foot|ankle)[_.]l$"],
    "left_toe": [r"^left.?toe.?base$", r"^left.?toe", r"^l.?(toe|ball)", r"(^|_)l_?(toe|ball)", r"left.?(toe|ball)",
                 r"^(toe|ball)[_.]l$"],
}


def _find(names, pats):
    low = [n.lower() for n in names]
    for p in pats:
        rx = re.compile(p)
        for i, n in enumerate(low):
            if rx.search(n) and "end" not in n and "nub" not in n:
                return i
    return None


def find_joints(skeleton_or_names) -> dict:
    """Indices of the hips, shoulders, feet and toes of common rigs by name (CMU/cgspeed, Mixamo,
    Character Creator, SMPL, the built-in character): ``{"left_hip": i, "right_hip": j, ...}``
    (right = the left joint's mirror partner by :func:`skelanim.mirror.symmetry_pairs`). Joints
    that are not found are left out."""
    from .mirror import symmetry_pairs
    names = list(getattr(skeleton_or_names, "names", skeleton_or_names))
    pairs = symmetry_pairs(names)
    out = {}
    for key, pats in _PATTERNS.items():
        i = _find(names, pats)
        if i is None:
            continue
        out[key] = i
        if pairs[i] != i:
            out[key.replace("left", "right")] = int(pairs[i])
    return out


def _joints_or_find(skeleton, which, given):
    if given is not None:
        return [skeleton.index(n) if isinstance(n, str) else int(n) for n in given]
    if skeleton is None:
        raise DataError(f"give the {' / '.join(which)} joints or a skeleton to find them by name")
    found = find_joints(skeleton)
    miss = [w for w in which if w not in found]
    if miss:
        raise DataError(f"could not find the {', '.join(miss)} joint(s) by name; give them explicitly")
    return [found[w] for w in which]


def facing_yaw(positions, skeleton=None, joints=None, up="y") -> np.ndarray:
    """Heading angle (..., F) in radians about the up axis: the body's forward direction is
    across × up with across = (left hip − right hip) + (left shoulder − right shoulder) projected on
    the ground plane. Yaw 0 = facing +Z when up is y (+X when up is z, +Y when up is x); positive
    yaw is a positive rotation about the up axis.

    ``joints``: (left_hip, right_hip, left_shoulder, right_shoulder) as names or indices; default
    found by name from ``skeleton``."""
    lh, rh, ls, rs = _joints_or_find(skeleton, ("left_hip", "right_hip", "left_shoulder", "right_shoulder"), joints)
    p = np.asarray(positions, np.float64)
    u = _up(up)
    across = (p[..., lh, :] - p[..., rh, :]) + (p[..., ls, :] - p[..., rs, :])
    e = np.zeros(3)
    e[u] = 1
    fwd = np.cross(across, e)
    a, b = _ground_axes(u)
    # yaw measured from the ground axis 'b' towards 'a' (up y: from +Z towards +X)
    return np.arctan2(fwd[..., a], fwd[..., b])


def _ground_axes(u):
    """The two ground axes (a, b) such that rotating +b towards +a is a positive rotation about up."""
    return {1: (0, 2), 2: (1, 0), 0: (2, 1)}[u]


def canonicalize_facing(positions, skeleton=None, joints=None, up="y", frame=0, root=0):
    """Positions (..., F, J, 3) rotated about the up axis and shifted on the ground plane so that the
    root is above the origin and the body faces +Z (up y) at ``frame`` (an int), or at every frame
    (``frame=None``: each frame in its own heading frame). Returns (positions, yaw (..., F) or (...),
    offset (..., 3) or (..., F, 3))."""
    p = np.asarray(positions, np.float64)
    yaw = facing_yaw(p, skeleton, joints, up)
    u = _up(up)
    a, b = _ground_axes(u)
    if frame is None:
        y = yaw[..., None]                                      # (..., F, 1)
        off = p[..., root, :].copy()
        off[..., u] = 0
        q = p - off[..., None, :]
    else:
        y = yaw[..., frame][..., None, None]                     # (..., 1, 1)
        off = p[..., frame, root, :].copy()
        off[..., u] = 0
        q = p - off[..., None, None, :]
    c, s = np.cos(-y), np.sin(-y)
    out = q.copy()
    out[..., a] = c * q[..., a] + s * q[..., b]
    out[..., b] = -s * q[..., a] + c * q[..., b]
    return out.astype(np.float32), (yaw if frame is None else yaw[..., frame]), off


def foot_contacts(positions, fps, joints=None, skeleton=None, height=None, speed=None, up="y",
                  ground=None, lengths=None) -> np.ndarray:
    """Contact flags (..., F, K) bool for the joints ``joints`` (names or indices; default: the
    left and right toes, else feet, found by name): height above ``ground`` (default: the lowest
    of these joints over the frames) below ``height`` and speed below ``speed``. ``lengths``
    (...,): a padded batch's real frames per sequence (the ground and speeds from those only;
    padded frames are never in contact).

    Default thresholds scale with the skeleton: height = 2.5 % and speed = 15 % per second of the
    bind-pose size (``skeleton.height()``: the bind pose's bounding-box diagonal, so a rig bound in
    a T-pose measures larger than one bound in an A-pose), about 4.5 cm and 27 cm/s for a 1.8 m
    body; pass ``height=`` / ``speed=`` to compare rigs on one scale.
    """
    p = np.asarray(positions, np.float64)
    if joints is None:
        found = find_joints(skeleton) if skeleton is not None else {}
        for pair in (("left_toe", "right_toe"), ("left_foot", "right_foot")):
            if all(k in found for k in pair):
                joints = [found[k] for k in pair]
                break
        else:
            raise DataError("could not find the feet by name; give joints=")
    if isinstance(joints, str):
        joints = [joints]
    if skeleton is None and any(isinstance(n, str) for n in joints):
        raise DataError(f"foot_contacts: joints given by name ({', '.join(repr(n) for n in joints if isinstance(n, str))}) "
                        "need skeleton= to find them; or give indices")
    idx = [skeleton.index(n) if isinstance(n, str) else int(n) for n in joints]
    if not idx:
        raise DataError("foot_contacts: joints is empty: give the feet (names or indices)")
    size = skeleton.height() if skeleton is not None else None
    if height is None or speed is None:
        if size is None:
            raise DataError("give height= and speed= thresholds, or a skeleton to scale them")
        height = 0.025 * size if height is None else height
        speed = 0.15 * size if speed is None else speed
    u = _up(up)
    if p.ndim < 3 or p.shape[-1] != 3:
        raise DataError(f"foot_contacts: positions must be (..., F, J, 3), got shape {p.shape}")
    J = p.shape[-2]
    if any(not -J <= i < J for i in idx):
        raise DataError(f"foot_contacts: joint indices {idx} are not all in 0..{J - 1}")
    if p.shape[-3] == 0:
        return np.zeros(p.shape[:-2] + (len(idx),), bool)
    f = p[..., idx, :]
    h = f[..., u]
    mask = _lengths(lengths, p.shape[:-3], p.shape[-3], "foot_contacts")
    if ground is not None:
        g = ground
    elif mask is None:
        g = h.min(axis=(-2, -1), keepdims=True)
    else:
        g = np.where(mask[..., None], h, np.inf).min(axis=(-2, -1), keepdims=True)
    v = np.linalg.norm(velocities(f, fps, lengths=lengths), axis=-1)
    out = (h - g < height) & (v < speed)
    return out if mask is None else out & mask[..., None]
