"""One frame of a two-layer crowd, fused: sample clips A and B, blend, compose world matrices."""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from . import _kernels
from .blending import blend2
from .local_to_world import pose_to_world
from .pose import Pose
from .sampling import sample_frames


def sample_blend_world(skeleton, bank, coords_a, coords_b, factor, out_pose=None, out_world=None):
    """One frame of a two-layer crowd: sample clip A and clip B (frame coords (f0, f1, alpha) of N
    characters from ``ClipBank.frame_coords``), blend by ``factor`` (scalar or (N,)), and compose
    world matrices. Returns (Pose (N, J), world (N, J, 4, 4) float32), written into ``out_pose`` /
    ``out_world`` when given. On the compiled path one fused kernel does all of it a character at a
    time (the two sampled poses never leave L1); skeletons with other inheritance modes, and the
    NumPy path, run sample_frames, blend2 and pose_to_world."""
    N, J = len(coords_a[0]), bank.translations.shape[1]
    if out_pose is None:
        out_pose = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                        np.empty((N, J, 3), np.float32))
    if out_world is None:
        out_world = np.empty((N, J, 4, 4), np.float32)
    f = np.ascontiguousarray(np.broadcast_to(np.asarray(factor, np.float32), (N,)))
    if not np.isfinite(f).all():
        raise DataError("blend factor is NaN or inf")
    arrs = (bank.translations, bank.rotations, bank.scales)
    if _kernels.available() and not skeleton.compensates_scale:
        ca = _coords(coords_a)
        cb = _coords(coords_b)
        _kernels.frame(*arrs, *ca, *cb, f, skeleton.parents, *out_pose, out_world)
        return out_pose, out_world
    a = sample_frames(*arrs, *coords_a, out=_scratch(bank, N, 0), check=False)     # (the bank's own key search)
    b = sample_frames(*arrs, *coords_b, out=_scratch(bank, N, 1), check=False)
    pose = blend2(a, b, f, out=out_pose)
    return pose, pose_to_world(skeleton, pose, out=out_world)


def _coords(c):
    f0, f1, a = c
    return (np.ascontiguousarray(f0, np.int64), np.ascontiguousarray(f1, np.int64),
            np.ascontiguousarray(a, np.float32))


def _scratch(bank, N, k):
    """Per-bank reusable buffers for the two sampled layers (no allocation per frame)."""
    cache = bank.__dict__.setdefault("_scratch", {})
    key = (N, k)
    if key not in cache:
        J = bank.translations.shape[1]
        cache[key] = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                          np.empty((N, J, 3), np.float32))
    return cache[key]



def stack_static(skeleton, bank, masks, rest):
    """The per-stack constant arguments of :func:`stack_frame` (build once, pass every frame while
    ``_kernels.available()``): None where the fused frame does not apply (inheritance modes
    (``compensates_scale``), clip data that is not float32): the caller takes the general path."""
    if (skeleton.compensates_scale or bank.translations.dtype != np.float32 or bank.rotations.dtype != np.float32
            or bank.scales.dtype != np.float32):
        return None
    from . import _stack_kernels as K
    c = np.ascontiguousarray
    head = (c(bank.translations), c(bank.rotations), c(bank.scales))
    tables = (c(bank.frames, np.int64), c(bank.offsets, np.int64), c(bank.fps, np.float64), c(bank.uniform, np.bool_),
              c(bank.key_times, np.float64), c(bank.durations, np.float64),
              *(c(x, np.float32) for x in rest))
    return K, head, c(masks, np.float32), tables, c(skeleton.parents), c(skeleton.inverse_bind, np.float32)


def stack_frame(static, ids, times, weights, mask_idx, modes, threshold, root, out_pose, out_world, out_skinning):
    """One frame of a layer stack, fused (:mod:`._stack_kernels`): N characters × L slots, ``ids``
    (N, L) int64 clip ids (-1: free), ``times`` (N, L) float64 clip-local seconds, ``weights``
    (N, L) float32, ``mask_idx`` (N, L) int64, ``modes`` (N, L) int8, ``root`` (N, 4, 4) float32
    placements or None; ``static`` from :func:`stack_static` (the bank, masks, rest pose and
    skeleton). Writes the blended pose ``out_pose`` (N, J, ...), ``out_world`` and
    ``out_skinning`` (N, J, 4, 4) float32, all C-contiguous."""
    K, head, masks, tables = static[:4]
    args = (*head, ids, times, weights, masks, mask_idx, modes, *tables,
            *_frame_tail(static, threshold, root, out_pose, out_world, out_skinning))
    k = K.blocks(ids.shape[0])
    if k == 0:
        K.stack_frame(*args)
    else:
        K.stack_frame_par(*args, k)


def snapshot_stack_frame(static, snapshot, mask_idx, modes, threshold, root, out_pose, out_world, out_skinning):
    """The layer schedule's snapshot and :func:`stack_frame` together, over the threads in one
    parallel call (``_stack_kernels.snapshot_frame_par``): ``snapshot`` is the snapshot kernel's
    arguments (``LayerSchedule._snapshot_args``: the schedule's state, then the weights (N, L)
    float64, times and weights float32 it fills). Returns whether every slot was valid (else the
    frames of some characters are not written: take the general path). Only for calls that
    :func:`blocks` splits (N > 0 blocks)."""
    K, head, masks, tables = static[:4]
    return K.snapshot_frame_par(*snapshot, *head, masks, mask_idx, modes, *tables,
                                *_frame_tail(static, threshold, root, out_pose, out_world, out_skinning),
                                K.blocks(snapshot[0].shape[0]))


def _frame_tail(static, threshold, root, out_pose, out_world, out_skinning):
    """The fused frame kernels' arguments after the clip tables: the clamped threshold, the
    skeleton's parents and inverse binds, the root placements (or a stand-in and False), the outputs."""
    parents, inv_bind = static[4:]
    has_root = root is not None
    return (np.float32(max(float(threshold), 1e-6)), parents, inv_bind, root if has_root else _NO_ROOT, has_root,
            *out_pose, out_world, out_skinning)


_NO_ROOT = np.zeros((1, 4, 4), np.float32)
