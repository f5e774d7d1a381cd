"""One character: skeleton + clips + time controllers, with the design's cross-fades.

``Animator.update(dt)`` advances time, evaluates the (possibly blending) pose and returns a
:class:`Frame` with the local pose, world matrices, skinning matrices and bone orientations.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..clip import ClipBank
from ..errors import TimeError
from ..runtime import blend2, pose_to_world, orient_bones, skinning_matrices, Pose
from .time_controller import LoopMode, TimeController, Playlist


@dataclass
class Frame:
    pose: Pose              # (N, J) local TRS
    world: np.ndarray       # (N, J, 4, 4)
    skinning: np.ndarray    # (N, J, 4, 4) = world @ inverse bind
    bones: np.ndarray | None  # (N, J, 4, 4) pyramid transforms, or None when not asked


class CrossFade:
    """A scheduled blend from clip A to clip B.

    ``frozen=True`` is the design's frozen transition: A stops at its pose at the switch while B
    plays from its start. ``frozen=False`` is the ordinary cross-fade: both keep playing. The factor
    tₛ = (t − t_start) / (t_end − t_start) comes from its own time controller (default 0 → 1 s).
    """

    def __init__(self, from_clip: int, from_controller: TimeController, to_clip: int,
                 duration: float = 1.0, frozen: bool = True, t_start: float = 0.0):
        if not np.isfinite(duration) or duration < 0:
            raise TimeError(f"cross-fade duration must be finite and >= 0, got {duration}")
        self.from_clip = from_clip
        self.from_controller = from_controller
        self.to_clip = to_clip
        self.frozen = frozen
        self.t_start = float(t_start)
        self.t_end = float(t_start + duration)
        self.controller = TimeController(self.t_end, loop=LoopMode.ONCE, time=t_start)

    @property
    def factor(self) -> float:
        span = self.t_end - self.t_start
        if span <= 0:
            return 1.0
        return float(np.clip((self.controller.time - self.t_start) / span, 0.0, 1.0))

    @property
    def done(self) -> bool:
        return self.factor >= 1.0


class Animator:
    def __init__(self, skeleton, clips, loop=LoopMode.REPEAT, clip: str | int | None = None):
        self.skeleton = skeleton
        self.bank = clips if isinstance(clips, ClipBank) else ClipBank(clips)
        self.loop = LoopMode.parse(loop)
        from ..runtime import _kernels
        _kernels.warm_async()      # Numba loads in the background; the first updates use NumPy meanwhile
        self.playlist = Playlist(self.bank.names)
        if clip is not None:
            self.playlist.index = self.bank.index(clip)
        self.controller = self._controller(self.playlist.index)
        self.fade: CrossFade | None = None
        self._cursors = (np.zeros(1, np.int64), np.zeros(1, np.int64))

    def _controller(self, idx, like: TimeController | None = None):
        c = TimeController(self.bank.durations[idx], loop=self.loop)
        if like is not None:
            c.speed, c.direction, c.playing = like.speed, like.direction, like.playing
        return c

    @property
    def clip_index(self) -> int:
        return self.playlist.index

    @property
    def clip_name(self) -> str:
        return self.playlist.current

    # -- the design's keys
    def crossfade_to(self, clip: str | int | None = None, duration: float = 1.0, frozen: bool = True):
        """Start a cross-fade to ``clip`` (a name, or an index that wraps; default: the next clip of the
        playlist) lasting ``duration`` seconds; ``frozen=True`` holds the old clip at its current pose.
        Returns the new clip's name."""
        if self.fade is not None:  # finish the running fade first: jump to its target
            self.fade = None
        src = self.playlist.index
        if clip is None:
            self.playlist.next()
        elif isinstance(clip, (int, np.integer)) and not isinstance(clip, bool):
            self.playlist.index = int(clip) % len(self.bank)      # an index wraps (the viewer's next/previous)
        else:
            self.playlist.index = self.bank.index(clip)
        old = self.controller
        self.controller = self._controller(self.playlist.index, like=old)
        self.fade = CrossFade(src, old, self.playlist.index, duration, frozen)
        if duration <= 0:
            self.fade = None
        return self.clip_name

    def status(self) -> dict:
        c = self.controller
        return {"clip": self.clip_name, "time": c.time, "speed": c.speed, "direction": c.direction,
                "playing": c.playing, "blending": self.fade is not None,
                "blend_factor": self.fade.factor if self.fade else None,
                "from_clip": self.bank.names[self.fade.from_clip] if self.fade else None}

    # -- per frame
    def update(self, dt: float, orient: bool = True) -> Frame:
        c = self.controller
        if not np.isfinite(dt):
            raise TimeError(f"time step dt must be finite, got {dt}")
        c.update(dt)
        if self.fade is not None:
            f = self.fade
            if not f.frozen:
                f.from_controller.update(dt)
            if c.playing:
                f.controller.update(dt)
        return self.evaluate(orient=orient)

    def _sample(self, idx, t, slot):
        """One clip at one time; a compressed clip is sampled from its packed streams, with a key
        cursor per layer (slot 0 the current clip, 1 the one faded from)."""
        src = self.bank.sources[idx]
        if src is not self.bank.clips[idx]:
            return src.sample([t], loop=False, cursor=self._cursors[slot])
        return self.bank.sample([idx], [t], loop=False)

    def evaluate(self, orient: bool = True) -> Frame:
        b = self._sample(self.clip_index, self.controller.time, 0)
        if self.fade is not None:
            f = self.fade
            a = self._sample(f.from_clip, f.from_controller.time, 1)
            pose = blend2(a, b, f.factor)
            if f.done:
                self.fade = None
        else:
            pose = b
        world = pose_to_world(self.skeleton, pose)
        return Frame(pose, world, skinning_matrices(self.skeleton, world),
                     orient_bones(self.skeleton, world) if orient else None)
