"""A compression test clip: the built-in walk resampled with noise (the encoder's search and plan
tests, ``test_compress_search`` and ``test_compress_plan``)."""
import numpy as np

from skelanim.clip import Clip


def wobbly(builtin, F=70, times=False, morphs=False, seed=0):
    """The built-in walk, resampled to F frames with noise (so widths vary by segment), optionally
    at irregular key times with a step, and with morph weight tracks."""
    sk = builtin.skeleton
    base = builtin.clip("walk")
    rng = np.random.default_rng(seed)
    idx = np.linspace(0, base.num_frames - 1, F)
    f0 = np.floor(idx).astype(int)
    f1 = np.minimum(f0 + 1, base.num_frames - 1)
    a = (idx - f0)[:, None, None]
    T = base.translations[f0] * (1 - a) + base.translations[f1] * a + rng.normal(0, 1e-3, (F, sk.num_joints, 3))
    R = base.rotations[f0] * (1 - a) + base.rotations[f1] * a + rng.normal(0, 2e-3, (F, sk.num_joints, 4))
    R /= np.linalg.norm(R, axis=-1, keepdims=True)
    S = np.ones((F, sk.num_joints, 3))
    S[:, 3] += 0.05 * np.sin(np.arange(F) / 5)[:, None]          # one animated scale track
    t = None
    if times:
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.05, F - 1))])
        t[31] = t[30]                                               # a step
        t[32:] = np.maximum.accumulate(t[32:])
    W = rng.random((F, 2)).astype(np.float32) if morphs else None
    return Clip("wobbly", 30.0, T.astype(np.float32), R.astype(np.float32), S.astype(np.float32), times=t,
                morph_weights=W)
