"""The design's OrientBones: world matrices that place a unit pyramid along each bone.

The pyramid model has its base centred at the origin and its apex at +Y = 1 (base half-width
``skelanim.render.meshes.PYRAMID_HALF_WIDTH``). For bone j, the returned matrix maps +Y onto the
segment from joint j to its *first* child (the lowest-index child; for a joint with several
children, e.g. the hips, the first child in parent-first order), scaled uniformly by the segment
length so the pyramid keeps its proportions. The pyramid's X axis follows the joint's own world X
axis projected off the bone, so the pyramid twists with the joint. A leaf gets a stub a quarter of
its parent bone's length along the parent's direction; a lone root gets a stub of length
``leaf_length``.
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
