"""Blending poses: two-pose lerp/slerp with a factor per character, and N-way weighted with masks."""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import slerp, nlerp, qnormalize, hemisphere_align
from .pose import Pose
from . import _kernels


def blend2(a: Pose, b: Pose, factor, out=None, backend="auto", rotation="slerp") -> Pose:
    """(1 - f) * A + f * B per character: lerp T and S (GLSL ``mix``), slerp R. factor: scalar or (N,)
    (outside [0, 1] it extrapolates, along the same arc for R).
    ``a``, ``b``: poses of N characters, T (N, J, 3), R (N, J, 4), S (N, J, 3) (a Pose or a 3-tuple;
    one character's (J, ...) arrays give one back), float32 (other dtypes are converted).

    ``rotation="nlerp"``: normalized lerp on the shorter arc instead of slerp (as ozz blends);
    faster, with an angle error of at most 0.03° for keys 30° apart, 0.27° at 60°, 0.92° at 90°
    (8.1° in the worst case, 180°): docs/performance.md."""
    if rotation not in ("slerp", "nlerp"):
        raise DataError(f"blend2: rotation must be 'slerp' or 'nlerp', got {rotation!r}")
    if not _plain(a, b, out):
        a, b, one = _poses2(a, b, out)
        if one:                                  # one character's (J, ...) arrays: one back
            res = blend2(a, b, np.reshape(np.asarray(factor, np.float32), (1,)) if np.ndim(factor) else factor,
                         None, backend, rotation)
            res = Pose(*(x[0] for x in res))
            if out is not None:
                for dst, src in zip(out, res):
                    dst[...] = src
                return out
            return res
    N = a.translations.shape[0]
    f = factor
    if not (type(f) is np.ndarray and f.dtype == np.float32 and f.shape == (N,) and f.flags.c_contiguous):
        try:
            f = np.ascontiguousarray(np.broadcast_to(np.asarray(factor, np.float32), (N,)))
        except (ValueError, TypeError):
            raise DataError(f"blend2: factor must be a number or one per character ({N}), got shape "
                            f"{np.shape(factor)}") from None
    if backend != "numpy" and _kernels.available():
        # the common case (a 1000-character crowd) takes one Python wrapper and one compiled call,
        # which checks the factors itself: this call's overhead is part of every frame
        if out is None:
            out = Pose(np.empty_like(a.translations), np.empty_like(a.rotations), np.empty_like(a.scales))
        if not _kernels.blend2(*a, *b, f, *out, rotation == "nlerp"):
            raise DataError("blend factor is NaN or inf")
        return out
    if not np.isfinite(f).all():
        raise DataError("blend factor is NaN or inf")
    fa = f[:, None, None]
    t = a.translations + (b.translations - a.translations) * fa
    s = a.scales + (b.scales - a.scales) * fa
    if rotation == "slerp":
        r = slerp(a.rotations, b.rotations, fa)
    else:
        r = nlerp(a.rotations, b.rotations, fa).astype(np.float32)
    if out is not None:
        for dst, src in zip(out, (t, r, s)):
            dst[...] = src
        return out
    return Pose(t, r, s)


def _plain(a, b, out):
    """The fast path's inputs: two Poses of float32 (N, J, ...) arrays of one shape, ``out`` None or the
    same (checked in a few attribute reads: this call's overhead is part of every frame)."""
    if type(a) is not Pose or type(b) is not Pose:
        return False
    t, r, s = a
    sh = t.shape
    if (len(sh) != 3 or sh[2] != 3 or r.shape != (sh[0], sh[1], 4) or s.shape != sh or t.dtype != np.float32
            or r.dtype != np.float32 or s.dtype != np.float32):
        return False
    if b.translations.shape != sh or b.rotations.shape != r.shape or b.scales.shape != sh or (
            b.translations.dtype != np.float32 or b.rotations.dtype != np.float32 or b.scales.dtype != np.float32):
        return False
    return out is None or (type(out) is Pose and out.translations.shape == sh and out.rotations.shape == r.shape
                           and out.scales.shape == sh)


