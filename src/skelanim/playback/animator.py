"""One character: a :class:`~skelanim.playback.layers.LayerStack` of one, with the scalar API.

``Animator.update(dt)`` advances time, evaluates the (possibly blending) pose and returns a
:class:`Frame` with the local pose, world matrices, skinning matrices and bone orientations.
``Animator.controller`` is the design's Time Controller of the character: its play / pause /
reverse / speed act on every layer, the clip faded from included (as in :class:`Crowd`: one
implementation). Compressed clips are sampled straight from their packed streams.
"""
from __future__ import annotations

import numpy as np

from ..errors import TimeError
from ..runtime import Pose
from .frame import Frame  # noqa: F401  (playback.animator.Frame, as before)
from .layers import LayerStack, BASE
from .time_controller import (LoopMode, PlaybackControls, Playlist, TimeController, _finite, advance_phase,
                              phase_to_time)


class LayerController(PlaybackControls):
    """A Time Controller view of one character's layer (default: its base clip) in a stack.

    ``time`` / ``phase`` / ``duration`` / ``loop`` are the layer's; ``speed`` / ``direction`` /
    ``playing`` and the controls are the character's and act on all of its layers."""

    def __init__(self, stack: LayerStack, char: int = 0, slot: int | None = None):
        self._s, self._n, self._slot = stack, char, slot

    @property
    def slot(self) -> int:
        return int(self._s.primary[self._n]) if self._slot is None else self._slot

    # -- the layer
    @property
    def phase(self) -> float:
        return float(self._s.phases[self._n, self.slot])

    @property
    def duration(self) -> float:
        return float(self._s.bank.durations[max(self._s.clip_ids[self._n, self.slot], 0)])

    @property
    def loop(self) -> LoopMode:
        return LoopMode(int(self._s.loops[self._n, self.slot]))

    @loop.setter
    def loop(self, mode):
        self._s.loops[self._n, self.slot] = int(LoopMode.parse(mode))

    @property
    def time(self) -> float:
        return float(phase_to_time(self.phase, self.duration, int(self.loop)))

    def seek(self, t: float):
        self._s.phases[self._n, self.slot] = float(advance_phase(0.0, _finite(t, "seek time"), self.duration, int(self.loop)))
        self._s._phase_set(self._n, self.slot)

    @property
    def finished(self) -> bool:
        forward = self._s.speed[self._n] * self._s.direction[self._n] >= 0
        return self.loop == LoopMode.ONCE and (self.phase >= self.duration if forward else self.phase <= 0)

    # -- the character's controls
    @property
    def speed(self) -> float:
        return float(self._s.speed[self._n])

    @speed.setter
    def speed(self, v):
        self.set_speed(v)

    @property
    def direction(self) -> int:
        return int(self._s.direction[self._n])

    @direction.setter
    def direction(self, v):
        self._s.direction[self._n] = 1 if _finite(v, "direction") >= 0 else -1

    @property
    def playing(self) -> bool:
        return bool(self._s.playing[self._n])

    @playing.setter
    def playing(self, v):
        self._s.playing[self._n] = bool(v)

    @property
    def rate(self) -> float:
        return self.speed * self.direction if self.playing else 0.0

    def set_speed(self, speed: float):
        self._s.speed[self._n] = _finite(speed, "speed")

    def __repr__(self):
        return (f"LayerController(time={self.time:.3f}, duration={self.duration:.3f}, speed={self.speed:g}, "
                f"direction={self.direction:+d}, playing={self.playing}, loop={self.loop.name})")


