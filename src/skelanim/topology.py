"""Skeleton topology edits that keep the world motion of every kept joint: remove (merge into the
parent) joints, or keep a named subset, e.g. CMU's 31 joints -> a 24-joint layout.

A removed joint's transform is folded into its children: a kept joint's new local transform is
W(new parent)⁻¹ · W(joint), from the world matrices of the full skeleton, for the rest pose and for
every key of every clip, so kept joints' world matrices are unchanged (to float rounding; exact TRS
needs no shear, which holds for rotations with uniform or no scale). Skin influences on a removed
joint move to its nearest kept ancestor.
"""
from __future__ import annotations

import numpy as np

from .errors import DataError
from .math import mat_to_trs, invert_affine

__all__ = ["remove_joints", "keep_joints"]


def _new_parents(skeleton, keep):
    """For kept joints: the nearest kept ancestor (old index) or -1; and old -> nearest kept self-or-ancestor."""
    p = skeleton.parents
    J = len(p)
    up = np.full(J, -1, np.int64)          # nearest kept self-or-ancestor of every joint
    for j in range(J):                     # parent-first: parents are resolved before children
        up[j] = j if keep[j] else (up[p[j]] if p[j] >= 0 else -1)
    anc = np.array([up[p[j]] if p[j] >= 0 else -1 for j in range(J)], np.int64)
    return anc, up


def _relocal(world, kept, anc):
    """Local matrices of the kept joints relative to their nearest kept ancestors (..., K, 4, 4)."""
    w = world[..., kept, :, :]
    a = anc[kept]
    has = a >= 0
    parent_w = world[..., np.maximum(a, 0), :, :]
    local = invert_affine(parent_w) @ w
    return np.where(has[:, None, None], local, w)


def remove_joints(asset_or_skeleton, names, clips=None):
    """Remove the joints ``names`` (their children are re-parented to the nearest kept ancestor).

    Pass an :class:`~skelanim.asset.Asset` (returns a new Asset: skeleton, clips, skins remapped,
    meshes kept) or a :class:`~skelanim.skeleton.Skeleton` and ``clips`` (returns
    ``(skeleton, clips)``). Clips become dense; their key times are kept.
    """
    from .asset import Asset, Skin, top_k_influences
    from .clip import Clip
    from .runtime import Pose, pose_to_world
    from .skeleton import Skeleton
    is_asset = isinstance(asset_or_skeleton, Asset)
    sk = asset_or_skeleton.skeleton if is_asset else asset_or_skeleton
    clips = list(asset_or_skeleton.clips if is_asset else (clips or []))
    drop = {names} if isinstance(names, str) else set(names)      # one name, not its letters
    missing = drop - set(sk.names)
    if missing:
        raise DataError(f"no joint named {sorted(missing)[0]!r} to remove")
    keep = np.array([n not in drop for n in sk.names])
    if not keep.any():
        raise DataError("cannot remove every joint")
    kept = np.nonzero(keep)[0]
    anc, up = _new_parents(sk, keep)
    new_index = np.full(sk.num_joints, -1, np.int64)
    new_index[kept] = np.arange(len(kept))
    parents = np.where(anc[kept] >= 0, new_index[np.maximum(anc[kept], 0)], -1)
    rest_w = sk.rest_world().astype(np.float64)
    t, r, s = mat_to_trs(_relocal(rest_w, kept, anc))
    bind = sk.inverse_bind[kept]
    # locals recomputed from world matrices are plain T·R·S: no segment scale compensation left
    sk2 = Skeleton(tuple(sk.names[i] for i in kept), parents.astype(np.int32), t, r, s, bind)
    out = []
    for c in clips:
        d = c.to_dense()
        w = pose_to_world(sk, Pose(*[np.asarray(x, np.float64) for x in (d.translations, d.rotations, d.scales)]),
                          backend="numpy")
        t, r, s = mat_to_trs(_relocal(w, kept, anc))
        out.append(Clip(d.name, d.fps, t, r, s, d.times, d.morph_weights))
    if not is_asset:
        return sk2, out
    a = asset_or_skeleton
    skins = []
    for sk_ in a.skins:
        j = up[sk_.joints.astype(np.int64)]
        j = np.where(j < 0, kept[0], j)              # influences above every kept joint: the first root
        skins.append(Skin(sk_.mesh, *top_k_influences(new_index[j], sk_.weights)))
    return Asset(sk2, out, list(a.meshes), skins, a.source, dict(a.meta))


def keep_joints(asset_or_skeleton, names, clips=None):
    """Keep only the joints ``names`` (and fold every other joint into its kept descendants); see
    :func:`remove_joints`."""
    sk = getattr(asset_or_skeleton, "skeleton", asset_or_skeleton)
    want = {names} if isinstance(names, str) else set(names)
    missing = want - set(sk.names)
    if missing:
        raise DataError(f"no joint named {sorted(missing)[0]!r} to keep")
    return remove_joints(asset_or_skeleton, [n for n in sk.names if n not in want], clips)
