"""FBX worker (child process): ufbx's own evaluation of a take (local TRS of the joints, blend
channel weights) and the adaptive resampling of it into key rows within a tolerance of the scene's
length scale (see :func:`resample`)."""
from __future__ import annotations

import numpy as np

from ._fbx_scene import keep


STEP_EPS = 1e-7          # seconds: the left limit of a key is read this far before it
MIN_SPAN = 1e-5          # seconds: intervals are not split below this
MAX_ROUNDS = 40
AXIS_REACH = 0.1         # joint axes are measured at this fraction of the length scale


# ---------------------------------------------------------------------------------------- evaluation
def eval_locals(ufbx, anim, nodes, times):
    """ufbx's local TRS of ``nodes`` at ``times``: (n, J, 3), (n, J, 4), (n, J, 3) float64."""
    n, J = len(times), len(nodes)
    T = np.zeros((n, J, 3)); R = np.zeros((n, J, 4)); S = np.zeros((n, J, 3))
    for f, t in enumerate(times):
        for k, node in enumerate(nodes):
            tr = ufbx.evaluate_transform(anim, node, float(t))
            a, q, s = tr.translation, tr.rotation, tr.scale
            T[f, k] = (a.x, a.y, a.z)
            R[f, k] = (q.x, q.y, q.z, q.w)
            S[f, k] = (s.x, s.y, s.z)
    return T, R, S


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
        joint world positions, and the world axes of each joint at AXIS_REACH of the length scale
        (the 3x3 part relative to its magnitude, times AXIS_REACH); morph weights as they are."""
        wa, wb = self.world(*a[:3]), self.world(*b[:3])
        ep = np.abs(wa[..., :3, 3] - wb[..., :3, 3]).max(axis=(1, 2), initial=0) / self.size
        m = np.maximum(np.abs(wb[..., :3, :3]).max(axis=(2, 3)), 1.0)
        er = AXIS_REACH * (np.abs(wa[..., :3, :3] - wb[..., :3, :3]).max(axis=(2, 3)) / m).max(axis=1, initial=0)
        ew = np.abs(a[3] - b[3]).max(axis=1, initial=0)
        return np.maximum(np.maximum(ep, er), ew)


def interpolate(a, b, u):
    """What the runtime reconstructs between two samples: lerp T, S, weights; slerp R (short way)."""
    (Ta, Ra, Sa, Wa), (Tb, Rb, Sb, Wb) = a, b
    u3 = u[:, None, None]
    d = (Ra * Rb).sum(-1, keepdims=True)
    Rb = np.where(d < 0, -Rb, Rb)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    sn = np.sin(th)
    small = sn < 1e-9
    wa = np.where(small, 1 - u3, np.sin((1 - u3) * th) / np.where(small, 1, sn))
    wb = np.where(small, u3, np.sin(u3 * th) / np.where(small, 1, sn))
    R = wa * Ra + wb * Rb
    R /= np.linalg.norm(R, axis=-1, keepdims=True)
    return (Ta + (Tb - Ta) * u3, R, Sa + (Sb - Sa) * u3, Wa + (Wb - Wa) * u[:, None])


def take(x, idx):
    return tuple(a[idx] for a in x)


def cat(parts):
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))


def resample(ev, cand, tol):
    """Keys that reproduce ufbx's evaluation within ``tol``.

    Start from the candidate times (curve keys); where the evaluation jumps at one (constant keys,
    either side of the key), keep a step: two keys at that time, the left and the right limit.
    Then, while lerp / slerp between neighbouring keys deviates from ufbx at an interval's midpoint
    by err > tol, split that interval evenly into ceil(1.2·sqrt(err / tol)) parts (the deviation of a
    smooth curve from its chord falls with the square of the span), and finally check every interval
    at 1/4, 1/2 and 3/4. Returns the key times, the (T, R, S, W) arrays at them, and the largest
    deviation measured at the last check points."""
    cand = np.asarray(cand, np.float64)
    mid = ev(cand)
    if len(cand) == 1:
        return cand, mid, 0.0
    left = ev(np.r_[cand[0], cand[1:] - STEP_EPS])
    right = ev(np.r_[cand[:-1] + STEP_EPS, cand[-1]])
    jl = ev.error(left, mid) > tol                    # jumps into the key
    jr = ev.error(mid, right) > tol                   # jumps right after it (constant-next keys)
    times, vals = [], []
    for k in range(len(cand)):
        if jl[k] or jr[k]:
            times += [cand[k], cand[k]]
            vals += [take(left if jl[k] else mid, slice(k, k + 1)), take(right if jr[k] else mid, slice(k, k + 1))]
        else:
            times.append(cand[k]); vals.append(take(mid, slice(k, k + 1)))
    t = np.array(times)
    v = cat(vals)
    # per interval: 0 unchecked, 1 midpoint within tol, 2 also 1/4 and 3/4 within tol (done)
    level = np.where(np.diff(t) > MIN_SPAN, 0, 2)
    worst = 0.0
    for _ in range(MAX_ROUNDS):
        todo = np.nonzero(level == 0)[0]
        final = not len(todo)
        if final:
            todo = np.nonzero(level == 1)[0]
            if not len(todo):
                break
        ta, tb = t[todo], t[todo + 1]
        us = np.array([0.25, 0.75]) if final else np.array([0.5])
        tt = (ta[:, None] + (tb - ta)[:, None] * us).ravel()
        rep = np.repeat(todo, len(us))
        lin = interpolate(take(v, rep), take(v, rep + 1), np.tile(us, len(ta)))
        err = ev.error(lin, ev(tt)).reshape(-1, len(us)).max(1)
        bad = err > tol
        if final:                              # intervals that pass their last check
            worst = max(worst, float(err[~bad].max(initial=0)))
        level[todo[~bad]] += 1
        span = tb - ta
        parts = np.clip(np.ceil(1.2 * np.sqrt(err / tol)), 2, 64).astype(np.int64)
        parts = np.minimum(parts, (span / MIN_SPAN).astype(np.int64))
        split = bad & (parts >= 2)
        level[todo[bad & ~split]] = 2          # too short to split: keep (and report) its deviation
        if (bad & ~split).any():
            worst = max(worst, float(err[bad & ~split].max()))
        if not split.any():
            continue
        todo, parts, ta, span = todo[split], parts[split], ta[split], span[split]
        new_t = np.concatenate([ta[i] + span[i] * np.arange(1, parts[i]) / parts[i] for i in range(len(todo))])
        where = np.repeat(todo + 1, parts - 1)
        new_v = ev(new_t)
        t = np.insert(t, where, new_t)
        v = tuple(np.insert(x, where, y, axis=0) for x, y in zip(v, new_v))
        # the split intervals and their new pieces start unchecked
        lv = np.insert(level, where, 0)
        lv[todo + np.arange(len(todo)) * 0 + np.concatenate([[0], np.cumsum(parts - 1)[:-1]])] = 0
        level = lv
    worst = max(worst, 0.0)
    return t, v, worst