def _poses2(a, b, out):
    """(a, b, one character?) as float32 Poses of (N, J, ...) arrays, or DataError naming the mismatch."""
    from ._batch import check_pose
    poses = []
    for name, p in (("a", a), ("b", b)):
        try:
            t, r, s = (np.asarray(x, np.float32) for x in p)
        except (TypeError, ValueError):
            raise DataError(f"blend2: {name} must be a pose (translations, rotations, scales), got "
                            f"{type(p).__name__}") from None
        J = t.shape[-2] if t.ndim >= 2 else -1
        lead = check_pose((t, r, s), J, f"blend2: {name}")
        if len(lead) > 1:
            raise DataError(f"blend2: {name} has leading shape {lead}: expected (N, J, ...) or one character's (J, ...)")
        poses.append(Pose(t, r, s))
    pa, pb = poses
    if pa.translations.shape != pb.translations.shape:
        raise DataError(f"blend2: the poses differ in shape: a {pa.translations.shape[:-1]}, b "
                        f"{pb.translations.shape[:-1]} (characters, joints)")
    if out is not None:
        try:
            shapes = tuple(np.shape(x) for x in out)
        except TypeError:
            shapes = None
        if shapes != (pa.translations.shape, pa.rotations.shape, pa.scales.shape):
            raise DataError(f"blend2: out must be a pose of the inputs' shapes, got {shapes}")
    one = pa.translations.ndim == 2
    if one:
        pa, pb = Pose(*(x[None] for x in pa)), Pose(*(x[None] for x in pb))
    return pa, pb, one


def blend_weighted(poses, weights, masks=None, rest: Pose | None = None) -> Pose:
    """Weighted blend of K poses (ozz's BlendingJob): weights (K,) or (K, N), masks (K, J) in [0, 1].

    Per joint, each layer contributes ``weight * mask``; T and S are weighted means, rotations a
    normalized weighted sum after aligning every layer to the first's hemisphere. Where the total
    weight of a joint is 0, the ``rest`` pose (or the first pose) is used.

    This is ozz's nlerp rule, not the layer stack's (:func:`blend_layers`, the Animator and Crowd:
    a running slerp by ``w / total so far``, exact for two poses like :func:`blend2`): for three
    poses within 60 degrees of each other the two differ by up to 1.8 degrees, and by up to 180 for
    unrelated rotations, where aligning to the first pose's hemisphere decides. Compare a stack
    with :func:`blend_layers`, not with this.
    """
    K = len(poses)
    if K == 0:
        raise DataError("blend_weighted needs at least one pose")
    N, J = poses[0].shape
    w = np.asarray(weights, np.float32)
    w = np.broadcast_to(w.reshape(K, -1) if w.ndim == 1 else w, (K, N)) if w.ndim <= 2 else None
    if w is None:
        raise DataError("weights must have shape (K,) or (K, N)")
    m = np.ones((K, J), np.float32) if masks is None else np.asarray(masks, np.float32)
    if m.shape != (K, J):
        raise DataError(f"masks have shape {m.shape}, expected ({K}, {J})")
    if not (np.isfinite(w).all() and np.isfinite(m).all()) or (w < 0).any() or (m < 0).any():
        raise DataError("blend weights and masks must be finite and >= 0")
    wj = w[:, :, None] * m[:, None, :]                       # (K, N, J)
    total = wj.sum(0)                                        # (N, J)
    safe = np.where(total > 0, total, 1)[..., None]
    T = np.stack([p.translations for p in poses])
    S = np.stack([p.scales for p in poses])
    R = np.stack([p.rotations for p in poses])
    R = hemisphere_align(R, R[:1])
    t = (wj[..., None] * T).sum(0) / safe
    s = (wj[..., None] * S).sum(0) / safe
    r = qnormalize((wj[..., None] * R).sum(0))
    fallback = rest if rest is not None else poses[0]
    zero = (total <= 0)[..., None]
    return Pose(np.where(zero, np.broadcast_to(fallback.translations, t.shape), t).astype(np.float32),
                np.where(zero, np.broadcast_to(fallback.rotations, r.shape), r).astype(np.float32),
                np.where(zero, np.broadcast_to(fallback.scales, s.shape), s).astype(np.float32))


OVERRIDE, ADDITIVE = 0, 1        # layer modes


def _ready(x, dtype, shape):
    return isinstance(x, np.ndarray) and x.dtype == dtype and x.shape == shape and x.flags.c_contiguous


def _as(x, dtype, shape):
    """x as a C-contiguous array of dtype and shape (broadcast), without a copy when it is one."""
    return x if _ready(x, dtype, shape) else np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype), shape))


