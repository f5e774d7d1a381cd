"""Key rows of a glTF clip with CUBICSPLINE channels: the spec's curves (glTF 2.0 Appendix C,
:func:`.gltf_sampling.evaluate`) followed within a tolerance of the skeleton's length scale by the
lerp / slerp the runtime does between keys, with the FBX importer's greedy key placement
(:mod:`.key_placement`): the same rule and the same default, :data:`CURVE_TOLERANCE` = 1e-4.

The deviation is measured on the whole skeleton's world matrices (every channel evaluated,
composed down the hierarchy in float64): joint positions in units of the length scale, how far a
point at a tenth of the length scale along each joint axis moves, and morph weights (× the largest
delta of the target in units of the length scale, when that is over 1: a target that moves vertices
by more than the skeleton's size gets its weight followed more closely).
"""
from __future__ import annotations

import numpy as np

from ..math import trs_to_mat
from .gltf_sampling import evaluate
from .key_placement import MIN_SPAN, SAFETY, length_scale, place_keys, refine

__all__ = ["CURVE_TOLERANCE", "AXIS_REACH", "ClipEvaluator", "curve_rows"]

CURVE_TOLERANCE = 1e-4     # of the length scale, as FBX's (skelanim.offline.fbx.TOLERANCE)
AXIS_REACH = 0.1           # joint axes are measured at this fraction of the length scale


class ClipEvaluator:
    """One clip's channels as a :mod:`.key_placement` evaluator: local rows (T, R, S, W) of every
    joint and morph weight column at any time, world matrices, and the deviation between two
    evaluations in units of the length scale.

    ``channels``: the clip's :class:`~.gltf_sampling.Channel` (targets ("translation" | "rotation" |
    "scale", joint) or ("weights", node)); ``node_cols``: {node: [(first column, count)]};
    ``defaults`` (M,) the morph weights of columns no channel drives; ``size`` the length scale;
    ``weight_scale`` (M,) what a weight error of 1 counts as (see the module docstring)."""

    def __init__(self, skeleton, channels, node_cols, defaults, size, weight_scale):
        self.sk, self.channels, self.node_cols = skeleton, channels, node_cols
        self.rest = tuple(np.asarray(x, np.float64) for x in
                          (skeleton.rest_translations, skeleton.rest_rotations, skeleton.rest_scales))
        self.defaults = np.asarray(defaults, np.float64)
        self.size = float(size)
        self.wscale = np.asarray(weight_scale, np.float64)

    def rows(self, values, n):
        """(T, R, S, W) of ``n`` rows from each channel's values (n, C) at them."""
        J, M = self.sk.num_joints, len(self.defaults)
        T, R, S = (np.repeat(x[None], n, 0) for x in self.rest)
        W = np.repeat(self.defaults[None], n, 0) if M else np.zeros((n, 0))
        for c, v in zip(self.channels, values):
            kind, j = c.target
            if kind == "weights":
                for c0, m in self.node_cols[j]:
                    W[:, c0:c0 + m] = v
            else:
                {"translation": T, "rotation": R, "scale": S}[kind][:, j] = v
        assert T.shape == (n, J, 3)
        return T, R, S, W

    def __call__(self, times):
        t = np.asarray(times, np.float64)
        return self.rows([evaluate(c, t) for c in self.channels], len(t))

    def values(self, rows):
        """Each channel's values at the rows (T, R, S, W): the inverse of :meth:`rows`."""
        T, R, S, W = rows
        out = []
        for c in self.channels:
            kind, j = c.target
            if kind == "weights":
                c0, m = self.node_cols[j][0]
                out.append(W[:, c0:c0 + m])
            else:
                out.append({"translation": T, "rotation": R, "scale": S}[kind][:, j])
        return out

    def world(self, T, R, S):
        R = R / np.linalg.norm(R, axis=-1, keepdims=True)
        L = trs_to_mat(T, R, S)
        p = self.sk.parents
        for lv in self.sk.levels[1:]:
            L[:, lv] = L[:, p[lv]] @ L[:, lv]
        return L

    def compare(self, wa, ma, wb, mb):
        """Per sample, the largest deviation (units of the length scale) between two evaluations
        given as world matrices (n, J, 4, 4) and weights (n, M)."""
        ep = np.linalg.norm(wa[..., :3, 3] - wb[..., :3, 3], axis=-1).max(axis=1, initial=0) / self.size
        m = np.maximum(np.linalg.norm(wb[..., :3, :3], axis=-2).max(axis=-1), 1.0)
        dc = np.linalg.norm(wa[..., :3, :3] - wb[..., :3, :3], axis=-2).max(axis=-1)
        er = AXIS_REACH * (dc / m).max(axis=1, initial=0)
        ew = (np.abs(ma - mb) * self.wscale).max(axis=1, initial=0)
        return np.maximum(np.maximum(ep, er), ew)

    def error(self, a, b):
        return self.compare(self.world(*a[:3]), a[3], self.world(*b[:3]), b[3])


def weight_scales(meshes, size):
    """Per morph column (``Asset.morph_slices`` order): max(1, the target's largest delta / size)."""
    out = [max(1.0, float(np.abs(m.morph_targets[k]).max(initial=0)) / size)
           for m in meshes for k in range(m.num_morphs)]
    return np.asarray(out, np.float64)


def curve_rows(skeleton, meshes, channels, node_cols, defaults, times, values, tol=CURVE_TOLERANCE):
    """Key rows of a clip with CUBICSPLINE channels: (times (F,), [values (F, C) per channel], the
    largest deviation measured, in units of the length scale).

    ``times`` / ``values`` are the clip's exact rows (every channel's keys, steps doubled:
    :func:`.gltf_sampling.clip_rows`); keys are placed greedily between them where a curve is
    active (:func:`.key_placement.place_keys`, aiming at SAFETY × ``tol``) and every interval is
    then checked at 1/4, 1/2 and 3/4 (:func:`.key_placement.refine`)."""
    size = length_scale(skeleton, [m.positions for m in meshes])
    ev = ClipEvaluator(skeleton, channels, node_cols, defaults, size, weight_scales(meshes, size))
    t = np.asarray(times, np.float64)
    v = ev.rows(values, len(t))
    cubic = [c for c in channels if c.interpolation == "CUBICSPLINE" and len(c.times) > 1]
    a, b = t[:-1], t[1:]
    live = np.zeros(len(a), bool)
    for c in cubic:
        live |= (b > c.times[0]) & (a < c.times[-1])
    seg = np.nonzero(live & (b - a > MIN_SPAN))[0]
    if len(seg):
        t, v = place_keys(ev, t, v, SAFETY * tol, seg)
    t, v, worst = refine(ev, t, v, tol)
    return t, ev.values(v), worst
