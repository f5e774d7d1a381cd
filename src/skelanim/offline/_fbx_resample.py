"""FBX worker (child process): ufbx's own evaluation of a take (local TRS of the joints, blend
channel weights) and the key rows that follow it within a tolerance of the scene's length scale:
the curves' own key times plus what lerp / slerp needs between them (see :func:`resample`)."""
from __future__ import annotations

import numpy as np

from ._fbx_scene import keep
# the greedy key placement, shared with the glTF importer's CUBICSPLINE curves (names kept here)
from .key_placement import (GRID, MAX_GRID, MAX_ROUNDS, MIN_SPAN, SAFETY, cat, interpolate,  # noqa: F401
                            place_keys, probe, refine, take)


STEP_EPS = 1e-7          # seconds: the left limit of a key is read this far before it
STEP_AFTER = 1e-9        # seconds: a curve that jumps right after a key takes its new value this much
                         # later (far below key_placement.MIN_SPAN: no key is placed or checked inside;
                         # far above the rounding of frame times k / fps)
AXIS_REACH = 0.1         # joint axes are measured at this fraction of the length scale


# ---------------------------------------------------------------------------------------- evaluation
def eval_locals(ufbx, anim, nodes, times):
    """ufbx's local TRS of ``nodes`` at ``times``: (n, J, 3), (n, J, 4), (n, J, 3) float64."""
    n, J = len(times), len(nodes)
    evaluate = ufbx.evaluate_transform
    out = []                                   # per (time, node): the 10 numbers, one flat list
    put = out.extend
    for t in map(float, times):
        for node in nodes:
            tr = evaluate(anim, node, t)
            a, q, s = tr.translation, tr.rotation, tr.scale
            put((a.x, a.y, a.z, q.x, q.y, q.z, q.w, s.x, s.y, s.z))
    x = np.array(out, np.float64).reshape(n, J, 10)
    return x[..., :3].copy(), x[..., 3:7].copy(), x[..., 7:].copy()


def eval_morphs(ufbx, scene, anim, channel_keys, times):
    """Effective weight of every blend keyframe (in-between shapes included) at ``times``: (n, W)."""
    W = np.zeros((len(times), len(channel_keys)))
    if not channel_keys:
        return W
    for f, t in enumerate(times):
        ev = keep(ufbx.evaluate_scene(scene, anim, float(t)))
        chans = keep(list(ev.blend_channels))
        for col, (ci, ki) in enumerate(channel_keys):
            ks = keep(list(keep(chans[ci]).keyframes))
            W[f, col] = keep(ks[ki]).effective_weight
    return W


def curve_times(si, stack, t0, t1):
    """Key times of every curve in the stack's layers, and their repeats / mirrors where a curve
    extrapolates cyclically into [t0, t1]."""
    out = [t0, t1]
    for layer in keep(list(keep(stack.anim).layers)):
        for av in keep(list(keep(layer).anim_values)):
            for c in keep(keep(av).curves):
                if c is None:
                    continue
                keep(c)
                kt = np.array([k.time for k in keep(c.keyframes)], np.float64)
                if not len(kt):
                    continue
                out.extend(kt.tolist())
                span = kt[-1] - kt[0]
                cyclic = {int(keep(c.pre_extrapolation).mode), int(keep(c.post_extrapolation).mode)} & {1, 2, 4}
                if cyclic and span > 0:
                    lo = int(np.floor((t0 - kt[-1]) / span)) - 1
                    hi = int(np.ceil((t1 - kt[0]) / span)) + 1
                    if hi - lo <= 1000:
                        for r in range(lo, hi + 1):
                            out.extend((kt + r * span).tolist())
                            out.extend((kt[0] + r * span + (kt[-1] - kt)).tolist())
    t = np.unique(np.array(out))
    t = t[(t > t0 + 1e-9) & (t < t1 - 1e-9)]
    if len(t):
        t = t[np.r_[True, np.diff(t) > 1e-9]]
    return np.r_[t0, t, t1] if t1 > t0 else np.array([t0])


