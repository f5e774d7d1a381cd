"""N characters of one skeleton, each with its own clip, time, speed and blend state, in one pass.

The per-character state lives in arrays (struct of arrays); ``update(dt)`` advances every
controller with the same formulas as :class:`TimeController` and evaluates all poses with one
sampling gather per layer, one blend and one local-to-world over the whole batch.
"""
from __future__ import annotations

import numpy as np

from ..clip import ClipBank, clip_indices
from ..errors import TimeError, DataError
from ..runtime import blend2, pose_to_world, orient_bones, skinning_matrices, sample_frames, Pose
from .animator import Frame
from .time_controller import LoopMode, advance_phase, phase_to_time


class Crowd:
    def __init__(self, skeleton, clips, n: int, clip=0, time=0.0, speed=1.0, loop=LoopMode.REPEAT, backend="cpu"):
        """``backend="gpu"`` evaluates every frame with the compute-shader pipeline (and reads it back)."""
        self.skeleton = skeleton
        self.bank = clips if isinstance(clips, ClipBank) else ClipBank(clips)
        if n < 1:
            raise DataError(f"a crowd needs at least one character, got {n}")
        self.n = n
        self.loop = LoopMode.parse(loop)
        self.clip = np.broadcast_to(clip_indices(self.bank.names, clip), (n,)).copy()
        self.phase = np.broadcast_to(np.asarray(time, np.float64), (n,)).copy()
        self.speed = np.broadcast_to(np.asarray(speed, np.float64), (n,)).copy()
        self.direction = np.ones(n, np.float64)
        self.playing = np.ones(n, bool)
        # blend state
        self.fading = np.zeros(n, bool)
        self.fade_clip = np.zeros(n, np.int64)
        self.fade_phase = np.zeros(n, np.float64)
        self.fade_time = np.zeros(n, np.float64)
        self.fade_duration = np.ones(n, np.float64)
        self.fade_frozen = np.ones(n, bool)
        if backend not in ("cpu", "gpu"):
            raise DataError(f"unknown backend {backend!r} (cpu, gpu)")
        self.backend = backend
        from ..runtime import _kernels
        _kernels.warm_async()      # Numba loads in the background; the first updates use NumPy meanwhile
        self._gpu = None
        self._buf = None

    @property
    def times(self) -> np.ndarray:
        return phase_to_time(self.phase, self.bank.durations[self.clip], self.loop)

    @property
    def blend_factor(self) -> np.ndarray:
        f = np.clip(self.fade_time / np.where(self.fade_duration > 0, self.fade_duration, 1), 0, 1)
        return np.where(self.fading, f, 1.0)

    def crossfade_to(self, which, clip=None, duration=1.0, frozen=True):
        """Start cross-fades for characters ``which`` (mask or indices) to ``clip`` (default: next)."""
        idx = np.arange(self.n)[which]
        new = ((self.clip[idx] + 1) % len(self.bank) if clip is None
               else np.broadcast_to(clip_indices(self.bank.names, clip), idx.shape))
        d = np.broadcast_to(np.asarray(duration, np.float64), idx.shape)
        if not np.isfinite(d).all() or (d < 0).any():
            raise TimeError("cross-fade duration must be finite and >= 0")
        self.fading[idx] = d > 0
        self.fade_clip[idx] = self.clip[idx]
        self.fade_phase[idx] = self.phase[idx]
        self.fade_time[idx] = 0.0
        self.fade_duration[idx] = d
        self.fade_frozen[idx] = frozen
        self.clip[idx] = new
        self.phase[idx] = 0.0

    def update(self, dt: float, orient: bool = False) -> Frame:
        if not np.isfinite(dt):
            raise TimeError(f"time step dt must be finite, got {dt}")
        rate = np.where(self.playing, self.speed * self.direction, 0.0)
        self.phase = advance_phase(self.phase, dt * rate, self.bank.durations[self.clip], self.loop)
        moving = self.fading & ~self.fade_frozen
        self.fade_phase = np.where(moving, advance_phase(self.fade_phase, dt * rate,
                                                         self.bank.durations[self.fade_clip], self.loop),
                                   self.fade_phase)
        self.fade_time = np.where(self.fading & self.playing, self.fade_time + dt, self.fade_time)
        return self.evaluate(orient)

    def evaluate(self, orient: bool = False) -> Frame:
        """Poses of the current state. The returned arrays are the crowd's own buffers, reused by the
        next ``update`` / ``evaluate`` (no allocation per frame): copy what you keep."""
        if self.backend == "gpu":
            return self._evaluate_gpu(orient)
        buf = self._buffers()
        b = self.bank.sample(self.clip, self.times, loop=False, out=buf["pose"])
        act = np.nonzero(self.fading)[0]
        k = len(act)
        if k:
            ta = phase_to_time(self.fade_phase[act], self.bank.durations[self.fade_clip[act]], self.loop)
            a = self.bank.sample(self.fade_clip[act], ta, loop=False, out=_head(buf["a"], k))
            bb = _head(buf["b"], k)
            for dst, src in zip(bb, b):
                np.take(src, act, axis=0, out=dst)
            f = self.blend_factor[act]
            mixed = blend2(a, bb, f, out=a)          # element-wise, so in place is safe
            for dst, src in zip(b, mixed):
                dst[act] = src
            self.fading[act] = f < 1.0
        world = pose_to_world(self.skeleton, b, out=buf["world"])
        return Frame(b, world, skinning_matrices(self.skeleton, world, out=buf["skinning"]),
                     orient_bones(self.skeleton, world) if orient else None)

    def _buffers(self):
        if self._buf is None:
            N, J = self.n, self.skeleton.num_joints
            pose = lambda: Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32),
                                np.empty((N, J, 3), np.float32))
            self._buf = {"pose": pose(), "a": pose(), "b": pose(), "world": np.empty((N, J, 4, 4), np.float32),
                         "skinning": np.empty((N, J, 4, 4), np.float32)}
        return self._buf

    def _evaluate_gpu(self, orient):
        from ..gpu.pipeline import GpuPipeline, run_crowd
        if self._gpu is None:
            self._gpu = GpuPipeline(self.skeleton, self.bank)
        p = run_crowd(self._gpu, self, orient=orient)
        frame = Frame(p.read_local(), p.read_world().copy(), p.read_skinning().copy(),
                      p.read_bones().copy() if orient else None)
        self.fading &= self.blend_factor < 1.0
        return frame


def _head(pose, k):
    return Pose(pose.translations[:k], pose.rotations[:k], pose.scales[:k])
