"""Shape and dtype checks for the public runtime functions (run in the Python wrappers, so the
compiled kernels never read out of bounds)."""
from __future__ import annotations

import numpy as np

from ..errors import DataError


def array(name, a, shape, kinds="fiu"):
    """``a`` as an array whose shape matches ``shape``: ints fix a size, None accepts any, a string
    names a size that must agree across calls (returned in the dict). ``kinds``: allowed dtype kinds."""
    a = np.asarray(a)
    if a.dtype.kind not in kinds:
        raise DataError(f"{name}: expected {'an integer' if kinds == 'iu' else 'a numeric'} array, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(isinstance(s, int) and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"{name}: shape {a.shape}, expected {want}")
    return a


def sizes(**named):
    """Check that named sizes agree: ``sizes(V=[("positions", 10), ("weights", 9)])``."""
    for sym, pairs in named.items():
        vals = {n for _, n in pairs}
        if len(vals) > 1:
            what = ", ".join(f"{nm} {n}" for nm, n in pairs)
            raise DataError(f"sizes disagree ({sym}): {what}")


def pose(name, p, num_joints=None):
    """A Pose of (N, J, 3), (N, J, 4), (N, J, 3) arrays with one N and J (= ``num_joints`` if given)."""
    t = array(f"{name} translations", p[0], (None, None, 3), "f")
    r = array(f"{name} rotations", p[1], (None, None, 4), "f")
    s = array(f"{name} scales", p[2], (None, None, 3), "f")
    if not (t.shape[:2] == r.shape[:2] == s.shape[:2]):
        raise DataError(f"{name}: translations {t.shape}, rotations {r.shape}, scales {s.shape} disagree in (N, J)")
    if num_joints is not None and t.shape[1] != num_joints:
        raise DataError(f"{name}: {t.shape[1]} joints, the skeleton has {num_joints}")
    return t.shape[:2]


def matrices(name, m, num_joints=None):
    m = array(name, m, (None, None, 4, 4), "f")
    if num_joints is not None and m.shape[1] != num_joints:
        raise DataError(f"{name}: {m.shape[1]} joints, the skeleton has {num_joints}")
    return m


def skin_inputs(mats, positions, joints, weights, normals=None):
    """Checks of ``skin_lbs`` / ``skin_dqs`` inputs: mats (N, J, 4, 4), positions (V, 3), joints
    (V, K) integers in [0, J), weights (V, K), normals (V, 3)."""
    mats = matrices("skinning matrices", mats)
    positions = array("positions", positions, (None, 3), "f")
    joints = array("joints", joints, (None, None), "iu")
    weights = array("weights", weights, (None, None), "f")
    pairs = [("positions", len(positions)), ("joints", len(joints)), ("weights", len(weights))]
    if normals is not None:
        normals = array("normals", normals, (None, 3), "f")
        pairs.append(("normals", len(normals)))
    sizes(V=pairs)
    if joints.shape[1] != weights.shape[1]:
        raise DataError(f"joints {joints.shape} and weights {weights.shape} have different influence counts")
    J = mats.shape[1]
    if joints.size and (int(joints.max()) >= J or int(joints.min()) < 0):
        bad = int(joints.max()) if int(joints.max()) >= J else int(joints.min())
        raise DataError(f"skin joint index {bad} out of range for {J} joints")
    return mats, positions, joints, weights, normals
