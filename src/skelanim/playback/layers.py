"""The one playback model: per character a small stack of layers, batched over N characters.

:class:`LayerStack` is the time and fade scheduling of :mod:`.schedule` (slots, cross-fades,
weights, blend spaces, events) plus the pose: ``evaluate`` samples each layer slot in one gather,
blends all layers with one kernel (:func:`skelanim.runtime.blend_layers`), applies root motion
and IK (:mod:`.rig`) and gives world and skinning matrices. :class:`Animator` is this with N = 1;
:class:`Crowd` is this with N characters. The semantics are in :mod:`.schedule` and docs/playback.md.
"""
from __future__ import annotations

import numpy as np

from ..clip import ClipBank
from ..errors import DataError
from ..runtime import _kernels
from ..runtime.buffers import empty_aligned
from ..runtime import Pose, blend_layers, pose_to_world, orient_bones, skinning_matrices
from ..runtime.blending import OVERRIDE
from .schedule import LayerSchedule, FREE, BASE, USER, MODES, _compiled   # noqa: F401  (re-exported)
from .time_controller import LoopMode, advance_phase


class LayerStack(LayerSchedule):
    """N characters × L layer slots over one :class:`ClipBank` (see the module docstring).

    ``streams=True`` samples compressed clips straight from their packed streams (one key cursor
    per layer slot), as the single-character :class:`Animator` does; otherwise every clip is
    sampled from the bank's dense frames in one gather (the crowd and GPU path).
    """

    def __init__(self, skeleton, clips, n: int, clip=0, time=0.0, speed=1.0, loop=LoopMode.REPEAT,
                 streams=False, threshold=0.1, morph_defaults=None, root_motion="keep", root=None, up="Y",
                 motions=None, root_axes=None, root_yaw=True):
        """``morph_defaults`` (W,): the meshes' default morph weights (``Asset.morph_defaults()``),
        for clips that animate none; frames then carry blended ``morph_weights``. ``root_motion``:
        keep / extract / apply (see :meth:`set_root_motion`), extracted from joint ``root`` (default
        detected) along ``root_axes`` (default both horizontal axes) and with the yaw if ``root_yaw``."""
        self.skeleton = skeleton
        self._morph_defaults = morph_defaults
        self._keep_bank = (clips if isinstance(clips, ClipBank)
                           else ClipBank(clips, skeleton, morph_defaults=morph_defaults))
        self.bank = self._keep_bank
        self._rm = None
        self._rm_cache = None
        self.root_joint = 0
        self._rm_args = (root, str(up).upper(), motions, root_axes, root_yaw)
        self.root_motion = "keep"
        self.set_root_motion(root_motion)
        # Numba loads (or compiles) in the background, through exercise_crowd; NumPy meanwhile
        _kernels.warm_async(n, exercise_crowd)
        self._init_slots(skeleton, n, clip, time, speed, loop, threshold)
        self.streams = bool(streams)
        self._rig = None
        self._static = None          # (bank, masks, the fused frame's constant arguments)
        self._rest = Pose(skeleton.rest_translations, skeleton.rest_rotations, skeleton.rest_scales)
        self._rest32 = Pose(*(np.ascontiguousarray(x, np.float32) for x in self._rest))
        # each character's world transform (root motion): yaw about up, complex horizontal position
        self.world_yaw = np.zeros(n, np.float64)
        self.world_offset = np.zeros(n, np.complex128)

    def advance(self, dt: float):
        """Advance every layer's time and weight schedule by ``dt`` seconds of wall time; with root
        motion applied, each character's world transform integrates the layers' root motion."""
        before = self._motion_phase() if self.root_motion == "apply" else None
        ghost = self._frozen_motion(dt) if before is not None and self.frozen.any() else None
        super().advance(dt)
        if before is not None:
            after = self._motion_phase()
            if ghost is not None:                # frozen layers move on as their clips would
                sel, y, c = ghost
                after[0][sel], after[1][sel] = y, c
            self._integrate(before, after)

    def _frozen_motion(self, dt):
        """(slots, P) of the frozen layers a step of ``dt`` later, as if they still played: a frozen
        transition holds the old clip's pose, not its travel, so the root keeps the old clip's
        velocity while it fades out (with no motion from it, the weighted mean of the layers' motion
        braked a walk to a run from 1.125 to 0.20 m/s in one frame)."""
        sel = self.frozen & (self.clip_ids >= 0)
        if not sel.any():
            return None
        dt = float(dt)
        if not np.isfinite(dt):
            return None                          # (advance refuses it, saying so)
        r, c = np.nonzero(sel)
        step = dt * self.rate[r] * self.time_scale[r, c]
        ids = self.clip_ids[r, c]
        loops = np.broadcast_to(self.loops, self.clip_ids.shape)[r, c]
        ph = advance_phase(self.phases[r, c], step, self.bank.durations[ids], loops)
        y, cc = self._rm.unwrapped(ids, ph, loops)
        return (r, c), y, cc

    # ------------------------------------------------------------------ root motion
    def set_root_motion(self, mode):
        """keep (clips as authored), extract (in place) or apply (in place + each character's world
        transform integrates the root motion). Switching keeps every time, weight and world transform."""
        mode = str(mode).lower()
        if mode not in ("keep", "extract", "apply"):
            raise DataError(f"unknown root-motion mode {mode!r} (keep, extract, apply)")
        if mode != "keep" and self._rm_cache is None:
            from ..runtime.root_motion import extract_root_motion, RootMotionBank
            root, up, motions, axes, yaw = self._rm_args
            srcs = self._keep_bank.sources
            if motions is None:        # extract every clip's track; the clips play in place
                pairs = [extract_root_motion(self.skeleton, c, root=root, up=up, axes=axes, yaw=yaw) for c in srcs]
                bank = ClipBank([p[0] for p in pairs], self.skeleton, morph_defaults=self._morph_defaults)
                motions = [p[1] for p in pairs]
            else:                      # tracks given for clips already in place
                bank = self._keep_bank
            rm = RootMotionBank(bank, motions)
            rm.up = up
            roots = [m.root for m in motions if m is not None]
            self._rm_cache = (bank, rm, int(roots[0]) if roots else 0)
        if mode == "keep":
            self.bank, self._rm = self._keep_bank, None
        else:
            self.bank, self._rm, self.root_joint = self._rm_cache
        self.root_motion = mode

    def _motion_phase(self):
        """P(phase) of every slot (N, L): the unwrapped root-motion track (yaw, complex)."""
        ids = np.maximum(self.clip_ids, 0)
        y, c = self._rm.unwrapped(ids.ravel(), self.phases.ravel(), np.broadcast_to(self.loops, ids.shape).ravel())
        return y.reshape(ids.shape), c.reshape(ids.shape)

    def _integrate(self, before, after):
        """C ← C · Δ, Δ the weighted mean over override layers of P(old)⁻¹ · P(new) (weights at the
        root joint; the rest pose's share, under the threshold, moves nothing)."""
        from ..runtime.root_motion import compose, inverse
        dy, dc = compose(inverse(before), after)
        w = self.weights * self.masks[self.mask_idx, self.root_joint]
        w = np.where((self.clip_ids >= 0) & (self.modes == OVERRIDE), w, 0.0)
        tot = w.sum(1)
        norm = np.where(tot > 0, 1.0 / np.where(tot > 0, tot, 1.0), 0.0) * np.minimum(1.0, tot / self.threshold)
        self.world_yaw, self.world_offset = compose((self.world_yaw, self.world_offset),
                                                    ((w * dy).sum(1) * norm, (w * dc).sum(1) * norm))

    @property
    def root_transform(self) -> np.ndarray:
        """Each character's world transform (N, 4, 4) float32 (identity without root motion)."""
        from ..runtime.root_motion import planar_matrix
        up = self._rm.up if self._rm is not None else "Y"
        return planar_matrix(self.world_yaw, self.world_offset, up).astype(np.float32)

    def place(self, which=None, yaw=0.0, position=(0.0, 0.0, 0.0)):
        """Set characters' world transforms: heading ``yaw`` (rad about up) and horizontal position."""
        from ..runtime.root_motion import _axes
        idx = self._which(which)
        re, im, _ = _axes(self._rm.up if self._rm is not None else "Y")
        p = np.asarray(position, np.float64)
        self.world_yaw[idx] = yaw
        self.world_offset[idx] = p[..., re] + 1j * p[..., im]

    # ------------------------------------------------------------------ evaluation
    def _buffers(self):
        N, J, L = self.n, self.skeleton.num_joints, self.num_slots
        if self._buf is None or self._buf["layers"].translations.shape[0] != L:
            self._buf = {
                "layers": Pose(np.empty((L, N, J, 3), np.float32), np.empty((L, N, J, 4), np.float32),
                               np.empty((L, N, J, 3), np.float32)),
                "pose": Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                             np.empty((N, J, 3), np.float32)),
                "world": empty_aligned((N, J, 4, 4)), "skinning": empty_aligned((N, J, 4, 4))}   # a matrix per line
            W = self.bank.num_morph_weights
            self._buf["morph_layers"] = np.empty((L, N, W), np.float32)
            self._buf["morph"] = np.empty((N, W), np.float32)
        return self._buf

    def _sample_slot(self, l, idx, times, out: Pose):
        ids = self.clip_ids[idx, l]
        comp = self.bank.compressed
        if not (self.streams and comp[ids].any()):
            self.bank.sample(ids, times, loop=False, out=out)
            return
        cur = self._cursor[idx, l]          # the slots' key cursors (a copy: a column)
        if ids[0] == ids[-1] and (ids == ids[0]).all():   # one clip: straight into the layer buffer
            self.bank.sources[ids[0]].sample(times, loop=False, cursor=cur, out=out)
        else:
            for cid in np.unique(ids):          # a loop over clips, each into its rows of the buffer
                sel = np.nonzero(ids == cid)[0]
                if comp[cid]:
                    c = np.ascontiguousarray(cur[sel])
                    self.bank.sources[cid].sample(times[sel], loop=False, cursor=c, out=out, rows=sel)
                    cur[sel] = c
                else:                           # a dense clip from its own frames (the bank's
                    for dst, src in zip(out, self.bank.sources[cid].sample(times[sel], loop=False)):
                        dst[sel] = src          # would decode the compressed ones)
        self._cursor[idx, l] = cur

    def sample_pose(self, snapshot=None) -> Pose:
        """The blended local pose of every character (N, J) for the current state (own buffer);
        ``snapshot``: (weights, times) of that state when the caller has them (:meth:`_snapshot`)."""
        buf = self._buffers()
        w, times = self._snapshot() if snapshot is None else snapshot
        rows = np.full(self.clip_ids.shape, -1, np.int64)
        LT, LR, LS = buf["layers"]
        for l in range(self.num_slots):     # one gather per layer slot
            idx = np.nonzero((self.clip_ids[:, l] >= 0) & (w[:, l] > 0))[0]
            k = len(idx)
            if k == 0:
                continue
            rows[idx, l] = np.arange(k)
            self._sample_slot(l, idx, times[idx, l], Pose(LT[l, :k], LR[l, :k], LS[l, :k]))
        # the stack's own schedule validated weights, masks and mask ids when they were set
        return blend_layers(buf["layers"], rows, w.astype(np.float32), self.masks, self.mask_idx, self.modes,
                            self._rest32, max(self.threshold, 1e-6), out=buf["pose"], check=False)

    def sample_morph_weights(self, snapshot=None):
        """Morph target weights of every character (N, W) (own buffer), blended over the layers like
        the joints (see :func:`skelanim.runtime.morph.blend_morph_weights`), or None when W = 0."""
        if not self.bank.num_morph_weights:
            return None
        from ..runtime.morph import blend_morph_weights
        buf = self._buffers()
        w, times = self._snapshot() if snapshot is None else snapshot
        rows = np.full(self.clip_ids.shape, -1, np.int64)
        lw = buf["morph_layers"]
        for l in range(self.num_slots):     # one gather per layer slot
            idx = np.nonzero((self.clip_ids[:, l] >= 0) & (w[:, l] > 0))[0]
            if len(idx):
                rows[idx, l] = np.arange(len(idx))
                self.bank.sample_morph_weights(self.clip_ids[idx, l], times[idx, l], loop=False, out=lw[l, :len(idx)])
        return blend_morph_weights(lw, rows, w, self.modes, self.bank.morph_defaults, self.threshold, out=buf["morph"])

    def evaluate(self, orient=False):
        """Pose, world and skinning matrices (and bone pyramids with ``orient``) of every character."""
        from .frame import Frame
        buf = self._buffers()
        root = self.root_transform if self.root_motion == "apply" else None
        (w, times, _), fused = self._fused(root, buf)  # one kernel: every slot sampled, blended, world, skinning
        snap = w, times
        if fused:
            world = buf["world"]
            return Frame(buf["pose"], world, buf["skinning"], orient_bones(self.skeleton, world) if orient else None,
                         root, morph_weights=self.sample_morph_weights(snap))
        try:
            pose = self.sample_pose(snap)
        except DataError as e:
            self._explain_times(times, e)
            raise
        if self._rig is not None and self._rig.active():      # IK after the pose, before skinning
            world = buf["world"]
            w = self._rig.solve(pose, root, self.root_joint, out=world)
            if w is not world:
                world[...] = w
        else:
            world = pose_to_world(self.skeleton, pose, out=buf["world"])
        if root is not None:                     # place every character at its world transform
            world[...] = np.matmul(root[:, None], world)
        return Frame(pose, world, skinning_matrices(self.skeleton, world, out=buf["skinning"]),
                     orient_bones(self.skeleton, world) if orient else None, root,
                     morph_weights=self.sample_morph_weights(snap))

    def _explain_times(self, times, err):
        """Where sampling failed on a time that is not finite: a DataError naming the layer slots,
        the characters and the arrays that made it (what was written into the stack's arrays in
        place; the layer API refuses such values when it receives them)."""
        bad = (self.clip_ids >= 0) & ~np.isfinite(times)
        if not bad.any():
            return
        from .controls import _first
        r, c = np.nonzero(bad)
        l = int(c[0])
        rows = r[c == l]
        why = [nm for nm, a in (("phases", self.phases[rows, l]), ("time_scale", self.time_scale[rows, l]))
               if not np.isfinite(a).all()]
        raise DataError(f"{type(self).__name__}: layer {l} of characters {_first(rows)} has a time that is not finite "
                        f"(NaN or inf in {' and '.join(why) or 'its phase'}, written there in place); set a finite "
                        f"time there (or remove_layer({l}))") from err

    def _fused(self, root, buf):
        """(the schedule's snapshot (weights, times, weights as float32), whether the fused frame
        (:func:`skelanim.runtime.frame.stack_frame`) wrote the buffers). It does where it gives what
        :meth:`sample_pose`, ``pose_to_world`` and ``skinning_matrices`` give (same pose, world and
        skinning matrices within float32 rounding): no IK, no compressed clip sampled from its
        streams, every slot valid (a bad clip id or time: the general path reports it). Over the
        threads, the snapshot and the frame run in one parallel call (``snapshot_stack_frame``)."""
        if (self._rig is not None and self._rig.active()) or (self.streams and self.bank.compressed.any()):
            return self._snapshot3(), False
        K = _compiled()
        if K is None or not _kernels.available():
            return self._snapshot3(), False
        from ..runtime import frame as F
        st = self._static
        if st is None or st[0] is not self.bank or st[1] is not self.masks:
            st = self._static = (self.bank, self.masks, F.stack_static(self.skeleton, self.bank, self.masks, self._rest32))
        if st[2] is None:
            return self._snapshot3(), False
        if K.blocks(self.n) == 0:
            snap = self._snapshot3()
            if not self._snap_ok:
                return snap, False
            F.stack_frame(st[2], self.clip_ids, snap[1], snap[2], self.mask_idx, self.modes, self.threshold, root,
                          buf["pose"], buf["world"], buf["skinning"])
            return snap, True
        args, snap = self._snapshot_args()
        self._snap_ok = ok = F.snapshot_stack_frame(st[2], args, self.mask_idx, self.modes, self.threshold, root,
                                                    buf["pose"], buf["world"], buf["skinning"])
        return snap, ok

    @property
    def ik(self):
        """The characters' IK jobs (:class:`~skelanim.playback.rig.IKRig`): two-bone, aim, feet."""
        if self._rig is None:
            from .rig import IKRig
            self._rig = IKRig(self.skeleton, self.n)
        return self._rig

    # ------------------------------------------------------------------ the two-layer view
    def crossfade_state(self):
        """(clip_b, time_b, clip_a, time_a, factor) per character: the base clip, the clip faded
        from (-1 when none) and the blend factor, for paths that know one cross-fade (the GPU)."""
        users = (self.role == USER) & (self.clip_ids >= 0)
        if users.any() or (self._rig is not None and self._rig.active()):
            return None
        if (((self.role == BASE) & (self.clip_ids >= 0)).sum(1) > 2).any():   # a fade over a running one
            return None
        r = np.arange(self.n)
        times = self.layer_times()
        p = self.primary
        out_slot = np.argmax((self.role == BASE) & (np.arange(self.num_slots)[None] != p[:, None]), 1)
        fading = (self.role[r, out_slot] == BASE) & (out_slot != p)
        clip_a = np.where(fading, self.clip_ids[r, out_slot], -1)
        factor = np.where(fading, self.weights[r, p], 1.0)
        return self.clip_ids[r, p], times[r, p], clip_a, np.where(fading, times[r, out_slot], 0.0), factor, out_slot


