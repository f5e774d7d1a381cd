"""Frame-rate handling shared by every importer: resampling a clip to a new frame rate (keys every
1/fps and one at the clip's end), and
snapping a frame rate read from a rounded frame time (BVH's ``Frame Time: 0.0083333``) to the rate
it stands for."""
from __future__ import annotations

import math

import numpy as np

from .errors import DataError

__all__ = ["key_times_kind", "resample_clip", "resample_times", "snap_frame_rate", "uniform_on"]

# rates a rounded frame time is snapped to: whole rates and the NTSC family (N * 1000 / 1001)
_NTSC = (24000 / 1001, 30000 / 1001, 60000 / 1001, 120000 / 1001)


def snap_frame_rate(frame_time: float, text: str | None = None, rel_tol: float = 1e-4) -> float:
    """The frame rate (1/s) a frame time stands for.

    ``text`` is the frame time as written in the file. A whole rate (or an NTSC rate, 29.97...) is
    returned when its exact frame time rounds to the written one at the written number of decimals
    (``0.0083333`` -> 120, not 120.00048; ``0.008333`` -> 120, not 120.0048), or, without ``text``,
    when it is within ``rel_tol`` of 1 / frame_time. Otherwise 1 / frame_time unchanged.
    """
    raw = 1.0 / float(frame_time)
    half = None
    if text is not None:
        s = text.strip().lower()
        if "e" not in s and "." in s:
            half = 0.5 * 10.0 ** -len(s.split(".", 1)[1])
    for cand in sorted({float(round(raw))} | set(_NTSC), key=lambda c: abs(c - raw)):
        if cand <= 0:
            continue
        if half is not None:
            ok = abs(1.0 / cand - frame_time) <= half * (1 + 1e-9)
        else:
            ok = abs(cand - raw) <= rel_tol * cand
        if ok and abs(cand - raw) <= 1e-3 * cand:     # never snap further than 0.1 %
            return cand
    return raw


def resample_times(duration: float, fps: float, bytes_per_frame: float = 0.0, keep_end: bool = True) -> np.ndarray:
    """Key times (F,) float64 of a clip of ``duration`` seconds resampled at ``fps``: the grid 0,
    1/fps, 2/fps, ... strictly before ``duration``, and a last key at ``duration`` itself, so the
    resampled clip keeps its length and a loop still closes (its last key is the source's last
    pose). Uniform (every interval 1/fps) when ``duration`` is on the grid (to 1e-6 of a frame);
    otherwise only the last interval is shorter. ``bytes_per_frame``: what the caller will hold per
    resampled frame; a grid whose frames would not fit in memory (:func:`skelanim.memory.check_fits`,
    ``--max-memory``) is refused before anything is allocated (``convert --fps 100000`` once ran for
    minutes towards 500 MB+). ``keep_end=False``: the grid alone (the last key the last grid time at
    or before the end; always uniform), for frame arrays that must be 1/fps apart
    (:func:`skelanim.data.load_dir`)."""
    duration = max(float(duration), 0.0)
    steps = duration * fps
    n = math.floor(steps + 1e-6)                     # whole frames in the clip
    on_grid = steps - n <= 1e-6 or not keep_end
    frames = n + 1 if on_grid else n + 2
    if bytes_per_frame:
        from .memory import check_fits
        check_fits(frames * bytes_per_frame, f"resampling a {duration:.3f} s clip at {fps:g} fps ({frames:,} frames)",
                   "give a lower --fps", option=False)
    t = np.arange(n + 1, dtype=np.float64) / fps
    if on_grid:
        if n and keep_end:
            t[-1] = duration                         # the end itself, not its rounding on the grid
        return t
    return np.append(t, duration)


def uniform_on(times: np.ndarray, fps: float) -> bool:
    """True when ``times`` (from :func:`resample_times`) are every 1/fps (no shorter last interval)."""
    return len(times) < 2 or abs((times[-1] - times[-2]) * fps - 1.0) <= 1e-6


def key_times_kind(times, fps: float) -> str:
    """How a clip's keys are timed: "uniform" (``times`` None: every 1/fps), "fps_then_end" (every
    1/fps and a last key at the end, closer than 1/fps: :func:`resample_times`; float32 key times
    allowed) or "explicit" (the source's own times)."""
    if times is None:
        return "uniform"
    t = np.asarray(times, np.float64)
    if len(t) > 2 and fps > 0:
        grid = np.arange(len(t) - 1) / fps
        if np.all(np.abs(t[:-1] - grid) <= 1e-6 / fps + 2.4e-7 * grid) and 0 < t[-1] - t[-2] < 1 / fps:
            return "fps_then_end"
    return "explicit"


def resample_clip(clip, fps: float, keep_end: bool = True):
    """A dense :class:`~skelanim.clip.Clip` with keys every 1/fps (any ratio, integer or not),
    sampled from ``clip`` (dense, non-uniform or compressed): lerp T/S, slerp R, lerp morph
    weights, exactly the clip's own interpolation. Key k lies at k / fps, and the last key at the
    clip's end (:func:`resample_times`), so the result has the source's duration, its first and last
    poses (a looping clip still loops seamlessly) and its poses at every time both grids share.
    When the duration is not a whole number of frames the last interval is shorter and the clip
    keeps explicit key times (``Clip.times``; ``fps`` stays the nominal rate); otherwise it is
    uniform. ``keep_end=False``: the 1/fps grid alone, always uniform (see :func:`resample_times`).
    ``fps`` equal to the clip's (uniform clip) returns it unchanged."""
    from .clip import Clip
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise DataError(f"frame rate {fps!r} is not a positive number")
    if getattr(clip, "uniform", True) and clip.fps == fps and not hasattr(clip, "data"):
        return clip
    # the sampled float32 T, R, S (40 B per joint and frame), their copies and the Clip's own
    t = resample_times(clip.duration, fps, bytes_per_frame=3 * 40 * clip.num_joints, keep_end=keep_end)
    T, R, S = clip.sample(t, loop=False)
    dense = clip.to_dense()
    w = None
    if getattr(dense, "morph_weights", None) is not None:
        kt = dense.frame_times()
        w = np.stack([np.interp(t, kt, dense.morph_weights[:, k]) for k in range(dense.morph_weights.shape[1])], 1) \
            if dense.morph_weights.shape[1] else np.zeros((len(t), 0), np.float32)
    out = Clip(clip.name, fps, np.array(T), np.array(R), np.array(S), morph_weights=w,
               times=None if uniform_on(t, fps) else t)
    sig = getattr(clip, "__dict__", {}).get("skeleton_signature")
    if sig is not None:
        object.__setattr__(out, "skeleton_signature", sig)
    return out
