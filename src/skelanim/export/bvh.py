"""BVH writer: a skeleton and one clip, any rotation order, any unit scale.

BVH keeps per joint an OFFSET (rest translation) and per frame Euler angles; there is no rest
rotation and no scale. So each joint's local rotation (rest rotation included) is written per frame
as Euler angles in ``order`` (R = R_order[0] · R_order[1] · R_order[2], degrees, as the reader
composes them), the root and every joint whose translation moves get position channels, and the
OFFSET of the others is their (constant) clip translation: the world poses are the same, the rest
pose becomes BVH's identity rest. BVH has no scale: a uniform joint scale (a Maya rig's 100 on its
root; a -1 mirror) is folded into the lengths below it, so the world positions are kept; a
non-uniform one cannot be written (warning). BVH frames are
uniform and the last one is the clip's end (so a looping clip closes): a clip with explicit key
times (warning), or one written at another ``fps`` that is not whole frames long, is resampled at
the rate nearest its (nominal) one whose frames end at the clip's end, ``(Frames - 1) · Frame
Time = duration`` (1.05 s at 30 fps: 33 frames of 1.05 / 32 s; the Frame Time is then written with
12 decimals). Leaf joints
get an End Site (the importer's ``meta["end_sites"]`` where known).
"""
from __future__ import annotations

import re
import warnings

import numpy as np

from ..errors import UsageError
from ..math import quat_to_euler  # noqa: F401  (importable from here as before)

__all__ = ["write_bvh", "bvh_text", "quat_to_euler"]

def _name(n):
    return re.sub(r"\s+", "_", str(n)) or "joint"


def _covering_rate(duration: float, fps: float):
    """(rate, n): the frame rate nearest ``fps`` whose frames k / rate, k = 0..n, end exactly at
    ``duration`` (n = the whole number of frame intervals nearest duration · fps, at least 1; ``fps``
    itself when duration is whole frames of it); n = 0 for a clip of no duration."""
    if duration <= 0:
        return fps, 0
    steps = duration * fps
    n = max(1, int(round(steps)))
    if abs(steps - n) <= 1e-6:
        return fps, n
    return n / duration, n


