"""Sampling: lerp translation and scale, slerp rotation between neighbouring frames."""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import slerp
from . import _kernels
from .pose import Pose


def sample_frames(T, R, S, f0, f1, alpha, out=None, backend="auto", check=True) -> Pose:
    """Interpolate frame rows f0 -> f1 of frame arrays (F, J, ...) by alpha; f0, f1, alpha of any
    one shape (...) give a pose of T (..., J, 3), R (..., J, 4), S (..., J, 3). Rows out of [0, F)
    are a DataError (``check=False``: a caller whose rows come from its own key search)."""
    f0 = np.asarray(f0)
    if f0.ndim != 1:
        lead = f0.shape
        if np.shape(f1) != lead or np.shape(alpha) != lead:
            raise DataError(f"sample_frames: f0, f1 and alpha must share one shape, got {lead}, {np.shape(f1)}, {np.shape(alpha)}")
        p = sample_frames(T, R, S, f0.reshape(-1), np.asarray(f1).reshape(-1), np.asarray(alpha).reshape(-1), None,
                          backend, check)
        p = Pose(*(x.reshape(lead + x.shape[1:]) for x in p))
        if out is not None:
            for dst, src in zip(out, p):
                dst[...] = src
            return out
        return p
    f1 = np.asarray(f1)
    F = len(T)
    if f0.shape != f1.shape:
        raise DataError(f"sample_frames: f0 and f1 must share one shape, got {f0.shape} and {f1.shape}")
    if check and f0.size and (min(f0.min(), f1.min()) < 0 or max(f0.max(), f1.max()) >= F):
        # (the kernel reads past the frames, the NumPy path wraps negative rows)
        bad = f0.max() if f0.max() >= F else f1.max() if f1.max() >= F else min(f0.min(), f1.min())
        raise DataError(f"sample_frames: frame {int(bad)} out of range [0, {F})")
    if backend != "numpy" and _kernels.available():
        N, J = len(f0), T.shape[1]
        if out is None:
            out = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                       np.empty((N, J, 3), np.float32))
        _kernels.sample(T, R, S, np.asarray(f0, np.int64), np.asarray(f1, np.int64),
                        np.asarray(alpha, np.float32), *out)
        return out
    a = np.asarray(alpha, np.float32)[:, None, None]
    t = T[f0] + (T[f1] - T[f0]) * a
    s = S[f0] + (S[f1] - S[f0]) * a
    r = slerp(R[f0], R[f1], a)
    if out is not None:
        out.translations[...] = t
        out.rotations[...] = r
        out.scales[...] = s
        return out
    return Pose(t, r, s)
