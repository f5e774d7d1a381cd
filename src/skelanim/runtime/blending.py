"""Blending poses: two-pose lerp/slerp with a factor per character, and N-way weighted with masks."""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import slerp, qnormalize, hemisphere_align
from .sampling import Pose
from . import _kernels
from . import checks


def blend2(a: Pose, b: Pose, factor, out=None, backend="auto") -> Pose:
    """(1 - f) * A + f * B per character: lerp T and S (GLSL ``mix``), slerp R. factor: scalar or (N,)."""
    na, nb = checks.pose("pose a", a), checks.pose("pose b", b)
    if na != nb:
        raise DataError(f"poses a {na} and b {nb} differ in (N, J)")
    N = a.translations.shape[0]
    f = np.broadcast_to(np.asarray(factor, np.float32), (N,))
    if not np.isfinite(f).all():
        raise DataError("blend factor is NaN or inf")
    if backend != "numpy" and _kernels.available():
        if out is None:
            out = Pose(np.empty_like(a.translations), np.empty_like(a.rotations), np.empty_like(a.scales))
        _kernels.blend(*a, *b, np.ascontiguousarray(f), *out)
        return out
    fa = f[:, None, None]
    t = a.translations + (b.translations - a.translations) * fa
    s = a.scales + (b.scales - a.scales) * fa
    r = slerp(a.rotations, b.rotations, fa)
    if out is not None:
        for dst, src in zip(out, (t, r, s)):
            dst[...] = src
        return out
    return Pose(t, r, s)


def blend_weighted(poses, weights, masks=None, rest: Pose | None = None) -> Pose:
    """Weighted blend of K poses (ozz's BlendingJob): weights (K,) or (K, N), masks (K, J) in [0, 1].

    Per joint, each layer contributes ``weight * mask``; T and S are weighted means, rotations a
    normalized weighted sum after aligning every layer to the first's hemisphere. Where the total
    weight of a joint is 0, the ``rest`` pose (or the first pose) is used.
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
