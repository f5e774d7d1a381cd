"""Blend spaces: clips placed at parameter values (speed; 2D velocity), weighted by a parameter.

1D: linear between the two neighbouring samples (clamped at the ends). 2D: gradient-band
interpolation (Johansen, "Automated semi-procedural animation", 2009): sample i's influence is
min over j of clamp(1 − (x − pᵢ)·(pⱼ − pᵢ) / |pⱼ − pᵢ|², 0, 1), normalized; it is 1 at its own
sample and 0 at every other, with no triangulation.

In a layer stack (:meth:`LayerStack.add_blend_space`) the clips of a space play *phase
synchronized*: one normalized time φ per character advances by dt · rate / Σ wₖ·dₖ (the weighted
cycle length) and clip k plays at φ·dₖ, so a walk (1 s) and a run (0.67 s) blended 50/50 make one
0.83 s cycle with the feet in step (ozz's motion-blending sample, Unity blend trees).
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError


class BlendSpace:
    """``clips`` (K names) at ``positions`` (K,) for 1D or (K, 2) for 2D."""

    def __init__(self, clips, positions):
        self.clips = list(clips)
        p = np.asarray(positions, np.float64)
        if p.ndim == 1:
            p = p[:, None]
        if p.ndim != 2 or p.shape[0] != len(self.clips) or p.shape[1] not in (1, 2) or len(self.clips) < 1:
            raise DataError(f"a blend space needs one position (1D) or two (2D) per clip, got {np.shape(positions)} "
                            f"for {len(self.clips)} clips")
        if not np.isfinite(p).all():
            raise DataError("blend space positions must be finite")
        if p.shape[1] == 1 and len(np.unique(p[:, 0])) != len(p):
            raise DataError("1D blend space positions must be distinct")
        self.positions = p
        self.dims = p.shape[1]

    def weights(self, param) -> np.ndarray:
        """Weights (N, K) summing to 1 for parameters (N,) (1D) or (N, 2) (2D)."""
        x = np.asarray(param, np.float64)
        if self.dims == 1:
            x = x.reshape(-1)
            return self._weights_1d(x)
        x = x.reshape(-1, 2)
        return self._weights_2d(x)

    def _weights_1d(self, x):
        p = self.positions[:, 0]
        K = len(p)
        order = np.argsort(p)
        ps = p[order]
        w = np.zeros((len(x), K))
        if K == 1:
            w[:, 0] = 1
            return w
        xc = np.clip(x, ps[0], ps[-1])
        i = np.clip(np.searchsorted(ps, xc, side="right") - 1, 0, K - 2)
        f = (xc - ps[i]) / (ps[i + 1] - ps[i])
        rows = np.arange(len(x))
        w[rows, order[i]] = 1 - f
        w[rows, order[i + 1]] += f
        return w

    def _weights_2d(self, x):
        p = self.positions
        K = len(p)
        if K == 1:
            return np.ones((len(x), 1))
        d = x[:, None, :] - p[None]                       # (N, K, 2)
        e = p[None, :, :] - p[:, None, :]                 # (K, K, 2): p_j - p_i
        ee = np.sum(e * e, -1)
        h = 1 - np.einsum("nid,ijd->nij", d, e) / np.where(ee > 0, ee, 1)[None]
        h = np.clip(h, 0, 1)
        h[:, np.arange(K), np.arange(K)] = np.inf         # j != i
        w = h.min(2)
        s = w.sum(1, keepdims=True)
        return np.where(s > 0, w / np.where(s > 0, s, 1), 1.0 / K)
