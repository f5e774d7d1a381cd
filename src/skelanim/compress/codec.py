"""Encoders: Xiao et al.'s dropped keyframes, constant-track removal, range-reduced quantization,
and the error-budget search over them."""
from __future__ import annotations

import numpy as np

from ..asset import Asset
from ..errors import CompressionError
from ..math import slerp, hemisphere_align
from ..runtime import pose_to_world, Pose
from .clip import CompressedClip, pack_bits, TRACKS
from .error import measure_error
from .settings import CompressionSettings


def _bone_vectors(skeleton, pose):
    w = pose_to_world(skeleton, pose)[..., :3, 3].astype(np.float64)
    p = skeleton.parents
    has = p >= 0
    return w[:, has] - w[:, p[has]]


def xiao_keys(skeleton, clip, threshold_deg):
    """Kept frame indices (Xiao et al. 2006, as the design describes it).

    From the reference frame r, the candidate c moves forward while every frame between them,
    interpolated from r and c, keeps every bone within ``threshold_deg`` of its real direction
    (θᵢ = acos(Bᵢ·B'ᵢ / |Bᵢ||B'ᵢ|)). When a bone misses, the previous candidate is kept and becomes
    the reference. The last frame is always kept; 0 keeps every frame.
    """
    F = clip.num_frames
    if threshold_deg <= 0 or F <= 2:
        return np.arange(F)
    T, R, S = clip.translations, clip.rotations, clip.scales
    real = _bone_vectors(skeleton, Pose(T, R, S))
    rn = np.linalg.norm(real, axis=-1)
    cos_thr = np.cos(np.radians(threshold_deg))

    def ok(r, c):
        k = np.arange(r + 1, c)
        a = ((k - r) / (c - r)).astype(np.float32)[:, None, None]
        pose = Pose(T[r] + (T[c] - T[r]) * a, slerp(np.broadcast_to(R[r], (len(k),) + R.shape[1:]),
                                                     np.broadcast_to(R[c], (len(k),) + R.shape[1:]), a),
                    S[r] + (S[c] - S[r]) * a)
        b = _bone_vectors(skeleton, pose)
        bn = np.linalg.norm(b, axis=-1)
        valid = (bn > 1e-9) & (rn[k] > 1e-9)
        cos = np.sum(b * real[k], -1) / np.where(valid, bn * rn[k], 1)
        return bool(np.all(np.where(valid, cos, 1.0) >= cos_thr))

    keys = [0]
    r, c = 0, 2
    while c < F:
        if ok(r, c):
            c += 1
        else:
            r = c - 1
            keys.append(r)
            c = r + 2
    if keys[-1] != F - 1:
        keys.append(F - 1)
    return np.asarray(keys)


def encode(clip, keys, bits, constant_eps, packing="smallest_three"):
    """Quaternion packing: "drop_w" (the design: keep x, y, z with w >= 0, rebuild w) or
    "smallest_three" (keep the three smallest components and the index of the largest)."""
    T, R, S = clip.translations, clip.rotations, clip.scales
    tracks = {}
    if packing == "drop_w":
        R = np.where(R[..., 3:4] < 0, -R, R)                 # w >= 0: the dropped component is +sqrt(...)
        r3 = R[..., :3]
    elif packing == "smallest_three":
        big = np.argmax(np.abs(R), -1)                       # (F, J)
        sgn = np.sign(np.take_along_axis(R, big[..., None], -1))
        Rp = R * np.where(sgn == 0, 1, sgn)
        keep = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[big]   # (F, J, 3)
        r3 = np.take_along_axis(Rp, keep, -1)
        # the index only matters for animated rotation tracks; constant ones keep frame 0's
        tracks["r_largest_full"] = big
    else:
        raise CompressionError(f"unknown quaternion packing {packing!r}")
    data = {"t": T, "r": r3, "s": S}
    scale = np.float64((1 << bits) - 1)
    for tr, C in TRACKS:
        v = data[tr].astype(np.float64)
        const = np.all(np.abs(v - v[:1]) <= constant_eps, axis=(0, 2))      # (J,)
        tracks[f"{tr}_const_mask"] = const.astype(np.uint8)
        tracks[f"{tr}_const"] = v[0, const].astype(np.float32)
        if tr == "r" and "r_largest_full" in tracks:
            big = tracks.pop("r_largest_full")
            # a track whose largest component changes index is animated even if the values are close
            const &= np.all(big == big[:1], axis=0)
            tracks["r_const_mask"] = const.astype(np.uint8)
            tracks["r_const"] = v[0, const].astype(np.float32)
            tracks["r_const_largest"] = big[0, const].astype(np.uint8)
            tracks["r_largest"] = pack_bits(big[keys][:, ~const], 2)
        anim = v[keys][:, ~const]                                           # (K, Ja, C)
        if anim.size:
            lo = anim.min(0)
            ext = anim.max(0) - lo
            q = np.round((anim - lo) / np.where(ext > 0, ext, 1) * scale).astype(np.uint32)
            tracks[f"{tr}_min"] = lo.astype(np.float32)
            tracks[f"{tr}_ext"] = ext.astype(np.float32)
            tracks[f"{tr}_packed"] = pack_bits(q, bits)
        else:
            tracks[f"{tr}_min"] = np.zeros((0, C), np.float32)
            tracks[f"{tr}_ext"] = np.zeros((0, C), np.float32)
            tracks[f"{tr}_packed"] = np.zeros(0, np.uint8)
    return tracks


def compress_clip(skeleton, clip, settings: CompressionSettings = CompressionSettings()):
    """Returns (CompressedClip, report dict)."""
    clip = clip.to_dense()
    if settings.max_error_cm is None:
        cands = [(settings.threshold_deg, settings.bits)]
    else:
        cands = [(t, b) for t in (2.0, 1.0, 0.5, 0.25, 0.1, 0.05, 0.02, 0.0) for b in range(10, 17)]
    best = None
    key_cache = {}
    for thr, bits in cands:
        if thr not in key_cache:
            key_cache[thr] = xiao_keys(skeleton, clip, thr)
        keys = key_cache[thr]
        cc = CompressedClip(clip.name, clip.fps, clip.num_frames, keys,
                            encode(clip, keys, bits, settings.constant_eps, settings.quat_packing), bits,
                            {"threshold_deg": thr, "packing": settings.quat_packing})
        size = cc.nbytes()
        if best is not None and size >= best[1]:
            continue
        err = measure_error(skeleton, clip, cc, settings.unit_cm, settings.shell_cm)
        if settings.max_error_cm is None or err["max_cm"] <= settings.max_error_cm:
            best = (cc, size, err, thr, bits)
    if best is None:
        raise CompressionError(f"clip {clip.name!r}: no setting meets the {settings.max_error_cm} cm budget")
    cc, size, err, thr, bits = best
    raw = 40 * clip.num_joints * clip.num_frames
    report = {"clip": clip.name, "frames": clip.num_frames, "keys_kept": int(len(cc.keys)), "joints": clip.num_joints,
              "threshold_deg": thr, "bits": bits, "packing": settings.quat_packing, "bytes": size, "raw_bytes": raw, "ratio": raw / size,
              **{k: v for k, v in err.items() if k != "per_frame"}, "per_frame_error": err["per_frame"]}
    return cc, report


def compress_asset(asset: Asset, settings: CompressionSettings):
    clips, reports = [], []
    for c in asset.clips:
        cc, rep = compress_clip(asset.skeleton, c, settings)
        clips.append(cc)
        reports.append(rep)
    return Asset(asset.skeleton, clips, asset.meshes, asset.skins, asset.source, dict(asset.meta)), reports
