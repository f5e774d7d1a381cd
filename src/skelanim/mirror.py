"""Left/right mirroring of motion: symmetry pairs found from joint names, and clips reflected
through a plane of the skeleton's model space (default x = 0, the YZ plane).

Mirroring joint j takes its pair's local transform conjugated by the reflection M = diag(−1, 1, 1):
T'ⱼ = M·T_pair(j), R'ⱼ = M·R_pair(j)·M (quaternion (x, y, z, w) -> (x, −y, −z, w)), S'ⱼ = S_pair(j).
When the pairs respect the hierarchy (the pair of a joint's parent is the parent of its pair), the
mirrored world matrices are exactly M·W_pair(j)·M: the world motion reflected, left and right
swapped. Mirroring twice is the identity (bit-exact: only signs and rows move).
"""
from __future__ import annotations

import re

import numpy as np

from .errors import DataError

__all__ = ["symmetry_pairs", "mirror_pose", "mirror_clip"]

# (left pattern, right pattern): whole-word Left/Right anywhere, then prefixes and suffixes
_RULES = [
    (re.compile(r"left", re.I), "left", "right"),
    (re.compile(r"^L(?=[A-Z_.\-\s]|$)"), "L", "R"),
    (re.compile(r"^l(?=[_.\-])"), "l", "r"),
    (re.compile(r"(?<=[_.\-\s])L$"), "L", "R"),
    (re.compile(r"(?<=[_.\-\s])l$"), "l", "r"),
    (re.compile(r"(?<=[_.\-\s])L(?=[_.\-\s])"), "L", "R"),
    (re.compile(r"(?<=[_.\-\s])l(?=[_.\-\s])"), "l", "r"),
]


def _swap_case(src, dst):
    """dst with src's capitalisation (Left -> Right, LEFT -> RIGHT, left -> right)."""
    if src.isupper():
        return dst.upper()
    if src[0].isupper():
        return dst[0].upper() + dst[1:]
    return dst


def _partner(name):
    """Candidate names of the other side of ``name`` (both directions), most specific first."""
    out = []
    for rx, left, right in _RULES:
        for a, b in ((left, right), (right, left)):
            pat = re.compile(rx.pattern.replace(left, a) if rx.pattern != "left" else a, rx.flags)
            for m in pat.finditer(name):
                out.append(name[:m.start()] + _swap_case(m.group(0), b) + name[m.end():])
    return out


def symmetry_pairs(names) -> np.ndarray:
    """Index of each joint's mirror partner (J,) int64; a joint without one is its own partner.

    Partners are found by name: Left/Right anywhere (``LeftUpLeg`` / ``RightUpLeg``,
    ``CC_Base_L_Thigh`` style ``_L_``), ``L``/``R`` prefixes before a capital or a separator
    (``LHipJoint`` / ``RHipJoint``, ``L_Hip``), ``l_`` / ``r_`` prefixes, and ``_L`` / ``.R`` /
    ``_l`` suffixes. Only pairs whose partner exists are kept, and the result is an involution.
    """
    names = [str(n) for n in names]
    index = {n: i for i, n in enumerate(names)}
    pair = np.arange(len(names), dtype=np.int64)
    for i, n in enumerate(names):
        for cand in _partner(n):
            j = index.get(cand)
            if j is not None and j != i:
                pair[i] = j
                break
    # keep only mutual pairs
    bad = pair[pair] != np.arange(len(names))
    pair[bad] = np.nonzero(bad)[0]
    return pair


_FLIP = {"x": 0, "y": 1, "z": 2}


def _check(skeleton, pair):
    p = skeleton.parents
    pp = np.where(p >= 0, pair[np.maximum(p, 0)], -1)      # pair of the parent
    par_of_pair = p[pair]                                   # parent of the pair
    bad = np.nonzero(pp != par_of_pair)[0]
    if len(bad):
        j = int(bad[0])
        raise DataError(f"symmetry pairs do not respect the hierarchy at joint {skeleton.names[j]!r} "
                        f"(its parent's partner is not its partner's parent)")


def mirror_pose(translations, rotations, scales, pairs, axis="x"):
    """Mirror local TRS arrays (..., J, 3/4/3) through the plane normal to ``axis``, swapping each
    joint with ``pairs[j]``. Returns new arrays (T, R, S)."""
    if axis not in _FLIP:
        raise DataError(f"mirror axis must be one of {', '.join(map(repr, _FLIP))}, got {axis!r}")
    a = _FLIP[axis]
    pairs = np.asarray(pairs, np.int64)
    T = np.array(np.asarray(translations)[..., pairs, :])
    R = np.array(np.asarray(rotations)[..., pairs, :])
    S = np.array(np.asarray(scales)[..., pairs, :])
    T[..., a] = -T[..., a]
    keep = np.ones(4, R.dtype)
    keep[[i for i in range(3) if i != a]] = -1
    R *= keep
    return T, R, S


def mirror_clip(skeleton, clip, pairs=None, axis="x", name=None):
    """The clip reflected through the plane normal to ``axis`` (model space), left and right
    swapped (``pairs`` from :func:`symmetry_pairs` by default). A dense Clip at the same keys."""
    from .clip import Clip
    pairs = symmetry_pairs(skeleton.names) if pairs is None else np.asarray(pairs, np.int64)
    if pairs.shape != (skeleton.num_joints,) or (pairs[pairs] != np.arange(len(pairs))).any():
        raise DataError("pairs must map each joint to its partner, both ways")
    _check(skeleton, pairs)
    d = clip.to_dense()
    if d.num_joints != skeleton.num_joints:
        raise DataError(f"clip {d.name!r} has {d.num_joints} joints, the skeleton {skeleton.num_joints}")
    T, R, S = mirror_pose(d.translations, d.rotations, d.scales, pairs, axis)
    out = Clip(name or d.name, d.fps, T, R, S, d.times, d.morph_weights)
    sig = getattr(clip, "skeleton_signature", None)
    if sig is not None:
        object.__setattr__(out, "skeleton_signature", sig)
    return out