def crowd_size_class(n: int) -> int:
    """The size of tiny crowd whose update takes the same kernels as a crowd of ``n`` characters
    (the multi-threaded wrappers from ``2 * MIN_PER_THREAD`` characters when threads > 1)."""
    from ..runtime import _parallel_kernels as P
    from ..threads import get_threads
    big = 2 * P.MIN_PER_THREAD
    return big if (n >= big and get_threads() > 1) else 2


def exercise_crowd(n: int = 2) -> None:
    """One cross-fading update of a tiny synthetic stack of ``crowd_size_class(n)`` characters:
    compiles (or loads from the cache) every kernel a ``Crowd.update`` of ``n`` takes, through the
    real code path (the background warm-up and ``skelanim warmup`` run it)."""
    from ..synthetic import tiny_rig
    sk, clips = tiny_rig()
    m = crowd_size_class(n)
    stack = LayerStack(sk, clips, m, clip=np.arange(m) % 2, time=np.linspace(0, 0.1, m))
    stack.crossfade_to(np.arange(m) % 2 == 0, duration=1.0)
    stack.advance(1 / 60)
    stack.evaluate()
    # the general path's kernels too: an update that starts while the warm-up is still loading takes
    # it (the fused kernel is not ready for it yet) and, once the warm-up ends mid-update, would
    # compile pose_to_world / skinning matrices there, uncached, on every first run
    skinning_matrices(sk, pose_to_world(sk, stack.sample_pose()))