class CrossFade:
    """A running cross-fade of an :class:`Animator` (a view of its two base layers).

    ``frozen=True`` is the design's frozen transition: A stops at its pose at the switch while B
    plays from its start. ``frozen=False`` is the ordinary cross-fade: both keep playing (at the
    character's rate). ``factor`` is the fade's progress t = (fade clock) / duration in [0, 1]."""

    def __init__(self, stack: LayerStack, slot_from: int, slot_to: int):
        self._s, self._from, self._to = stack, slot_from, slot_to
        self.from_controller = LayerController(stack, 0, slot_from)

    @property
    def from_clip(self) -> int:
        return int(self._s.clip_ids[0, self._from])

    @property
    def to_clip(self) -> int:
        return int(self._s.clip_ids[0, self._to])

    @property
    def frozen(self) -> bool:
        return bool(self._s.frozen[0, self._from])

    @property
    def factor(self) -> float:
        return float(self._s.progress[0, self._to])

    @property
    def done(self) -> bool:
        return self.factor >= 1.0


class Animator:
    """One character: a skeleton, its clips and a time controller, with the design's cross-fades,
    root motion and optional user layers (a one-character :class:`LayerStack`).

    ``clips``: Clip objects (or a ClipBank) of ``skeleton``; ``clip``: the first clip, by name or index;
    ``loop``: a :class:`LoopMode`. ``update(dt)`` advances time by ``dt`` seconds and returns a
    :class:`Frame` whose arrays have N = 1: pose (1, J) TRS, world and skinning matrices (1, J, 4, 4)."""
    def __init__(self, skeleton, clips, loop=LoopMode.REPEAT, clip: str | int | None = None, root_motion="keep",
                 root=None, up="Y", motions=None, playlist=None, morph_defaults=None, root_axes=None, root_yaw=True):
        """``root_motion``: keep / extract / apply (see :class:`Crowd`); ``motions``: root-motion
        tracks for clips already in place (:class:`~skelanim.runtime.root_motion.RootMotion`);
        ``playlist``: the clip names C / ``crossfade_to()`` cycle through (default all; other clips,
        e.g. additive ones, are for layers); ``morph_defaults`` (W,): the meshes' default morph
        weights (``Asset.morph_defaults()``)."""
        self.stack = LayerStack(skeleton, clips, 1, loop=loop, streams=True, root_motion=root_motion, root=root,
                                up=up, motions=motions, morph_defaults=morph_defaults, root_axes=root_axes,
                                root_yaw=root_yaw)
        self.skeleton = skeleton
        self.playlist = Playlist(playlist or self.bank.names)
        for nm in self.playlist.names:
            self.bank.index(nm)
        if clip is not None:     # a name or an index of the playlist (-1 = the last; out of range is said)
            self.playlist.select(int(clip) if isinstance(clip, (int, np.integer)) else clip)
        self.stack.clip_ids[0, 0] = self.bank.index(self.playlist.current)
        self.controller = LayerController(self.stack, 0)

    @property
    def bank(self):
        return self.stack.bank

    @property
    def root_motion(self) -> str:
        return self.stack.root_motion

    def set_root_motion(self, mode):
        """keep / extract / apply, switched on the fly (times and world transform kept)."""
        self.stack.set_root_motion(mode)

    @property
    def loop(self) -> LoopMode:
        return self.stack.loop

    @loop.setter
    def loop(self, mode):
        self.stack.loop = mode

    @property
    def clip_index(self) -> int:
        return int(self.stack.clip_ids[0, self.stack.primary[0]])

    @property
    def clip_name(self) -> str:
        return self.bank.names[self.clip_index]

    @property
    def fade(self) -> CrossFade | None:
        """The running cross-fade, or None."""
        s = self.stack
        p = int(s.primary[0])
        other = np.nonzero((s.role[0] == BASE) & (s.clip_ids[0] >= 0) & (np.arange(s.num_slots) != p))[0]
        return CrossFade(s, int(other[0]), p) if len(other) else None

    # -- the design's keys
    def crossfade_to(self, clip: str | int | None = None, duration: float = 1.0, frozen: bool = True):
        """Start a cross-fade to ``clip`` (default: the next clip of the playlist), which starts at its
        time 0 (``LayerStack.crossfade_to``)."""
        if clip is None:
            self.playlist.next()
        else:              # a name or an index (out of range is said, as everywhere; -1 = the last)
            self.playlist.select(int(clip) if isinstance(clip, (int, np.integer)) else clip)
        self.stack.crossfade_to([0], self.bank.index(self.playlist.current), duration, frozen)
        return self.clip_name

    # -- layers (see LayerStack): slots of this one character
    def add_layer(self, clip, weight=1.0, mode="override", mask=None, time=0.0, time_scale=1.0, loop=None,
                  fade_in=0.0) -> int:
        """Add a user layer (see :meth:`LayerStack.add_layer`): ``clip`` by name or index, ``weight``
        in [0, 1] (else a DataError naming it), ``mode`` "override" or "additive", ``mask`` (J,) joint weights, ``time`` and
        ``fade_in`` in seconds. Returns the layer's slot."""
        return int(self.stack.add_layer(clip, [0], weight, mode, mask, time, time_scale, loop, fade_in)[0])

    def add_blend_space(self, space, param, weight=1.0, fade_in=0.0, mask=None) -> int:
        """A phase-synchronized blend space (see :class:`~skelanim.playback.blend_space.BlendSpace`);
        returns its group id for :meth:`set_blend_param`."""
        return self.stack.add_blend_space(space, param, [0], weight, fade_in, mask)

    def set_blend_param(self, group: int, param):
        """The blend parameter of blend-space ``group`` for this character (a scalar or a 2-vector)."""
        self.stack.set_blend_param(group, param, [0])

    @property
    def events(self):
        """Events crossed by the last update: [(clip, event, times crossed)] (see ``set_tracks``)."""
        return [(c, e, k) for _, _, c, e, k in self.stack.fired]

    def set_tracks(self, tracks):
        """{clip name: ClipTracks} (``asset.tracks``): events fire in ``events``, curves in ``curve``."""
        self.stack.set_tracks(tracks)

    def curve(self, name: str) -> float:
        """User curve ``name`` of this character (see :meth:`LayerStack.curve`; NaN where no layer has it)."""
        return float(self.stack.curve(name)[0])

    def set_weight(self, slot: int, weight: float, duration: float = 0.0):
        """Move layer ``slot``'s weight to ``weight`` (in [0, 1], else a DataError) over ``duration`` seconds."""
        self.stack.set_weight(slot, weight, [0], duration)

    def remove_layer(self, slot: int, fade_out: float = 0.0):
        """Remove layer ``slot`` after fading it out over ``fade_out`` seconds."""
        self.stack.remove_layer(slot, [0], fade_out)

    def layer(self, slot: int) -> LayerController:
        """The time controls (seek, speed, play/pause, loop) of layer ``slot``."""
        return LayerController(self.stack, 0, int(self.stack._slot_ids(slot, np.arange(1), "layer")[0]))

    def status(self) -> dict:
        """Clip name, time (s), speed, direction, playing, and the running cross-fade (factor, from clip)."""
        c = self.controller
        f = self.fade
        return {"clip": self.clip_name, "time": c.time, "speed": c.speed, "direction": c.direction,
                "playing": c.playing, "blending": f is not None,
                "blend_factor": f.factor if f else None,
                "from_clip": self.bank.names[f.from_clip] if f else None}

    # -- per frame
    def update(self, dt: float, orient: bool = True) -> Frame:
        """Advance by ``dt`` seconds (finite; negative plays back) and evaluate: a :class:`Frame`
        with pose (1, J), world, skinning and (``orient``) bone matrices (1, J, 4, 4). Unlike
        :meth:`Crowd.update <skelanim.playback.Crowd.update>` (``orient=False``, the crowd's own
        buffers), it computes the bone matrices by default and returns fresh arrays: frames kept
        from earlier updates stay as they were."""
        self.stack.advance(dt)
        return self.evaluate(orient=orient)

    def evaluate(self, orient: bool = True) -> Frame:
        """The :class:`Frame` of the current state, without advancing time (fresh arrays)."""
        f = self.stack.evaluate(orient)
        return Frame(Pose(*(x.copy() for x in f.pose)), f.world.copy(), f.skinning.copy(), f.bones, f.root,
                     None if f.morph_weights is None else f.morph_weights.copy())
