"""Dropped keyframes: the frames a clip keeps (Xiao et al. 2006, a bone-angle threshold) and the
clip rebuilt from them. Part of the encoder (``codec``); the scan itself is the Numba kernel in
``_xiao``."""
from __future__ import annotations

import numpy as np

from ..math import slerp
from ..runtime import Pose
from ..runtime.local_to_world import pose_to_world_f64


def _bone_vectors(skeleton, pose, world=None):
    """(F, bones, 3) float64: each joint's world position minus its parent's, of ``pose`` or read
    from its world matrices ``world`` (F, J, 4, 4) when given (the same numbers)."""
    w = (pose_to_world_f64(skeleton, pose) if world is None else world)[..., :3, 3].astype(np.float64)
    p = skeleton.parents
    has = p >= 0
    return w[:, has] - w[:, p[has]]


def xiao_keys(skeleton, clip, threshold_deg, cache=None):
    """Kept frame indices (Xiao et al. 2006, as the design describes it).

    From the reference frame r, the candidate c moves forward while every frame between them,
    interpolated from r and c, keeps every bone within ``threshold_deg`` of its real direction
    (θᵢ = acos(Bᵢ·B'ᵢ / |Bᵢ||B'ᵢ|)). When a bone misses, the frame before the candidate is kept and
    becomes the reference. The last frame is always kept; 0 keeps every frame.

    With explicit key times the in-between frames are interpolated at their times, and both keys of
    every step (two keys at one time) are kept: the jump stays exact.

    One Numba kernel (``_xiao``); :func:`xiao_keys_reference` is the same scan in NumPy. ``cache``: a
    dict kept across calls on the same skeleton and clip (the thresholds of one search), which holds
    the clip's real bone vectors after the first; a ``"world"`` entry there (the clip's own frames'
    ``pose_to_world_f64``, as the encoder's analysis has them) spares computing them.
    """
    F = clip.num_frames
    if threshold_deg <= 0 or F <= 2:
        return np.arange(F)
    if skeleton.compensates_scale:
        return xiao_keys_reference(skeleton, clip, threshold_deg)
    from ._xiao import xiao_scan
    kt = np.ascontiguousarray(clip.frame_times(), np.float64)
    forced = np.zeros(F, np.bool_)
    same = kt[1:] == kt[:-1]
    forced[1:] |= same
    forced[:-1] |= same
    T, R, S = (np.ascontiguousarray(x, np.float32) for x in (clip.translations, clip.rotations, clip.scales))
    cache = {} if cache is None else cache
    if "real" not in cache:
        cache["real"] = np.ascontiguousarray(_bone_vectors(skeleton, Pose(T, R, S), cache.get("world")))
        cache["rn"] = np.ascontiguousarray(np.linalg.norm(cache["real"], axis=-1))
    real, rn = cache["real"], cache["rn"]
    return xiao_scan(T, R, S, np.asarray(skeleton.parents, np.int64), real, rn, kt, forced,
                     float(np.cos(np.radians(threshold_deg))))


def xiao_keys_reference(skeleton, clip, threshold_deg):
    """:func:`xiao_keys` in NumPy, one candidate interval at a time (the tests' reference): the
    same selection, the same kept frames."""
    F = clip.num_frames
    if threshold_deg <= 0 or F <= 2:
        return np.arange(F)
    kt = clip.frame_times()
    forced = np.zeros(F, bool)
    same = kt[1:] == kt[:-1]
    forced[1:] |= same
    forced[:-1] |= same
    T, R, S = clip.translations, clip.rotations, clip.scales
    real = _bone_vectors(skeleton, Pose(T, R, S))
    rn = np.linalg.norm(real, axis=-1)
    cos_thr = np.cos(np.radians(threshold_deg))

    def ok(r, c):
        k = np.arange(r + 1, c)
        a = ((kt[k] - kt[r]) / (kt[c] - kt[r])).astype(np.float32)[:, None, None]
        shape = (len(k),) + R.shape[1:]
        pose = Pose(T[r] + (T[c] - T[r]) * a, slerp(np.broadcast_to(R[r], shape), np.broadcast_to(R[c], shape), a),
                    S[r] + (S[c] - S[r]) * a)
        b = _bone_vectors(skeleton, pose)
        bn = np.linalg.norm(b, axis=-1)
        valid = (bn > 1e-9) & (rn[k] > 1e-9)
        cos = np.sum(b * real[k], -1) / np.where(valid, bn * rn[k], 1)
        return bool(np.all(np.where(valid, cos, 1.0) >= cos_thr))

    keys = [0]
    r, c = 0, 2
    while c < F:
        if forced[c - 1]:               # a step's key would be dropped: keep it
            r = c - 1
            keys.append(r)
            c = r + 2
        elif ok(r, c):
            c += 1
        else:
            r = c - 1
            keys.append(r)
            c = r + 2
    if keys[-1] != F - 1:
        keys.append(F - 1)
    return np.asarray(keys)


def keyed_clip(clip, keys):
    """The dense clip rebuilt from a subset of its frames (lerp T/S, slerp R between kept keys, at
    the frames' times; a clip's key times and morph weights are kept as they are)."""
    from ..clip import Clip
    from ..runtime.sampling import sample_frames
    keys = np.asarray(keys)
    f = np.arange(clip.num_frames)
    kt = clip.frame_times()
    i0 = np.clip(np.searchsorted(keys, f, side="right") - 1, 0, max(len(keys) - 2, 0))
    i1 = np.minimum(i0 + 1, len(keys) - 1)
    t0, t1 = kt[keys[i0]], kt[keys[i1]]
    span = np.where(t1 > t0, t1 - t0, 1)
    a = np.where(t1 > t0, np.clip((kt - t0) / span, 0, 1), (f >= keys[i1]).astype(float)).astype(np.float32)
    T, R, S = (np.ascontiguousarray(x[keys]) for x in (clip.translations, clip.rotations, clip.scales))
    p = sample_frames(T, R, S, i0, i1, a)
    return Clip(clip.name, clip.fps, *p, times=clip.times, morph_weights=clip.morph_weights)
