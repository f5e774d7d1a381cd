"""ACL's error metric: virtual vertices at a shell distance along each bone's local X, Y and Z axes,
taken to object space through the raw and the decompressed poses; distances in centimetres."""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..runtime import pose_to_world


@nb.njit(cache=True, nogil=True, boundscheck=False)
def _shell_error(wr, wl, d, out):
    """out[f, j] = max over the axes a of |(Wr − Wl)[:3, a]·d + (Wr − Wl)[:3, 3]| (float64)."""
    F, J = out.shape
    for f in range(F):
        for j in range(J):
            worst = 0.0
            for a in range(3):
                s = 0.0
                for r in range(3):
                    x = (wr[f, j, r, a] - wl[f, j, r, a]) * d + (wr[f, j, r, 3] - wl[f, j, r, 3])
                    s += x * x
                worst = max(worst, s)
            out[f, j] = math.sqrt(worst)


def object_space_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint, the largest virtual-vertex distance (cm): array (F, J)."""
    wr = pose_to_world(skeleton, raw_pose).astype(np.float64) if raw_world is None else raw_world
    wl = pose_to_world(skeleton, lossy_pose)
    # the vertex d·e_a goes to M[:3, a]·d + M[:3, 3]
    out = np.empty(wr.shape[:2])
    _shell_error(np.ascontiguousarray(wr, np.float64), np.ascontiguousarray(wl), float(shell_cm / unit_cm), out)
    return out * unit_cm


def measure_error(skeleton, raw_clip, lossy_clip, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Stats over every raw frame: max, mean, p99 (cm), share under 0.01 cm, and the per-frame max.

    ``raw_world`` (F, J, 4, 4) float64 skips recomputing the raw poses (the encoder's search)."""
    t = raw_clip.frame_times()
    raw_pose = None if raw_world is not None else raw_clip.sample(t, loop=False)
    e = object_space_error(skeleton, raw_pose, lossy_clip.sample(t, loop=False), unit_cm, shell_cm, raw_world)
    return {"max_cm": float(e.max()), "mean_cm": float(e.mean()), "p99_cm": float(np.percentile(e, 99)),
            "under_0.01cm": float((e < 0.01).mean()), "per_frame": e.max(1)}
