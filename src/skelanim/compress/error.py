"""ACL's error metric: virtual vertices at a shell distance along each bone's local X, Y and Z axes,
taken to object space through the raw and the decompressed poses; distances in centimetres."""
from __future__ import annotations

import numpy as np

from ..runtime import pose_to_world


def object_space_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Per frame and joint, the largest virtual-vertex distance (cm): array (F, J)."""
    wr = pose_to_world(skeleton, raw_pose).astype(np.float64) if raw_world is None else raw_world
    wl = pose_to_world(skeleton, lossy_pose).astype(np.float64)
    d = shell_cm / unit_cm
    err = np.zeros(wr.shape[:2])
    for axis in range(3):       # over the three virtual vertices, not frames or joints
        v = np.zeros(4); v[axis] = d; v[3] = 1
        pr = wr @ v
        pl = wl @ v
        err = np.maximum(err, np.linalg.norm(pr[..., :3] - pl[..., :3], axis=-1))
    return err * unit_cm


def measure_error(skeleton, raw_clip, lossy_clip, unit_cm=1.0, shell_cm=3.0, raw_world=None):
    """Stats over every raw frame: max, mean, p99 (cm), share under 0.01 cm, and the per-frame max.

    ``raw_world`` (F, J, 4, 4) float64 skips recomputing the raw poses (the encoder's search)."""
    t = raw_clip.frame_times()
    raw_pose = None if raw_world is not None else raw_clip.sample(t, loop=False)
    e = object_space_error(skeleton, raw_pose, lossy_clip.sample(t, loop=False), unit_cm, shell_cm, raw_world)
    return {"max_cm": float(e.max()), "mean_cm": float(e.mean()), "p99_cm": float(np.percentile(e, 99)),
            "under_0.01cm": float((e < 0.01).mean()), "per_frame": e.max(1)}
