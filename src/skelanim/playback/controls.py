"""Input checks of the layer stack and the Time Controller's per-character controls.

Everything a caller hands the stack is checked where it is given, before anything changes: layer
weights in [0, 1], times and time scales finite, fade durations finite and >= 0, one value or one per
character, and a crowd that fits the machine's memory. :class:`Controls` holds the design's Time
Controller controls of N characters, ``speed``, ``direction`` (+1 / -1) and ``playing``, as
validated (N,) arrays (see its comment).
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import DataError, TimeError


def _per_character(value, shape, what):
    """``value`` broadcast to ``shape`` (one per character), or a DataError naming ``what``."""
    try:
        return np.broadcast_to(value, shape).copy()
    except ValueError:
        raise DataError(f"{what}: one value or one per character ({shape[0]}), got shape {np.shape(value)}") from None


CROWD_BYTES_PER_JOINT = 192       # a character's pose, world and skinning matrices per joint, at least


def check_crowd_memory(n, J):
    """A DataError, before anything is allocated, when n characters of J joints cannot fit in this
    machine's memory (``Crowd(n=10**12)`` was a bare MemoryError, or a machine swapping)."""
    need = n * max(J, 1) * CROWD_BYTES_PER_JOINT
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        have = None
    if have and need > have:
        raise DataError(f"{n} characters of {J} joints need at least {need / 2**30:.1f} GiB; this machine has "
                        f"{have / 2**30:.1f} GiB")


def check_layer_weight(weight, what="layer weight"):
    """``weight`` (a number or an array) as float64, or a DataError naming the value when it is not
    a finite number in [0, 1] (NaN included) -- before anything of the stack is changed."""
    try:
        w = np.asarray(weight, np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{what} {weight!r} is not a number in [0, 1]") from None
    bad = ~(np.isfinite(w) & (w >= 0.0) & (w <= 1.0))
    if bad.any():
        v = w[bad].flat[0] if w.ndim else float(w)
        raise DataError(f"{what} {float(v)!r} is not in [0, 1]" + (f" (one of {w.size} values)" if w.ndim and w.size > 1 else ""))
    return w


def check_finite_time(value, what, shape=None):
    """``value`` as float64 (broadcast to ``shape`` when given), or a TimeError naming ``what`` when
    it is not a number or not finite (NaN, inf) -- for the caller to check before it changes anything."""
    if isinstance(value, (str, bytes)):
        raise TimeError(f"{what} must be a number, got {value!r}")
    try:
        v = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise TimeError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(v).all():
        bad = v[~np.isfinite(v)].flat[0] if v.ndim else float(v)
        raise TimeError(f"{what} must be finite, got {float(bad)}" + (f" (one of {v.size} values)" if v.size > 1 else ""))
    if shape is not None:
        try:
            v = np.broadcast_to(v, shape)
        except ValueError:
            raise DataError(f"{what}: one value or one per character chosen ({shape[0]}), got shape {v.shape}") from None
    return v


def check_duration(value, what, shape=None):
    """:func:`check_finite_time` of a fade duration, which must also be >= 0 (a TimeError naming it)."""
    d = check_finite_time(value, what, shape)
    if (d < 0).any():
        raise TimeError(f"{what} must be >= 0, got {float(d.min())}")
    return d


def _first(idx, k=8):
    """Indices (an int array) as a short list for a message."""
    idx = [int(i) for i in np.asarray(idx).ravel()]
    return ", ".join(map(str, idx[:k])) + (f", ... ({len(idx)} in all)" if len(idx) > k else "")


class Controls:
    """The Time Controller's controls of ``self.n`` characters (a mixin of the layer schedule)."""

    # ------------------------------------------------------------------ the Time Controller's controls
    # speed / direction / playing are (N,) arrays, one value per character, read and written in
    # place (``crowd.speed[3] = 2``, ``crowd.playing[:10] = False``, ``crowd.direction *= -1``) or
    # assigned whole (``crowd.speed = 1.5``: one for all, or N values; the stack keeps a copy).
    # A whole assignment is checked at once (length, finite speed, direction +1 / -1, playing
    # booleans); an in-place write by the next ``advance`` before it changes anything (the compiled
    # advance checks each character as it goes; the NumPy path, two reductions over N), so a bad
    # value names itself and the state stays good.
    @property
    def speed(self) -> np.ndarray:
        """Playback speed per character (N,) float64: 1 = real time, 0 stands still, negative plays
        backwards (as ``direction`` -1 does); finite."""
        return self._speed

    @speed.setter
    def speed(self, value):
        self._speed = self._control("speed", value)

    @property
    def direction(self) -> np.ndarray:
        """Playback direction per character (N,) float64: +1 forward, -1 reversed."""
        return self._direction

    @direction.setter
    def direction(self, value):
        self._direction = self._control("direction", value)

    @property
    def playing(self) -> np.ndarray:
        """Whether each character plays (N,) bool; a paused one keeps its speed, times and fades."""
        return self._playing

    @playing.setter
    def playing(self, value):
        self._playing = self._control("playing", value)

    def _control(self, name, value):
        """``value`` as the (N,) array of control ``name`` (a copy), or the error that says why not."""
        what = f"{type(self).__name__}.{name}"
        if name == "playing":
            a = np.asarray(value)
            if a.dtype != bool and not (a.dtype.kind in "iuf" and np.isin(a, (0, 1)).all()):
                raise DataError(f"{what}: True / False per character, got {value!r}"[:300])
            a = a.astype(bool)
        elif name == "speed":
            a = check_finite_time(value, what)
        else:
            try:
                a = np.asarray(value, np.float64)
            except (TypeError, ValueError):
                raise DataError(f"{what}: +1 or -1 per character, got {value!r}"[:300]) from None
        if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != self.n):
            got = f"{a.shape[0]} values" if a.ndim == 1 else f"shape {a.shape}"
            raise DataError(f"{what}: one value for every character or one per character ({self.n}), got {got}")
        a = np.array(np.broadcast_to(a, (self.n,)), a.dtype)         # a C-contiguous copy the stack owns
        if name == "direction" and not (np.abs(a) == 1.0).all():
            bad = np.nonzero(np.abs(a) != 1.0)[0]
            raise DataError(f"{what}: +1 or -1 per character, got {float(a[bad[0]])} (characters {_first(bad)})")
        return a

    def _check_controls(self):
        """Refuse (before anything changes) what an in-place write left in ``speed`` / ``direction``:
        not finite, not ±1. Two reductions over N; the messages are built only on failure."""
        s, d = self._speed, self._direction
        if np.isfinite(s).all() and (np.abs(d) == 1.0).all():
            return
        name = type(self).__name__
        bad = np.nonzero(~np.isfinite(s))[0]
        if len(bad):
            raise TimeError(f"{name}.speed must be finite: {s[bad[0]]} for characters {_first(bad)} (nothing was "
                            f"advanced; set a finite speed there)")
        bad = np.nonzero(np.abs(d) != 1.0)[0]
        raise DataError(f"{name}.direction is +1 or -1 per character: {d[bad[0]]} for characters {_first(bad)} "
                        f"(nothing was advanced)")
