"""Sampling: lerp translation and scale, slerp rotation between neighbouring frames."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import DataError
from ..math import slerp
from . import _kernels


class Pose(NamedTuple):
    """Local joint transforms of N characters: T (N,J,3), R (N,J,4), S (N,J,3)."""
    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray

    @property
    def shape(self):
        return self.translations.shape[:2]

    def take(self, idx) -> "Pose":
        """The characters ``idx`` (an index, slice or mask over N) of this pose."""
        return Pose(self.translations[idx], self.rotations[idx], self.scales[idx])


def sample_frames(T, R, S, f0, f1, alpha, out=None, backend="auto") -> Pose:
    """Interpolate frame rows f0 -> f1 of frame arrays (F, J, ...) by alpha; f0, f1, alpha of any
    one shape (...) give a pose of T (..., J, 3), R (..., J, 4), S (..., J, 3)."""
    f0 = np.asarray(f0)
    if f0.ndim != 1:
        lead = f0.shape
        if np.shape(f1) != lead or np.shape(alpha) != lead:
            raise DataError(f"sample_frames: f0, f1 and alpha must share one shape, got {lead}, {np.shape(f1)}, {np.shape(alpha)}")
        p = sample_frames(T, R, S, f0.reshape(-1), np.asarray(f1).reshape(-1), np.asarray(alpha).reshape(-1), None, backend)
        p = Pose(*(x.reshape(lead + x.shape[1:]) for x in p))
        if out is not None:
            for dst, src in zip(out, p):
                dst[...] = src
            return out
        return p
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


def sample_blend_world(skeleton, bank, coords_a, coords_b, factor, out_pose=None, out_world=None):
    """One frame of a two-layer crowd: sample clip A and clip B (frame coords (f0, f1, alpha) of N
    characters from ``ClipBank.frame_coords``), blend by ``factor`` (scalar or (N,)), and compose
    world matrices. Returns (Pose (N, J), world (N, J, 4, 4) float32), written into ``out_pose`` /
    ``out_world`` when given. On the compiled path one fused kernel does all of it a character at a
    time (the two sampled poses never leave L1); skeletons with other inheritance modes, and the
    NumPy path, run sample_frames, blend2 and pose_to_world."""
    from .blending import blend2
    from .local_to_world import pose_to_world
    N, J = len(coords_a[0]), bank.translations.shape[1]
    if out_pose is None:
        out_pose = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                        np.empty((N, J, 3), np.float32))
    if out_world is None:
        out_world = np.empty((N, J, 4, 4), np.float32)
    f = np.ascontiguousarray(np.broadcast_to(np.asarray(factor, np.float32), (N,)))
    if not np.isfinite(f).all():
        raise DataError("blend factor is NaN or inf")
    arrs = (bank.translations, bank.rotations, bank.scales)
    if _kernels.available() and not skeleton.compensates_scale:
        ca = _coords(coords_a)
        cb = _coords(coords_b)
        _kernels.frame(*arrs, *ca, *cb, f, skeleton.parents, *out_pose, out_world)
        return out_pose, out_world
    a = sample_frames(*arrs, *coords_a, out=_scratch(bank, N, 0))
    b = sample_frames(*arrs, *coords_b, out=_scratch(bank, N, 1))
    pose = blend2(a, b, f, out=out_pose)
    return pose, pose_to_world(skeleton, pose, out=out_world)


def _coords(c):
    f0, f1, a = c
    return (np.ascontiguousarray(f0, np.int64), np.ascontiguousarray(f1, np.int64),
            np.ascontiguousarray(a, np.float32))


def _scratch(bank, N, k):
    """Per-bank reusable buffers for the two sampled layers (no allocation per frame)."""
    cache = bank.__dict__.setdefault("_scratch", {})
    key = (N, k)
    if key not in cache:
        J = bank.translations.shape[1]
        cache[key] = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                          np.empty((N, J, 3), np.float32))
    return cache[key]
