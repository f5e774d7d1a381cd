"""Joint masks by name: per-joint weights (J,) float32 in [0, 1] for masked layers.

``subtree(sk, "spine1")`` is the joint and all its descendants; ``matching(sk, "*_l")`` joints
whose names match a glob (or a regular expression with ``regex=True``); ``from_weights(sk,
{"spine1": 0.3, "spine2": 0.6})`` explicit weights; ``invert`` / ``union`` / ``scale`` combine
them. A mask is a plain array: pass it as ``mask=`` to ``Animator.add_layer`` / ``Crowd.add_layer``.
"""
from __future__ import annotations

import fnmatch
import re

import numpy as np

from ..errors import DataError

__all__ = ["subtree", "matching", "from_weights", "invert", "union", "scale", "descendants"]


def _joint(skeleton, name) -> int:
    if isinstance(name, (int, np.integer)):
        if not 0 <= int(name) < skeleton.num_joints:
            raise DataError(f"joint index {name} out of range [0, {skeleton.num_joints})")
        return int(name)
    return skeleton.index(name)


def descendants(skeleton, name) -> np.ndarray:
    """Boolean (J,): the joint ``name`` and everything below it (one step per depth level)."""
    from ..skeleton import depth_levels
    j = _joint(skeleton, name)
    inside = np.zeros(skeleton.num_joints, bool)
    inside[j] = True
    parents = skeleton.parents
    for level in depth_levels(parents)[1:]:
        inside[level] |= inside[parents[level]]
    return inside


def subtree(skeleton, name, weight: float = 1.0, include_root: bool = True) -> np.ndarray:
    """Weights (J,): ``weight`` on joint ``name`` and its descendants, 0 elsewhere."""
    m = descendants(skeleton, name).astype(np.float32) * np.float32(weight)
    if not include_root:
        m[_joint(skeleton, name)] = 0
    return _check(m)


def matching(skeleton, pattern: str, weight: float = 1.0, regex: bool = False) -> np.ndarray:
    """Weights (J,): ``weight`` on joints whose name matches ``pattern`` (glob, or regex)."""
    rx = re.compile(pattern) if regex else re.compile(fnmatch.translate(pattern))
    m = np.array([bool(rx.fullmatch(n) if not regex else rx.search(n)) for n in skeleton.names], np.float32)
    if not m.any():
        raise DataError(f"no joint name matches {pattern!r}")
    return _check(m * np.float32(weight))


def from_weights(skeleton, weights: dict, default: float = 0.0) -> np.ndarray:
    """Weights (J,) from ``{joint name: weight}``; other joints get ``default``."""
    m = np.full(skeleton.num_joints, default, np.float32)
    for name, w in weights.items():
        m[_joint(skeleton, name)] = w
    return _check(m)


def invert(mask) -> np.ndarray:
    return _check(1 - np.asarray(mask, np.float32))


def union(*masks) -> np.ndarray:
    return _check(np.max(np.stack([np.asarray(m, np.float32) for m in masks]), 0))


def scale(mask, factor: float) -> np.ndarray:
    return _check(np.asarray(mask, np.float32) * np.float32(factor))


def _check(m):
    if not np.isfinite(m).all() or (m < 0).any() or (m > 1).any():
        raise DataError("mask weights must lie in [0, 1]")
    return m.astype(np.float32)
