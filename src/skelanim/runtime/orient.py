"""The design's OrientBones: world matrices that place a unit pyramid along each bone.

The pyramid model has its base centred at the origin and its apex at +Y = 1 (base half-width
``skelanim.render.meshes.PYRAMID_HALF_WIDTH``). For bone j, the returned matrix maps +Y onto the
segment from joint j to its *first* child (the lowest-index child; for a joint with several
children, e.g. the hips, the first child in parent-first order), scaled uniformly by the segment
length so the pyramid keeps its proportions. The pyramid's X axis follows the joint's own world X
axis projected off the bone, so the pyramid twists with the joint. A leaf gets a stub a quarter of
its parent bone's length along the parent's direction; a lone root gets a stub of length
``leaf_length``.

The other children of a branching joint get their own pyramids from :func:`branch_pairs` and
:func:`segment_bones` (the renderer adds them); :func:`bone_pairs` lists every parent -> child bone.
"""
from __future__ import annotations

import numpy as np


def orient_bones(skeleton, world, leaf_fraction=0.25, leaf_length=0.05):
    """Bone display matrices (N, J, 4, 4) from world matrices (N, J, 4, 4)."""
    world = np.asarray(world)
    p = skeleton.parents
    fc = skeleton.first_child
    pos = world[..., :3, 3]
    J = len(p)
    has_child = fc >= 0
    child_pos = pos[:, np.where(has_child, fc, np.arange(J))]
    parent_pos = pos[:, np.where(p >= 0, p, np.arange(J))]
    d_child = child_pos - pos
    d_parent = pos - parent_pos
    lp = np.linalg.norm(d_parent, axis=-1, keepdims=True)
    stub = np.where(lp > 1e-8, d_parent / np.maximum(lp, 1e-12) * (lp * leaf_fraction), 0)
    stub = np.where((lp > 1e-8), stub, np.array([0, leaf_length, 0], world.dtype))
    d = np.where(has_child[None, :, None], d_child, stub)
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    y = np.where(length > 1e-12, d / np.maximum(length, 1e-12), np.array([0, 1, 0], world.dtype))
    # X: the joint's world X axis made perpendicular to the bone; fall back to its Z axis
    ax = world[..., :3, 0]
    ax = ax / np.maximum(np.linalg.norm(ax, axis=-1, keepdims=True), 1e-12)
    az = world[..., :3, 2]
    az = az / np.maximum(np.linalg.norm(az, axis=-1, keepdims=True), 1e-12)
    xa = ax - np.sum(ax * y, -1, keepdims=True) * y
    xb = az - np.sum(az * y, -1, keepdims=True) * y
    na = np.linalg.norm(xa, axis=-1, keepdims=True)
    nb = np.linalg.norm(xb, axis=-1, keepdims=True)
    x = np.where(na > 0.1, xa / np.maximum(na, 1e-12), xb / np.maximum(nb, 1e-12))
    z = np.cross(x, y)
    out = np.zeros(world.shape, world.dtype)
    out[..., :3, 0] = x * length
    out[..., :3, 1] = y * length
    out[..., :3, 2] = z * length
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1
    return out


def bone_pairs(parents) -> np.ndarray:
    """Every parent -> child bone as (K, 2) int64 rows (parent, child), children in index order."""
    p = np.asarray(getattr(parents, "parents", parents), np.int64)
    c = np.nonzero(p >= 0)[0]
    return np.stack([p[c], c], 1) if len(c) else np.zeros((0, 2), np.int64)


def branch_pairs(skeleton) -> np.ndarray:
    """The bones :func:`orient_bones` does not draw: (parent, child) for every child that is not its
    parent's first child (a joint with several children, e.g. the hips, gets one pyramid per child
    only with these added)."""
    pairs = bone_pairs(skeleton)
    if not len(pairs):
        return pairs
    return pairs[skeleton.first_child[pairs[:, 0]] != pairs[:, 1]]


def segment_bones(positions, pairs, x_axes=None) -> np.ndarray:
    """Pyramid matrices (..., K, 4, 4) for the segments pairs[k] = (a, b) between joint positions
    (..., J, 3): base at a, apex at b, scaled uniformly by the length (as :func:`orient_bones`).
    The pyramid's X axis follows ``x_axes[a]`` (..., J, 3) made perpendicular to the bone when
    given, else any perpendicular."""
    pos = np.asarray(positions, np.float32)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    a, b = pos[..., pairs[:, 0], :], pos[..., pairs[:, 1], :]
    d = b - a
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    y = np.where(length > 1e-12, d / np.maximum(length, 1e-12), np.array([0, 1, 0], np.float32))
    if x_axes is not None:
        hint = np.asarray(x_axes, np.float32)[..., pairs[:, 0], :]
    else:
        hint = np.broadcast_to(np.array([1, 0, 0], np.float32), y.shape)
    alt = np.broadcast_to(np.array([0, 0, 1], np.float32), y.shape)
    xa = hint - np.sum(hint * y, -1, keepdims=True) * y
    xb = alt - np.sum(alt * y, -1, keepdims=True) * y
    na, nb = np.linalg.norm(xa, axis=-1, keepdims=True), np.linalg.norm(xb, axis=-1, keepdims=True)
    x = np.where(na > 0.1, xa / np.maximum(na, 1e-12), xb / np.maximum(nb, 1e-12))
    z = np.cross(x, y)
    out = np.zeros(a.shape[:-1] + (4, 4), np.float32)
    out[..., :3, 0] = x * length
    out[..., :3, 1] = y * length
    out[..., :3, 2] = z * length
    out[..., :3, 3] = a
    out[..., 3, 3] = 1
    return out
