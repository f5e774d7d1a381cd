"""The design's Time Controller: holds the current time; play, pause, reverse, faster/slower, loop.

Time is kept as an unbounded *phase* (seconds of playback) and mapped onto the clip by the loop
mode, so reversing, ping-pong and wrapping are one formula shared by the scalar controller and the
batched crowd (``advance_phase`` / ``phase_to_time`` take arrays).
"""
from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from ..errors import TimeError, DataError


class LoopMode(IntEnum):
    REPEAT = 0      # wrap to the start (three.js LoopRepeat)
    ONCE = 1        # stop at the end and hold the last frame (LoopOnce + clampWhenFinished)
    PING_PONG = 2   # play forward, then backward (LoopPingPong)

    @classmethod
    def parse(cls, v):
        """A loop mode from a member, its int (0 repeat, 1 once, 2 ping-pong) or a name in any case,
        with or without a separator: "repeat", "once", "pingpong" (the CLI's and ``bake``'s spelling),
        "ping_pong", "ping-pong", "PingPong", "ping pong"."""
        if isinstance(v, cls):
            return v
        if isinstance(v, (bool, np.bool_)):
            raise DataError(f"unknown loop mode {v!r} ({_LOOP_NAMES})")
        if isinstance(v, (int, np.integer)):
            try:
                return cls(int(v))
            except ValueError:
                raise DataError(f"unknown loop mode {v!r} ({_LOOP_NAMES})") from None
        if isinstance(v, str):
            key = "".join(ch for ch in v.lower() if ch not in "-_ ")
            mode = {"repeat": cls.REPEAT, "once": cls.ONCE, "pingpong": cls.PING_PONG}.get(key)
            if mode is None and key.isdigit():
                return cls.parse(int(key))
            if mode is not None:
                return mode
        raise DataError(f"unknown loop mode {v!r} ({_LOOP_NAMES})")


_LOOP_NAMES = "repeat, once, pingpong (also ping_pong, ping-pong), or a LoopMode / its int 0, 1, 2"


_REPEAT, _ONCE, _PING_PONG = 0, 1, 2     # LoopMode values, as plain ints for the per-frame path


def advance_phase(phase, delta, duration, mode):
    """Phase after adding ``delta``; ONCE clamps the phase itself so reversing acts at once."""
    p = np.asarray(phase, np.float64) + delta
    if np.ndim(mode) == 0:                     # one mode for all (the usual case): no per-item select
        return np.minimum(np.maximum(p, 0.0), np.maximum(duration, 0.0)) if int(mode) == _ONCE else p
    return np.where(np.asarray(mode) == _ONCE, np.minimum(np.maximum(p, 0.0), np.maximum(duration, 0.0)), p)


def phase_to_time(phase, duration, mode):
    """Clip-local time in [0, duration] for a phase under a loop mode (broadcasts)."""
    p = np.asarray(phase, np.float64)
    d = np.asarray(duration, np.float64)
    safe = np.where(d > 0, d, 1.0)

    def repeat():
        return np.mod(p, safe)

    def once():
        return np.minimum(np.maximum(p, 0.0), np.maximum(d, 0.0))

    def ping_pong():
        m2 = np.mod(p, 2 * safe)
        return np.where(m2 <= safe, m2, 2 * safe - m2)

    if np.ndim(mode) == 0:
        t = (repeat, once, ping_pong)[int(mode)]()
    else:
        mode = np.asarray(mode)
        t = np.where(mode == _REPEAT, repeat(), np.where(mode == _ONCE, once(), ping_pong()))
    return np.where(d > 0, t, 0.0)


def _finite(x, what):
    try:
        xf = float(x)
    except (TypeError, ValueError):
        raise TimeError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(xf):
        raise TimeError(f"{what} must be finite, got {xf}")
    return xf


