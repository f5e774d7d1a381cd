"""ACL's error metric: virtual vertices at a shell distance along each bone's local X, Y and Z axes,
taken to object space through the raw and the decompressed poses; distances in centimetres."""
from __future__ import annotations

import numpy as np

from ..runtime import pose_to_world


def object_space_error(skeleton, raw_pose, lossy_pose, unit_cm=1.0, shell_cm=3.0):
    """Per frame and joint, the largest virtual-vertex distance (cm): array (F, J)."""
    wr = pose_to_world(skeleton, raw_pose).astype(np.float64)
    wl = pose_to_world(skeleton, lossy_pose).astype(np.float64)
    d = shell_cm / unit_cm
    err = np.zeros(wr.shape[:2])
    for axis in range(3):       # over the three virtual vertices, not frames or joints
        v = np.zeros(4); v[axis] = d; v[3] = 1
        pr = wr @ v
        pl = wl @ v
        err = np.maximum(err, np.linalg.norm(pr[..., :3] - pl[..., :3], axis=-1))
    return err * unit_cm


def measure_error(skeleton, raw_clip, lossy_clip, unit_cm=1.0, shell_cm=3.0):
    """Stats over every raw frame: max, mean, p99 (cm), share under 0.01 cm, and the per-frame max."""
    t = raw_clip.frame_times()
    e = object_space_error(skeleton, raw_clip.sample(t, loop=False), lossy_clip.sample(t, loop=False), unit_cm, shell_cm)
    return {"max_cm": float(e.max()), "mean_cm": float(e.mean()), "p99_cm": float(np.percentile(e, 99)),
            "under_0.01cm": float((e < 0.01).mean()), "per_frame": e.max(1)}