def bvh_text(asset, clip=None, order: str = "ZXY", scale: float = 1.0, fps: float | None = None) -> str:
    """The BVH text of ``asset``'s skeleton and one clip (``clip``: a name, a clip, or None for the
    first; a static asset writes its rest pose as one frame). ``scale`` multiplies every length
    (file units per asset unit); ``fps`` resamples (default: the clip's rate; the frames always end
    at the clip's end, see the module docstring)."""
    from ..clip import Clip
    from ..resample import resample_clip
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise UsageError(f"rotation order {order!r} is not a permutation of XYZ")
    sk = asset.skeleton
    J = sk.num_joints
    src = asset.with_rest_clip()
    c = clip if (clip is not None and not isinstance(clip, str)) else src.clip(clip)
    d = c.to_dense()
    frame_time = f"{1.0 / d.fps:.8f}"
    if not d.uniform or fps is not None:
        rate, n = _covering_rate(d.duration, float(fps or d.fps))
        if not d.uniform and fps is None:
            warnings.warn(f"clip {d.name!r} has explicit key times; BVH frames are uniform: resampled at "
                          f"{rate:.6g} fps ({n + 1} frames, the last at the clip's end)", stacklevel=2)
        # frames k / rate, k = 0..n: the last one is the clip's end (a looping clip closes)
        d = resample_clip(d, rate) if n else resample_clip(d, rate, keep_end=False)
        if n and rate != float(fps or c.fps):
            # not a whole rate: enough digits that (Frames - 1) * Frame Time is the duration
            frame_time = f"{1.0 / rate:.12f}"
        else:
            frame_time = f"{1.0 / rate:.8f}"
    # BVH has no scale: a uniform scale (constant or not, negative included) is folded into the
    # lengths below its joint (the product of the ancestors' scales: the world positions are kept);
    # a non-uniform one, or one under a scale-compensating joint, cannot be, and is dropped (said)
    S = d.scales.astype(np.float64)
    u = S.mean(-1)                                        # (F, J): each joint's uniform part
    fold = np.ones_like(u)                                # (F, J): the product of the ancestors' scales
    if np.abs(S - 1).max(initial=0) > 1e-5:
        if np.abs(S - u[..., None]).max(initial=0) > 1e-5 * np.abs(u).max(initial=1) or sk.compensates_scale:
            warnings.warn(f"{asset.where}: BVH has no scale channels; joint scales that are not uniform (or sit "
                          f"under scale compensation) are dropped", stacklevel=2)
        else:
            for j, p in enumerate(sk.parents.tolist()):   # parents first (an exporter: once per joint)
                if p >= 0:
                    fold[:, j] = fold[:, p] * u[:, p]
    T = d.translations.astype(np.float64) * fold[..., None] * scale
    tol = 1e-7 * max(sk.height() * scale, 1e-9)
    moving = (np.abs(T - T[:1]).max(axis=(0, 2)) > tol) | (sk.parents < 0)
    # a joint with position channels: its OFFSET is its first frame's translation, unless a reader
    # would then take the channels as offsets from it (skelanim's rule, ``bvh._adds_to_offset``:
    # their vertical median nearer 0 than the OFFSET): then 0, where both readings agree. A root's
    # is always 0 (as CMU's files write it): readers that add a root's channels to its OFFSET and
    # readers that replace it then agree (a first-frame OFFSET put the whole character 25-160
    # units off in the adding readers), and a root's OFFSET moves no bone
    from ..offline.bvh import _adds_to_offset
    offset = T[0].copy()
    for j in np.nonzero(moving)[0]:
        if sk.parents[j] < 0 or _adds_to_offset(offset[j], T[:, j], {0: 0, 1: 1, 2: 2}):
            offset[j] = 0.0
    euler = quat_to_euler(d.rotations, order)            # (F, J, 3)
    euler = np.degrees(np.unwrap(np.radians(euler), axis=0))
    children = [[] for _ in range(J)]
    for j, p in enumerate(sk.parents.tolist()):
        if p >= 0:
            children[p].append(j)
    ends = (asset.meta or {}).get("end_sites") or {}
    rot_ch = " ".join(f"{a}rotation" for a in order)
    lines = ["HIERARCHY"]
    # 7 significant digits: what float32 holds (so a file's 21 is written 21, not 20.9999999);
    # + 0.0 writes -0.0 as 0
    fmt = lambda v: " ".join(f"{x + 0.0:.7g}" for x in v)

    def open_joint(j, depth):
        ind = "\t" * depth
        kind = "ROOT" if sk.parents[j] < 0 else "JOINT"
        lines.append(f"{ind}{kind} {_name(sk.names[j])}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {fmt(offset[j])}")
        if moving[j]:
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
        else:
            lines.append(f"{ind}\tCHANNELS 3 {rot_ch}")

    def close_joint(j, depth):
        ind = "\t" * depth
        if not children[j]:
            off = ends.get(sk.names[j])
            off = (np.asarray(off, np.float64) * scale * fold[0, j] * u[0, j] if off is not None
                   else T[0, j] * 0.25)
            lines.append(f"{ind}\tEnd Site")
            lines.append(f"{ind}\t{{")
            lines.append(f"{ind}\t\tOFFSET {fmt(off)}")
            lines.append(f"{ind}\t}}")
        lines.append(f"{ind}}}")

    # depth first with a stack of its own (a chain deeper than Python's recursion limit, ~1000 joints,
    # was an internal error)
    todo = [(int(r), 0, False) for r in np.nonzero(sk.parents < 0)[0]][::-1]
    while todo:
        j, depth, done = todo.pop()
        if done:
            close_joint(j, depth)
            continue
        open_joint(j, depth)
        todo.append((j, depth, True))
        todo.extend((k, depth + 1, False) for k in reversed(children[j]))
    # MOTION columns in the same depth-first order as the HIERARCHY
    dfs = []
    st = [int(r) for r in np.nonzero(sk.parents < 0)[0]][::-1]
    while st:
        j = st.pop(); dfs.append(j); st.extend(reversed(children[j]))
    cols = []
    for j in dfs:
        if moving[j]:
            cols.append(T[:, j])
        cols.append(euler[:, j])
    M = np.concatenate(cols, axis=1)
    lines += ["MOTION", f"Frames: {len(M)}", f"Frame Time: {frame_time}"]
    lines += [fmt(row) for row in M]
    return "\n".join(lines) + "\n"


def write_bvh(asset, path, clip=None, order: str = "ZXY", scale: float = 1.0, fps: float | None = None):
    """Write :func:`bvh_text` to ``path`` atomically; another suffix than .bvh is refused."""
    from ..files import atomic_write, check_suffix
    check_suffix(path, (".bvh",), "write_bvh")
    atomic_write(path, bvh_text(asset, clip, order, scale, fps).encode("utf-8"))