class PlaybackControls:
    """The design's keys, over a controller's ``playing``, ``direction`` (+1 / -1), ``speed`` and
    ``set_speed``: shared by :class:`TimeController` and the animator's layer controllers."""

    SPEED_STEP = 1.5

    def play(self):
        """Resume playback at the current speed."""
        self.playing = True

    def pause(self):
        """Stop advancing (the speed is kept)."""
        self.playing = False

    def toggle(self):
        """Play if paused, pause if playing."""
        self.playing = not self.playing

    def reverse(self):
        """Flip the playback direction."""
        self.direction = -self.direction

    def faster(self, factor: float | None = None):
        """Multiply the speed by ``factor`` (default the controller's speed step)."""
        self.set_speed(self.speed * (factor or self.SPEED_STEP))

    def slower(self, factor: float | None = None):
        """Divide the speed by ``factor`` (default the controller's speed step)."""
        self.set_speed(self.speed / (factor or self.SPEED_STEP))


class TimeController(PlaybackControls):
    """Playback time of one clip instance.

    ``speed`` is the user's value and survives pause; ``direction`` is +1 or -1 (reverse);
    the effective rate is ``speed * direction`` while playing and 0 while paused.
    """

    def __init__(self, duration: float, loop=LoopMode.REPEAT, speed: float = 1.0, playing: bool = True,
                 time: float = 0.0):
        self.duration = _finite(duration, "duration")
        if self.duration < 0:
            raise TimeError(f"duration must be >= 0, got {self.duration}")
        self.loop = LoopMode.parse(loop)
        self.speed = speed
        self.direction = 1
        self.playing = bool(playing)
        self.phase = _finite(time, "time")

    # -- state
    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, v):
        self._speed = _finite(v, "speed")

    @property
    def direction(self) -> int:
        """+1 forward, -1 reversed (any finite number is taken by its sign, as the animator does)."""
        return self._direction

    @direction.setter
    def direction(self, v):
        self._direction = 1 if _finite(v, "direction") >= 0 else -1

    @property
    def time(self) -> float:
        return float(phase_to_time(self.phase, self.duration, self.loop))

    @property
    def rate(self) -> float:
        return self.speed * self.direction if self.playing else 0.0

    @property
    def finished(self) -> bool:
        """A ``ONCE`` clip at its end in the direction it plays (the sign of speed × direction,
        so a negative speed finishes at 0 as ``reverse()`` does; three.js's LoopOnce)."""
        forward = self.speed * self.direction >= 0
        return self.loop == LoopMode.ONCE and (self.phase >= self.duration if forward else self.phase <= 0)

    def set_speed(self, speed: float):
        """Set the speed (a finite factor: 1 = real time, 0 stands still)."""
        self.speed = speed

    def seek(self, t: float):
        """Jump to clip time ``t`` in seconds (mapped into the clip by the loop mode)."""
        self.phase = float(advance_phase(0.0, _finite(t, "seek time"), self.duration, self.loop))

    def update(self, dt: float) -> float:
        """Advance by ``dt`` seconds of wall time; returns the new clip-local time."""
        dt = _finite(dt, "time step dt")
        self.phase = float(advance_phase(self.phase, dt * self.rate, self.duration, self.loop))
        return self.time

    def __repr__(self):
        return (f"TimeController(time={self.time:.3f}, duration={self.duration:.3f}, speed={self.speed:g}, "
                f"direction={self.direction:+d}, playing={self.playing}, loop={self.loop.name})")


class Playlist:
    """The design's linked list of clips: a current index with next / previous that wrap."""

    def __init__(self, names):
        self.names = list(names)
        if not self.names:
            raise DataError("a playlist needs at least one clip")
        self.index = 0

    @property
    def current(self) -> str:
        return self.names[self.index]

    def next(self) -> str:
        self.index = (self.index + 1) % len(self.names)
        return self.current

    def previous(self) -> str:
        self.index = (self.index - 1) % len(self.names)
        return self.current

    def select(self, name) -> str:
        """Make the clip chosen by name or index current (see :func:`skelanim.clip.clip_index`)."""
        from ..clip import clip_index
        self.index = clip_index(self.names, name)
        return self.current
