"""glTF animation samplers evaluated as the spec defines them, and the key rows a clip keeps.

A glTF clip's channels each have their own key times. :func:`clip_rows` gives the clip one key
row per distinct key time of any channel (the union), evaluates every channel exactly there and
doubles a row where some channel jumps (STEP keys, or two keys at one time): skelanim's clip keys
are lerped / slerped, so LINEAR (lerp, and slerp for rotations: a slerp arc sampled at an inner
point and re-slerped is the same arc) and STEP channels are reproduced exactly at every time.
CUBICSPLINE channels (Hermite with tangents scaled by the key interval, glTF 2.0 Appendix C;
rotations normalized) are evaluated here; the rows that follow them within the tolerance are
placed by :mod:`.gltf_curves`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..math import slerp

__all__ = ["Channel", "evaluate", "clip_rows", "snap_times"]

@dataclass
class Channel:
    """One sampler bound to one target: key ``times`` (n,), key ``values`` (n, C) (float64).

    ``in_tangents`` / ``out_tangents`` (n, C) for CUBICSPLINE. ``rotation``: values are
    quaternions (slerp, normalized). ``target`` is the importer's.
    """
    times: np.ndarray
    values: np.ndarray
    interpolation: str
    rotation: bool = False
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None
    target: object = None


def _lerp(a, b, s, rotation):
    if rotation:
        return slerp(a, b, s)
    return a + (b - a) * s


def evaluate(ch: Channel, u, left: bool = False) -> np.ndarray:
    """Channel value at times ``u`` (N,) -> (N, C); held constant before the first and after the last key.

    ``left=True`` gives the limit from the left (the value just before a step at ``u``), else the
    value at ``u`` (right-continuous: at a STEP key or two keys at one time, the later key wins).
    """
    u = np.asarray(u, np.float64)
    tk, v = ch.times, ch.values
    n = len(tk)
    if n == 1 or not len(u):
        return np.repeat(v[:1], len(u), 0)
    i = np.searchsorted(tk, u, side="left" if left else "right") - 1
    before, after = i < 0, i >= n - 1
    k = np.clip(i, 0, n - 2)
    t0, t1 = tk[k], tk[k + 1]
    dt = t1 - t0
    s = np.clip(np.where(dt > 0, (u - t0) / np.where(dt > 0, dt, 1.0), 1.0), 0.0, 1.0)[:, None]
    v0, v1 = v[k], v[k + 1]
    if ch.interpolation == "STEP":
        out = v0.copy()
        if not left:
            out = np.where(s >= 1.0, v1, out)
    elif ch.interpolation == "CUBICSPLINE":
        d = dt[:, None]
        s2, s3 = s * s, s * s * s
        out = ((2 * s3 - 3 * s2 + 1) * v0 + (s3 - 2 * s2 + s) * d * ch.out_tangents[k]
               + (-2 * s3 + 3 * s2) * v1 + (s3 - s2) * d * ch.in_tangents[k + 1])
        out = np.where(s <= 0.0, v0, np.where(s >= 1.0, v1, out))
    else:
        out = np.where(s <= 0.0, v0, np.where(s >= 1.0, v1, _lerp(v0, v1, s, ch.rotation)))
    out = np.where(before[:, None], v[0], out)
    out = np.where(after[:, None], v[-1], out)
    if ch.rotation and ch.interpolation == "CUBICSPLINE":
        # normalized after the spline (Appendix C), the held first / last keys too: a float32 key
        # a few ulps off unit length must not read as a step at the curve's ends
        out = out / np.linalg.norm(out, axis=-1, keepdims=True)
    return out


def snap_times(channels, tol=None):
    """Merge key times of all channels closer than ``tol`` (default ~2 float32 ulps) onto one value.

    Channels exported from one timeline carry the same times as float32 values that may differ in
    the last bits; merged, they make one key row instead of two rows 1e-7 s apart. Modifies the
    channels' ``times`` in place; returns the sorted distinct key times.
    """
    allt = np.sort(np.concatenate([c.times for c in channels]))
    allt = allt[np.concatenate([[True], allt[1:] != allt[:-1]])]    # np.unique, without importing numpy.ma (40 ms)
    if tol is None:
        tol = 1e-6 + 2.5e-7 * np.abs(allt[1:])
    new = np.concatenate([[True], np.diff(allt) > tol])
    rep = allt[new]
    group = np.cumsum(new) - 1
    for c in channels:
        c.times = rep[group[np.searchsorted(allt, c.times)]]
    return rep


def clip_rows(channels):
    """Key rows of one clip: (times (F,), [values (F, C) per channel]), each channel evaluated exactly
    at every key time of any channel.

    ``times`` are source times (not shifted); a row appears twice where a channel jumps there.
    LINEAR and STEP channels are exact between these rows; CUBICSPLINE ones get more rows from
    :func:`.gltf_curves.curve_rows`.
    """
    rows = snap_times(channels)
    R = len(rows)
    rights, lefts = [], []
    jump = np.zeros(R, bool)
    for ch in channels:
        if len(ch.times) == R and np.array_equal(ch.times, rows):
            right = ch.values                       # keys on every row: the values themselves
            left = right if ch.interpolation != "STEP" else np.concatenate([right[:1], right[:-1]])
        else:
            right, left = evaluate(ch, rows), evaluate(ch, rows, left=True)
        if left is not right:
            jump |= (left != right).any(-1)
        rights.append(right)
        lefts.append(left)
    if not jump.any():
        return rows, [np.asarray(r, np.float64) for r in rights]
    count = 1 + jump
    times = np.repeat(rows, count)
    first = np.cumsum(count) - count
    out = []
    for right, left in zip(rights, lefts):
        v = np.empty((len(times), right.shape[1]), np.float64)
        v[first] = np.where(jump[:, None], left, right)
        v[first[jump] + 1] = right[jump]
        out.append(v)
    return times, out


def uniform_rate(times, t0=0.0):
    """The frame rate when ``times`` (F,) lie on a uniform grid from times[0] (to float32 precision), else None.

    ``t0`` is the source time of ``times[0]`` (float32 keys at t0 + k/fps carry rounding of both).

    Rates within 0.1 % of a whole number are snapped to it (24.0 for keys stored as float32 k/24).
    """
    F = len(times)
    if F < 2:
        return None
    span = times[-1] - times[0]
    if span <= 0:
        return None
    raw = (F - 1) / span
    for rate in (float(round(raw)), raw):
        if rate <= 0 or abs(rate - raw) > 1e-3 * raw:
            continue
        grid = times[0] + np.arange(F) / rate
        slack = 2.0 * (np.spacing(np.float32(abs(t0) + np.abs(grid))).astype(np.float64)
                       + float(np.spacing(np.float32(abs(t0))))) + 1e-9
        if (np.abs(times - grid) <= slack).all():
            return float(rate)
    return None
