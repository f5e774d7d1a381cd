"""Additive clips: deltas from a reference pose (three.js ``AnimationUtils.makeClipAdditive``).

``make_additive(clip, reference)`` stores, per key and joint, Δt = t − t_ref, Δr = r_ref⁻¹ · r,
Δs = s / s_ref. An additive layer of weight w then changes a base pose (t, r, s) into
(t + w·Δt, r · slerp(identity, Δr, w), s · (1 + w·(Δs − 1))), so at w = 1 over the reference pose
it gives back the original clip exactly. Layers in :class:`~skelanim.playback.Animator` /
``Crowd`` with ``mode="additive"`` apply them (after the override layers, in slot order).
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..math import qmul, qconj, qnormalize, slerp
from .pose import Pose

__all__ = ["make_additive", "apply_additive", "reference_pose"]


def reference_pose(skeleton=None, clip=None, frame: int | None = None, time: float | None = None) -> Pose:
    """A reference pose (J, ...): a clip's key ``frame`` or its pose at ``time``, else the
    skeleton's rest pose."""
    if clip is not None:
        if time is not None:
            p = clip.sample([float(time)], loop=False)
            return Pose(*(x[0] for x in p))
        d = clip.to_dense()
        k = 0 if frame is None else int(frame)
        if not -d.num_frames <= k < d.num_frames:
            raise DataError(f"clip {d.name!r} has {d.num_frames} keys, no frame {k}")
        return Pose(d.translations[k], d.rotations[k], d.scales[k])
    if skeleton is None:
        raise DataError("a reference pose needs a clip or a skeleton")
    return Pose(skeleton.rest_translations, skeleton.rest_rotations, skeleton.rest_scales)


def make_additive(clip, reference: Pose | None = None, frame: int = 0, name: str | None = None):
    """The additive version of ``clip`` relative to ``reference`` (a Pose (J, ...), default the
    clip's own key ``frame``). Returns a new dense :class:`~skelanim.clip.Clip` named
    ``name`` (default ``clip.name + "_additive"``)."""
    from ..clip import Clip
    d = clip.to_dense()
    ref = reference_pose(clip=d, frame=frame) if reference is None else reference
    rt, rr, rs = (np.asarray(x, np.float64) for x in ref)
    J = d.num_joints
    if rt.shape != (J, 3) or rr.shape != (J, 4) or rs.shape != (J, 3):
        raise DataError(f"reference pose has shapes {rt.shape}, {rr.shape}, {rs.shape}, expected ({J}, 3/4/3)")
    if (np.abs(rs) < 1e-12).any():
        raise DataError("reference pose has a zero scale: the scale delta is undefined")
    T = d.translations - rt
    R = qnormalize(qmul(qconj(rr)[None], d.rotations.astype(np.float64)))
    S = d.scales / rs
    return Clip(name or f"{d.name}_additive", d.fps, T.astype(np.float32), R.astype(np.float32), S.astype(np.float32),
                times=d.times)


def apply_additive(base: Pose, delta: Pose, weight=1.0) -> Pose:
    """NumPy reference: an additive pose ``delta`` applied to ``base`` (both (..., J, ...)) with
    ``weight`` (scalar or broadcasting against (..., J))."""
    w = np.asarray(weight, np.float32)
    w = w[..., None] if w.ndim else w
    ident = np.zeros_like(delta.rotations)
    ident[..., 3] = 1
    r = qmul(base.rotations, slerp(ident, delta.rotations, w))
    return Pose(base.translations + w * delta.translations, r, base.scales * (1 + w * (delta.scales - 1)))
