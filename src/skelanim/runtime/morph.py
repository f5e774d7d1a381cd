"""Morph targets (blend shapes) at runtime: p' = p + Σₘ wₘ · Δpₘ (normals likewise), before skinning.

A :class:`MorphLayout` holds the targets of one drawn vertex set (one mesh, or several meshes merged
as ``Asset.merged_skin`` merges them) compactly: each mesh's deltas as a block (M, V) target-major,
and per vertex (base, stride, first weight column, target count), so vertex v of a mesh with M
targets reads Δ[base + k · stride] for k < M against weight column ``first + k`` of the asset's
``morph_weights`` (``Asset.morph_slices()`` order). The CPU kernel, the skin compute shader and the
renderer's vertex shaders all read this same layout.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import DataError
from . import _kernels


class MorphLayout(NamedTuple):
    deltas: np.ndarray           # (D, 3) float32 position deltas, every target of every mesh
    normal_deltas: np.ndarray    # (D, 3) float32 normal deltas (zeros where a target has none)
    vinfo: np.ndarray            # (V, 4) int32: base, stride, first weight column, target count
    num_weights: int             # W, the asset's total target count (width of morph_weights)
    has_normals: bool            # any target displaces normals


def layout(meshes, columns, num_weights) -> MorphLayout | None:
    """Layout of ``meshes`` drawn as one vertex set in this order; ``columns[i]`` is mesh i's first
    weight column. None when none of them has targets."""
    if not any(m.num_morphs for m in meshes):
        return None
    dp, dn, info, base = [], [], [], 0
    for m, first in zip(meshes, columns):
        V, M = m.num_vertices, m.num_morphs
        v = np.arange(V, dtype=np.int64)
        info.append(np.stack([base + v, np.full(V, V), np.full(V, first), np.full(V, M)], 1))
        if M:
            dp.append(m.morph_targets.reshape(-1, 3))
            dn.append(np.zeros((M * V, 3), np.float32) if m.morph_normals is None else m.morph_normals.reshape(-1, 3))
            base += M * V
    vinfo = np.concatenate(info).astype(np.int32)
    if base >= 2 ** 31:
        raise DataError(f"morph targets hold {base} deltas, more than the int32 layout allows")
    return MorphLayout(np.ascontiguousarray(np.concatenate(dp), np.float32),
                       np.ascontiguousarray(np.concatenate(dn), np.float32), vinfo, int(num_weights),
                       any(m.morph_normals is not None for m in meshes if m.num_morphs))


def asset_layout(asset, first_only=True) -> MorphLayout | None:
    """Layout of the vertex set ``asset.merged_skin(first_only)`` returns (same meshes, same order)."""
    pairs = asset.skinned_meshes()
    if not pairs:
        return None
    if first_only:
        g = pairs[0][0].group or pairs[0][0].name
        pairs = [(m, s) for m, s in pairs if (m.group or m.name) == g]
    slices = asset.morph_slices()
    index = {id(m): i for i, m in enumerate(asset.meshes)}
    meshes = [m for m, _ in pairs]
    return layout(meshes, [slices[index[id(m)]].start for m in meshes], asset.num_morphs)


def apply_morphs(positions, normals, lay: MorphLayout, weights, backend="auto"):
    """Morphed rest vertices of N characters: positions, normals (V, 3), weights (N, W) ->
    positions (N, V, 3), normals (N, V, 3) (unnormalized: skinning renormalizes)."""
    pos = np.ascontiguousarray(positions, np.float32)
    nrm = np.ascontiguousarray(normals, np.float32)
    w = np.ascontiguousarray(np.atleast_2d(weights), np.float32)
    if w.shape[1] != lay.num_weights:
        raise DataError(f"morph weights have {w.shape[1]} columns, the meshes have {lay.num_weights} targets")
    if len(lay.vinfo) != len(pos):
        raise DataError(f"morph layout is for {len(lay.vinfo)} vertices, got {len(pos)}")
    N, V = w.shape[0], pos.shape[0]
    if backend != "numpy" and _kernels.available():
        op, on = np.empty((N, V, 3), np.float32), np.empty((N, V, 3), np.float32)
        _kernels.morph(pos, nrm, lay.deltas, lay.normal_deltas, lay.vinfo, w, op, on, lay.has_normals)
        return op, on
    base, stride, first, count = (lay.vinfo[:, i].astype(np.int64) for i in range(4))
    op = np.repeat(pos[None], N, 0)
    on = np.repeat(nrm[None], N, 0)
    for k in range(int(count.max(initial=0))):         # over target slots, not vertices
        has = k < count
        d = np.where(has, base + k * stride, 0)
        wk = np.where(has[None], w[:, np.where(has, first + k, 0)], 0.0)[..., None]
        op += wk * lay.deltas[d][None]
        if lay.has_normals:
            on += wk * lay.normal_deltas[d][None]
    return op, on


def blend_morph_weights(layers, rows, weights, modes, defaults, threshold=0.1, out=None):
    """Morph weights of N characters from L layers, as ``blend_layers`` blends joints (no joint mask:
    weights are not joint tracks): override layers give the weighted mean, with the ``defaults``
    (W,) filling in up to ``threshold`` total weight (as the rest pose does); each additive layer
    then adds ``weight · (its weights − defaults)``.

    layers (L, R, W) sampled weights; rows (N, L) row of each character's layer, -1 = off;
    weights (N, L); modes (N, L) OVERRIDE / ADDITIVE. Returns (N, W) float32 (vectorized; a loop
    over layer slots only)."""
    from .blending import OVERRIDE, ADDITIVE
    layers = np.asarray(layers, np.float32)
    rows = np.asarray(rows, np.int64)
    N, L = rows.shape
    w = np.broadcast_to(np.asarray(weights, np.float32), (N, L))
    md = np.broadcast_to(np.asarray(modes), (N, L))
    d = np.asarray(defaults, np.float32)
    acc = np.zeros((N, len(d)), np.float32)
    tot = np.zeros(N, np.float32)
    for l in range(L):
        # only the characters whose layer is on read a row: an off layer's buffer may hold anything
        # (NaN included), and 0 * NaN would poison the sum
        on = np.flatnonzero((rows[:, l] >= 0) & (md[:, l] == OVERRIDE))
        acc[on] += w[on, l, None] * layers[l, rows[on, l]]
        tot[on] += w[on, l]
    thr = np.float32(max(float(threshold), 1e-6))
    res = (acc + np.maximum(thr - tot, 0)[:, None] * d) / np.maximum(tot, thr)[:, None]
    for l in range(L):
        on = np.flatnonzero((rows[:, l] >= 0) & (md[:, l] == ADDITIVE))
        res[on] += w[on, l, None] * (layers[l, rows[on, l]] - d)
    if out is None:
        return res.astype(np.float32)
    out[...] = res
    return out


def clip_weights(clip, times, loop=True, defaults=None):
    """Morph weights (N, W) of a clip at clip-local times (N,): lerped at the clip's keys (the same
    key search as its joints), or ``defaults`` (W,) repeated where the clip animates none."""
    t = np.atleast_1d(np.asarray(times, np.float64))
    fn = getattr(clip, "sample_morph_weights", None)
    w = fn(t, loop) if fn is not None else None
    if w is None:
        d = np.zeros(0, np.float32) if defaults is None else np.asarray(defaults, np.float32)
        return np.repeat(d[None], len(t), 0)
    if defaults is not None and w.shape[1] != len(defaults):
        raise DataError(f"clip {clip.name!r} animates {w.shape[1]} morph weights, the meshes have {len(defaults)}")
    return w
