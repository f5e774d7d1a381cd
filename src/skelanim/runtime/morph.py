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


def _morph_inputs(positions, normals, lay, weights):
    pos = np.ascontiguousarray(positions, np.float32)
    nrm = pos if normals is None else np.ascontiguousarray(normals, np.float32)
    w = np.ascontiguousarray(np.atleast_2d(weights), np.float32)
    if w.ndim != 2 or w.shape[1] != lay.num_weights:
        raise DataError(f"morph weights have {w.shape[-1]} columns, the meshes have {lay.num_weights} targets")
    if pos.ndim != 2 or pos.shape[1] != 3 or nrm.shape != pos.shape:
        raise DataError(f"morphs: expected positions and normals (V, 3), got {pos.shape} and {nrm.shape}")
    if len(lay.vinfo) != len(pos):
        raise DataError(f"morph layout is for {len(lay.vinfo)} vertices, got {len(pos)}")
    return pos, nrm, w


_RUNS = {}     # id(vinfo) -> (vinfo, runs): a layout's vertex runs, computed once


def _runs(k, lay):
    """``_skin_kernels.morph_runs`` of a layout's vinfo, kept while the layout lives (layouts are
    immutable asset data)."""
    hit = _RUNS.get(id(lay.vinfo))
    if hit is not None and hit[0] is lay.vinfo:
        return hit[1]
    if len(_RUNS) > 64:
        _RUNS.clear()
    runs = k.morph_runs(lay.vinfo)
    _RUNS[id(lay.vinfo)] = (lay.vinfo, runs)
    return runs


def apply_morphs(positions, normals, lay: MorphLayout, weights, backend="auto", out=None, out_normals=None):
    """Morphed rest vertices of N characters: positions, normals (V, 3), weights (N, W) ->
    positions (N, V, 3), normals (N, V, 3) (unnormalized: skinning renormalizes; None when
    ``normals`` is None).

    ``out`` / ``out_normals``: float32 (N, V, 3) arrays to write into. The compiled kernel spreads
    characters × vertices over ``skelanim.threads`` threads. To skin the result with linear blend
    skinning, :func:`morph_skin_lbs` does both in one pass."""
    from .skinning import _compiled, _out, _run_blocks
    pos, nrm, w = _morph_inputs(positions, normals, lay, weights)
    N, V = w.shape[0], pos.shape[0]
    op = _out(out, (N, V, 3), "out")
    on = _out(out_normals if normals is not None else None, (N, V, 3), "out_normals")
    k = _compiled(backend)
    if k is not None:
        args = (pos, nrm, lay.deltas, lay.normal_deltas, _runs(k, lay), w, op, on,
                lay.has_normals and normals is not None)
        _run_blocks(k.morph, k.morph_par, args, N * V)
        return op, (on if normals is not None else None)
    base, stride, first, count = (lay.vinfo[:, i].astype(np.int64) for i in range(4))
    rp = np.repeat(pos[None], N, 0)
    rn = np.repeat(nrm[None], N, 0)
    for k in range(int(count.max(initial=0))):         # over target slots, not vertices
        has = k < count
        d = np.where(has, base + k * stride, 0)
        wk = np.where(has[None], w[:, np.where(has, first + k, 0)], 0.0)[..., None]
        rp += wk * lay.deltas[d][None]
        if lay.has_normals:
            rn += wk * lay.normal_deltas[d][None]
    op[...] = rp
    if normals is None:
        return op, None
    on[...] = rn
    return op, on


def morph_skin_lbs(mats, positions, normals, lay: MorphLayout, morph_weights, joints, weights, backend="auto",
                   out=None, out_normals=None):
    """Morph targets, then linear blend skinning, for N characters in one pass: the same result as
    ``skin_lbs(mats, *apply_morphs(positions, normals, lay, morph_weights), joints, weights)`` without
    the morphed (N, V, 3) intermediates (the compiled kernel morphs each vertex in registers).

    mats (N, J, 4, 4) skinning matrices; positions (V, 3); normals (V, 3) or None; lay the vertex
    set's :class:`MorphLayout`; morph_weights (N, W); joints, weights (V, K). Returns positions
    (N, V, 3) and, when normals are given, unit normals (N, V, 3). ``out`` / ``out_normals``: float32
    (N, V, 3) arrays to write into."""
    from .skinning import (_check, _check_shapes, _compiled, _joint_indices, _out, _run_blocks, skin_lbs,
                           _NO_NORMALS)
    pos, nrm, w = _morph_inputs(positions, normals, lay, morph_weights)
    mats = np.asarray(mats, np.float32)
    _check_shapes(mats, pos, joints, weights)
    joints = np.asarray(joints)
    _check(mats, joints, weights)
    N, V = mats.shape[0], pos.shape[0]
    if w.shape[0] != N:
        raise DataError(f"morph weights for {w.shape[0]} characters, matrices for {N}")
    k = _compiled(backend)
    if k is None:
        p, n = apply_morphs(pos, nrm, lay, w, backend="numpy")
        return skin_lbs(mats, p, joints, weights, None if normals is None else n, backend="numpy", out=out,
                        out_normals=out_normals)
    op = _out(out, (N, V, 3), "out")
    on = _out(out_normals, (N, V, 3), "out_normals") if normals is not None else _NO_NORMALS
    sw, ji = np.ascontiguousarray(weights, np.float32), _joint_indices(joints)
    args = (np.ascontiguousarray(mats), pos, nrm, lay.deltas, lay.normal_deltas, _runs(k, lay), w, ji, sw, op, on,
            normals is not None, lay.has_normals, k.influence_runs(sw))
    _run_blocks(k.morph_lbs, k.morph_lbs_par, args, N * V)
    return (op, on) if normals is not None else op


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
