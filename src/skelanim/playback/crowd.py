"""N characters of one skeleton, each with its own layer stack, time controls and cross-fades.

:class:`Crowd` is the batched :class:`~skelanim.playback.layers.LayerStack` (struct of arrays; no
per-character Python in ``update``) plus the GPU backend. ``crowd.clip`` / ``times`` / ``fading`` /
``blend_factor`` describe each character's base clip and its running cross-fade.

``crowd.speed`` / ``direction`` / ``playing`` are (N,) arrays, one per character, written in place
(``crowd.playing[3] = False`` pauses character 3, ``crowd.direction[:] = -1`` reverses all,
``crowd.speed[mask] *= 2``) or assigned whole (``crowd.speed = 0.5``); see docs/playback.md.
``update`` returns the crowd's own buffers, reused by the next update: ``.copy()`` what you keep.
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError, BackendError
from .layers import LayerStack, BASE, USER
from .time_controller import LoopMode


class Crowd(LayerStack):
    def __init__(self, skeleton, clips, n: int, clip=0, time=0.0, speed=1.0, loop=LoopMode.REPEAT, backend="cpu",
                 threshold=0.1, morph_defaults=None, root_motion="keep", root=None, up="Y", motions=None,
                 root_axes=None, root_yaw=True, streams=False):
        """``backend="gpu"`` evaluates every frame with the compute-shader pipeline (and reads it back);
        its shaders evaluate the whole layer stack (override / additive layers, masks, blend spaces;
        IK only on the CPU). ``morph_defaults``
        (W,): the meshes' default morph weights, for clips that animate none. ``root_motion``: keep
        (clips as authored), extract (in place), apply (in place, each character's world transform
        integrates the root motion; see :mod:`skelanim.runtime.root_motion`). ``streams=True``: the CPU
        backend samples compressed clips from their packed streams (a key cursor per layer slot;
        the clips are never decoded: the memory stays the compressed size); by default their
        frames are decoded once, on the first update, for the fused frame kernel (2-3.5x faster
        per update, docs/performance.md#compressed-clips). The GPU backend always samples
        compressed clips from their streams."""
        super().__init__(skeleton, clips, n, clip=clip, time=time, speed=speed, loop=loop, threshold=threshold,
                         morph_defaults=morph_defaults, root_motion=root_motion, root=root, up=up, motions=motions,
                         root_axes=root_axes, root_yaw=root_yaw, streams=streams)
        if backend not in ("cpu", "gpu"):
            raise DataError(f"unknown backend {backend!r} (cpu, gpu)")
        self.backend = backend
        self._gpu = None

    # -- the base clip and its cross-fade, per character
    @property
    def clip(self) -> np.ndarray:
        """Each character's base clip (N,), the one it plays or fades to."""
        return self.clip_ids[np.arange(self.n), self.primary]

    @property
    def phase(self) -> np.ndarray:
        """Each character's base clip's unwrapped time (N,) seconds: it keeps counting past the end of
        a repeating clip (a ping-pong one: out and back); a once clip's is held in [0, duration]."""
        return self.phases[np.arange(self.n), self.primary]

    @property
    def times(self) -> np.ndarray:
        """Each character's time in its base clip (N,) seconds, in [0, duration] (``phase`` wrapped as
        its loop mode says)."""
        return self.layer_times()[np.arange(self.n), self.primary]

    def _fade_slot(self):
        r = np.arange(self.n)
        other = (self.role == BASE) & (self.clip_ids >= 0) & (np.arange(self.num_slots)[None] != self.primary[:, None])
        return other.any(1), np.argmax(other, 1), r

    @property
    def fading(self) -> np.ndarray:
        return self._fade_slot()[0]

    @property
    def fade_clip(self) -> np.ndarray:
        """The clip each character fades from (N,), -1 where none is fading (0 is a clip), as
        ``crossfade_state`` says it."""
        f, s, r = self._fade_slot()
        return np.where(f, self.clip_ids[r, s], -1)

    @property
    def fade_phase(self) -> np.ndarray:
        f, s, r = self._fade_slot()
        return np.where(f, self.phases[r, s], 0.0)

    @property
    def fade_frozen(self) -> np.ndarray:
        f, s, r = self._fade_slot()
        return f & self.frozen[r, s]

    @property
    def blend_factor(self) -> np.ndarray:
        f, s, r = self._fade_slot()
        return np.where(f, self.progress[r, self.primary], 1.0)

    def __repr__(self):
        layers = int(((self.clip_ids >= 0) & (self.role == USER)).sum(1).max())
        fading = int(self.fading.sum())
        return (f"Crowd({self.n} characters, {self.skeleton.num_joints} joints, {len(self.bank)} clips "
                f"[{', '.join(map(repr, self.bank.names[:6]))}{', ...' if len(self.bank) > 6 else ''}], "
                f"{self.num_slots} layer slots (up to {layers} user layer{'' if layers == 1 else 's'}, {fading} cross-fading), "
                f"backend={self.backend!r}, root_motion={self.root_motion!r})")

    def update(self, dt: float, orient: bool = False):
        """Advance time by ``dt`` seconds and evaluate (see :meth:`evaluate`). The frame's pose,
        world and skinning matrices are the crowd's own buffers, overwritten by the next update
        (``frames.append(crowd.update(dt))`` would keep N views of the last frame): copy what you
        keep. ``orient=False`` by default (the bone display matrices cost a pass over every
        character); :meth:`Animator.update <skelanim.playback.Animator.update>` computes them
        by default and returns fresh arrays."""
        self.advance(dt)
        return self.evaluate(orient)

    def evaluate(self, orient: bool = False):
        """Poses of the current state. The returned arrays are the crowd's own buffers, reused by the
        next ``update`` / ``evaluate`` (no allocation per frame): copy what you keep."""
        if self.backend == "gpu":
            return self._evaluate_gpu(orient)
        return super().evaluate(orient)

    def _evaluate_gpu(self, orient):
        from ..gpu.pipeline import GpuPipeline, run_crowd
        from .frame import Frame
        if self._gpu is None or self._gpu.bank is not self.bank:     # (root motion switches banks)
            self._gpu = GpuPipeline(self.skeleton, self.bank)
        p = run_crowd(self._gpu, self, orient=orient)
        world, skinning = p.read_world().copy(), p.read_skinning().copy()
        bones = p.read_bones().copy() if orient else None
        root = None
        if self.root_motion == "apply":          # the GPU poses in model space, placed here
            root = self.root_transform
            world, skinning = np.matmul(root[:, None], world), np.matmul(root[:, None], skinning)
            bones = np.matmul(root[:, None], bones) if bones is not None else None
        w = p.read_morph_weights()
        return Frame(p.read_local(), world, skinning, bones, root, morph_weights=None if w is None else w.copy())