def blend_layers(layers: Pose, rows, weights, masks, mask_idx, modes, rest: Pose, threshold=0.1,
                 out: Pose | None = None, backend="auto", check=True) -> Pose:
    """Evaluate a stack of L layers for N characters (ozz's BlendingJob, plus three.js's additive).

    layers: Pose of (L, R, J, ...) sampled layer poses (R rows per layer slot); rows (N, L) int64:
    the row of character n's layer l in ``layers`` or -1 when that layer is off; weights (N, L);
    masks (M, J) per-joint weights in [0, 1] and mask_idx (N, L) into them; modes (N, L):
    ``OVERRIDE`` (0) or ``ADDITIVE`` (1); rest: Pose (J, ...) (the skeleton's rest pose).

    Per joint, the override layers in slot order give the weighted mean (w = weight × mask): T and
    S lerped and R slerped by w / (total so far), which for two layers is exactly ``blend2``. Where
    the total weight is under ``threshold``, the rest pose fills in with weight ``threshold -
    total`` (all rest at total 0). Then each additive layer applies its delta with its weight:
    ``t += w·Δt``, ``s *= 1 + w·(Δs − 1)``, ``r = r · slerp(identity, Δr, w)``. Returns (N, J) Pose.
    """
    LT, LR, LS = layers
    rows = np.ascontiguousarray(rows, np.int64)
    N, L = rows.shape
    J = rest.translations.shape[-2]
    w = _as(weights, np.float32, (N, L))
    m = np.ascontiguousarray(masks, np.float32)
    mi = _as(mask_idx, np.int64, (N, L))
    md = _as(modes, np.int8, (N, L))
    if check:           # (``check=False``: a caller that validated its weights, masks and ids itself)
        if not (np.isfinite(w).all() and np.isfinite(m).all()) or (w < 0).any() or (m < 0).any():
            raise DataError("layer weights and masks must be finite and >= 0")
        if m.ndim != 2 or m.shape[1] != J:
            raise DataError(f"masks have shape {m.shape}, expected (M, {J})")
        if mi.size and (mi.min() < 0 or mi.max() >= len(m)):
            raise DataError(f"mask index out of range [0, {len(m)})")
        R_ = np.shape(LT)[1] if np.ndim(LT) >= 2 else 0       # rows per layer slot
        if np.shape(LT)[0] < L:
            raise DataError(f"rows name {L} layer slots, the layers hold {np.shape(LT)[0]}")
        if rows.size and (rows.min() < -1 or rows.max() >= R_):   # (read past the layers: heap garbage)
            bad = int(rows.max() if rows.max() >= R_ else rows.min())
            raise DataError(f"layer row {bad} out of range [-1, {R_}) (-1: the layer is off)")
    thr = np.float32(max(float(threshold), 1e-6))
    rT, rR, rS = (x if _ready(x, np.float32, x.shape) and x.ndim == 2 else
                  np.ascontiguousarray(np.reshape(x, (J, -1)), np.float32) for x in rest)
    if out is None:
        out = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32), np.empty((N, J, 3), np.float32))
    if backend != "numpy" and _kernels.available():
        _kernels.blend_layers(LT, LR, LS, rows, w, m, mi, md, rT, rR, rS, thr, *out)
        return out
    from ..math import qmul
    t = np.broadcast_to(rT, (N, J, 3)).copy()
    r = np.broadcast_to(rR, (N, J, 4)).copy()
    s = np.broadcast_to(rS, (N, J, 3)).copy()
    tot = np.zeros((N, J), np.float32)
    ident = np.array([0, 0, 0, 1], np.float32)
    for mode in (OVERRIDE, ADDITIVE):
        for l in range(L):
            on = (rows[:, l] >= 0) & (md[:, l] == mode)
            row = np.where(on, rows[:, l], 0)
            wj = np.where(on[:, None], w[:, l, None] * m[mi[:, l]], 0.0).astype(np.float32)   # (N, J)
            if not (wj > 0).any():
                continue
            lt, lr, ls = LT[l][row], LR[l][row], LS[l][row]
            if mode == OVERRIDE:
                tot = tot + wj
                f = np.where(wj > 0, wj / np.where(tot > 0, tot, 1), 0)[..., None]
                t = t + (lt - t) * f
                s = s + (ls - s) * f
                r = slerp(r, lr, f)
            else:
                wj = wj[..., None]
                t = t + lt * wj
                s = s * (1 + (ls - 1) * wj)
                r = qmul(r, slerp(np.broadcast_to(ident, lr.shape), lr, wj))
        if mode == OVERRIDE:
            low = (tot < thr)[..., None]
            f = (tot / thr)[..., None]
            t = np.where(low, rT + (t - rT) * f, t)
            s = np.where(low, rS + (s - rS) * f, s)
            r = np.where(low, slerp(np.broadcast_to(rR, r.shape), r, f), r)
    for dst, src in zip(out, (t, r, s)):
        dst[...] = src
    return out
