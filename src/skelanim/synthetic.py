"""Synthetic skeletons and clips, seeded: the benchmark's 67-joint rig and the warm-up's tiny one."""
from __future__ import annotations

import numpy as np

from .clip import Clip
from .math import qnormalize
from .skeleton import Skeleton


def synthetic_skeleton(J=67, seed=0):
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(max(0, j - 4), j)) for j in range(1, J)]
    t = rng.normal(0, 0.1, (J, 3)).astype(np.float32)
    r = qnormalize(rng.normal(size=(J, 4))).astype(np.float32)
    sk, _ = Skeleton.build([f"j{j}" for j in range(J)], parents, t, r)
    return sk


def synthetic_clips(sk, n_clips=2, frames=40, seed=1):
    rng = np.random.default_rng(seed)
    J = sk.num_joints
    out = []
    for k in range(n_clips):
        ph = np.linspace(0, 2 * np.pi, frames)[:, None, None]
        r = sk.rest_rotations[None] + 0.2 * np.sin(ph + rng.uniform(0, 6, (1, J, 4)))
        t = sk.rest_translations[None] + 0.01 * np.cos(ph + rng.uniform(0, 6, (1, J, 3)))
        out.append(Clip(f"c{k}", 30.0, t, qnormalize(r), np.ones((frames, J, 3), np.float32)))
    return out


def tiny_rig(J=3, frames=4):
    """A 3-joint chain and two 4-frame random clips: the smallest rig every kernel runs on (warm-up)."""
    rng = np.random.default_rng(0)
    sk, _ = Skeleton.build([f"j{j}" for j in range(J)], [-1] + list(range(J - 1)),
                           rng.normal(0, 0.1, (J, 3)).astype(np.float32),
                           qnormalize(rng.normal(size=(J, 4))).astype(np.float32))
    clips = []
    for k in range(2):
        r = qnormalize(rng.normal(size=(frames, J, 4))).astype(np.float32)
        t = rng.normal(0, 0.1, (frames, J, 3)).astype(np.float32)
        clips.append(Clip(f"c{k}", 30.0, t, r, np.ones((frames, J, 3), np.float32)))
    return sk, clips