class Evaluator:
    """Local TRS (and morph weights) from ufbx, world matrices with skelanim's composition.
    Nodes the stack does not animate are evaluated once."""

    def __init__(self, ufbx, scene, anim, nodes, skeleton, order, channel_keys, size, animated, t0):
        self.u, self.scene, self.anim, self.nodes = ufbx, scene, anim, nodes
        self.sk, self.order, self.ck, self.size = skeleton, order, channel_keys, size
        self.live = np.array(sorted(animated), np.int64)
        self.rest = eval_locals(ufbx, anim, nodes, [t0])

    def __call__(self, times):
        n = len(times)
        T, R, S = (np.repeat(x, n, 0) for x in self.rest)
        if len(self.live):
            t, r, s = eval_locals(self.u, self.anim, [self.nodes[k] for k in self.live], times)
            T[:, self.live], R[:, self.live], S[:, self.live] = t, r, s
        return T, R, S, eval_morphs(self.u, self.scene, self.anim, self.ck, times)

    def world(self, T, R, S):
        from skelanim.runtime.local_to_world import inherit_to_world
        from skelanim.runtime import Pose
        o = self.order
        return inherit_to_world(self.sk, Pose(T[:, o], R[:, o], S[:, o]))

    def error(self, a, b):
        """Per sample, the largest deviation between two evaluations, in units of the length scale:
        the distance between joint world positions, and how far a point at AXIS_REACH of the length
        scale along each world axis of a joint moves (the 3x3 columns' difference relative to their
        length, times AXIS_REACH); morph weights as they are."""
        return self.compare(self.world(*a[:3]), a[3], self.world(*b[:3]), b[3])

    def compare(self, wa, ma, wb, mb):
        """:meth:`error` from world matrices (n, J, 4, 4) and morph weights (n, W) already computed."""
        ep = np.linalg.norm(wa[..., :3, 3] - wb[..., :3, 3], axis=-1).max(axis=1, initial=0) / self.size
        m = np.maximum(np.linalg.norm(wb[..., :3, :3], axis=-2).max(axis=-1), 1.0)
        dc = np.linalg.norm(wa[..., :3, :3] - wb[..., :3, :3], axis=-2).max(axis=-1)
        er = AXIS_REACH * (dc / m).max(axis=1, initial=0)
        ew = np.abs(ma - mb).max(axis=1, initial=0)
        return np.maximum(np.maximum(ep, er), ew)


def resample(ev, cand, tol):
    """Keys that reproduce ufbx's evaluation within ``tol``: the curves' own key times, and between
    them only the keys that lerp / slerp needs to follow the curves within ``tol``.

    1. The candidate times (every curve key of the stack, the clip's ends) are keys; where ufbx's
       evaluation jumps at one (constant keys, either side of the key), a step: two keys at that
       time, the left and the right limit.
    2. Between neighbouring candidates (:func:`place_keys`): ufbx is sampled on a grid of about
       GRID points per key interval the span needs, and keys are placed greedily, each as far from
       the previous one as lerp / slerp stays within SAFETY × ``tol`` at every grid point between them.
    3. Every interval is then checked against ufbx at 1/4, 1/2 and 3/4 (:func:`refine`); in one that
       misses ``tol`` (a deviation between grid points, or a grid too coarse for the curve) keys are
       placed again on a finer grid, until every check passes.

    Returns the key times, the (T, R, S, W) arrays at them, and the largest deviation measured at
    the check points of step 3."""
    cand = np.asarray(cand, np.float64)
    mid = ev(cand)
    if len(cand) == 1:
        return cand, mid, 0.0
    left = ev(np.r_[cand[0], cand[1:] - STEP_EPS])
    right = ev(np.r_[cand[:-1] + STEP_EPS, cand[-1]])
    jl = ev.error(left, mid) > tol                    # jumps into the key
    jr = ev.error(mid, right) > tol                   # jumps right after it (constant-next keys)
    # a key's own value holds at its instant (ufbx, Maya: frame 25 of a constant-next curve shows key
    # 25's value), and the sampler is right-continuous: the left limit and the key's value at the
    # key's time, the right limit STEP_AFTER later (both or either; the key's value was lost where
    # the curve jumped after it: 2 to 10 cm on the grid frames of the Maya interpolation and
    # extrapolation samples)
    gap = np.r_[np.diff(cand), np.inf]
    after = np.minimum(STEP_AFTER, gap / 4)
    per = 1 + jl + jr
    first = np.r_[0, np.cumsum(per)[:-1]]             # each candidate's first key row
    n = int(per.sum())
    t = np.repeat(cand, per)
    t[(first + per - 1)[jr]] += after[jr]
    v = tuple(np.empty((n,) + x.shape[1:]) for x in mid)
    at = first + jl                                   # the key's own value
    for dst, a, b, c in zip(v, left, mid, right):
        dst[at] = b
        dst[first[jl]] = a[jl]
        dst[(at + 1)[jr]] = c[jr]
    t, v = place_keys(ev, t, v, SAFETY * tol)
    return refine(ev, t, v, tol)
