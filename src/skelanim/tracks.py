"""Timed events and float user tracks of a clip (a footstep at 0.4 s; a curve a game reads).

``ClipTracks(clip)`` holds events (time in clip-local seconds, name) and named piecewise-linear
float curves (key times, values; held flat before the first and after the last key). They are
edited from Python (``add_event``, ``remove_events``, ``set_curve``), kept in an asset's ``tracks``
dict (clip name → ClipTracks) and stored in the package as one TRAK chunk per clip (see
docs/format.md). Playback fires each event exactly once per crossing (see
:func:`crossings`), also when one update skips over it, wraps a loop or plays in reverse.
"""
from __future__ import annotations

import numpy as np

from .errors import DataError, FormatError

__all__ = ["ClipTracks", "crossings"]


class ClipTracks:
    """Events and curves of the clip named ``clip`` (a name, or a Clip: its name and duration).
    ``duration`` (s), known from a Clip or given, makes ``add_event`` refuse times past the clip's
    end (such an event would never fire, or fire at a loop's wrap); without it the check comes when
    a stack takes the tracks (``set_tracks``)."""

    def __init__(self, clip, events=(), curves=None, duration=None):
        if hasattr(clip, "duration") and hasattr(clip, "name"):
            duration = clip.duration if duration is None else duration
            clip = clip.name
        self.clip = str(clip)
        self.duration = None
        if duration is not None:
            d = _number(duration, f"clip {self.clip!r}: duration")
            if not np.isfinite(d) or d < 0:
                raise DataError(f"clip {self.clip!r}: duration {duration!r} must be finite and >= 0")
            self.duration = d
        self.event_times = np.zeros(0, np.float64)
        self.event_names: list[str] = []
        self.curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for t, name in events:
            self.add_event(t, name)
        for name, (t, v) in (curves or {}).items():
            self.set_curve(name, t, v)

    # -- editing
    def add_event(self, time: float, name: str):
        """An event ``name`` at clip-local ``time`` (s): a number, finite, >= 0 and within the clip
        (when its duration is known)."""
        t = _number(time, f"clip {self.clip!r}: event {name!r}: time")
        if not np.isfinite(t) or t < 0:
            raise DataError(f"clip {self.clip!r}: event {name!r} at {time!r}: times are finite and >= 0")
        if self.duration is not None and t > _end(self.duration):
            raise DataError(f"clip {self.clip!r}: event {name!r} at {t:g} s is past the clip's end "
                            f"({self.duration:g} s): event times lie in [0, duration]")
        k = int(np.searchsorted(self.event_times, t, side="right"))
        self.event_times = np.insert(self.event_times, k, t)
        self.event_names.insert(k, str(name))

    def remove_events(self, name: str) -> int:
        keep = [i for i, n in enumerate(self.event_names) if n != name]
        removed = len(self.event_names) - len(keep)
        self.event_times = self.event_times[keep]
        self.event_names = [self.event_names[i] for i in keep]
        return removed

    @property
    def events(self):
        return list(zip(self.event_times.tolist(), self.event_names))

    def set_curve(self, name: str, times, values):
        t = np.asarray(times, np.float64).reshape(-1)
        v = np.asarray(values, np.float32).reshape(-1)
        if len(t) == 0 or t.shape != v.shape:
            raise DataError(f"clip {self.clip!r}: curve {name!r} needs as many values as key times (>= 1)")
        if not (np.isfinite(t).all() and np.isfinite(v).all()) or (np.diff(t) < 0).any():
            raise DataError(f"clip {self.clip!r}: curve {name!r}: finite values at non-decreasing times")
        self.curves[str(name)] = (t, v)

    def value(self, name: str, times) -> np.ndarray:
        """The curve at clip-local times (array), lerped between keys."""
        if name not in self.curves:
            raise DataError(f"clip {self.clip!r} has no curve {name!r} (have: {', '.join(self.curves) or 'none'})")
        t, v = self.curves[name]
        return np.interp(np.asarray(times, np.float64), t, v).astype(np.float32)

    # -- package chunk
    def to_chunk(self):
        from .package import arrays
        names = list(self.curves)
        counts = np.array([len(self.curves[n][0]) for n in names], np.int64)
        kt = np.concatenate([self.curves[n][0] for n in names]) if names else np.zeros(0)
        kv = np.concatenate([self.curves[n][1] for n in names]) if names else np.zeros(0, np.float32)
        return "TRAK", self.clip, arrays.encode("clip_tracks", {
            "event_times": self.event_times.astype(np.float64), "curve_counts": counts,
            "curve_times": kt.astype(np.float64), "curve_values": kv.astype(np.float32)},
            {"events": self.event_names, "curves": names})

    @classmethod
    def from_payload(cls, clip, payload, where=None):
        from .package import arrays
        meta, a = arrays.decode(payload, "clip_tracks", where)
        try:
            names, cnames = list(meta["events"]), list(meta["curves"])
            et, counts = np.asarray(a["event_times"]), np.asarray(a["curve_counts"])
            kt, kv = np.asarray(a["curve_times"]), np.asarray(a["curve_values"])
        except KeyError as e:
            raise FormatError(f"TRAK chunk {clip!r} lacks {e}", where) from None
        if len(names) != len(et) or len(cnames) != len(counts) or counts.sum() != len(kt) or len(kt) != len(kv) \
                or (counts < 1).any():
            raise FormatError(f"TRAK chunk {clip!r}: event / curve counts do not match their arrays", where)
        try:
            out = cls(clip, zip(et.tolist(), names))
            ends = np.cumsum(counts)
            for n, e, c in zip(cnames, ends, counts):
                out.set_curve(n, kt[e - c:e], kv[e - c:e])
        except DataError as e:
            raise FormatError(f"TRAK chunk {clip!r}: {e}", where) from None
        return out

    def __repr__(self):
        return f"ClipTracks({self.clip!r}, {len(self.event_names)} events, curves {list(self.curves)})"


def _number(x, what) -> float:
    """``x`` as a float, or a DataError naming ``what`` (a string is not taken for a number)."""
    if isinstance(x, (str, bytes)):
        raise DataError(f"{what} {x!r} is not a number (seconds)")
    try:
        return float(x)
    except (TypeError, ValueError):
        raise DataError(f"{what} {x!r} is not a number (seconds)") from None


def _end(duration):
    """The last event time a clip of ``duration`` takes (float rounding of a stored time allowed)."""
    return duration * (1 + 1e-9) + 1e-9


def check_within(tracks, duration):
    """A DataError naming the clip, the event and its time when an event of ``tracks`` lies past
    ``duration`` (what a stack checks when it takes the tracks)."""
    t = tracks.event_times
    if len(t) and t[-1] > _end(duration):
        k = int(np.nonzero(t > _end(duration))[0][0])
        more = len(t) - k - 1
        raise DataError(f"clip {tracks.clip!r}: event {tracks.event_names[k]!r} at {t[k]:g} s is past the clip's end "
                        f"({duration:g} s){f' (and {more} more)' if more else ''}: event times lie in [0, duration]")


def crossings(event_times, old, new, duration, loop, start=None):
    """How many times each event is crossed when a phase goes from ``old`` to ``new`` (arrays (n,)):
    (n, E) counts. Forward, an event at t is crossed at the phases t + k·d in (old, new]; in
    reverse at those in [new, old). Repeat counts every loop skipped; ping-pong crosses t going
    out (t + 2kd) and coming back (2d − t + 2kd); once counts at most one crossing. Playback
    that starts at the clip's start (forward from phase 0: a layer's first update, or after a seek
    to 0) includes it, [0, new]: an event at 0 fired on no once clip, and on a repeating one only at
    its first wrap; not when the phase arrived at 0 on an earlier update (it fired then). (A once clip played back from its end does not fire an event there again: it
    fired on arriving.) ``start`` (n,) bool: where False, a phase leaving 0 forward does not include
    it (it arrived at 0 on an earlier update, firing the event at 0 then)."""
    from .playback.time_controller import LoopMode
    te = np.asarray(event_times, np.float64)[None, :]
    o = np.asarray(old, np.float64)[:, None]
    n = np.asarray(new, np.float64)[:, None]
    d = np.asarray(duration, np.float64).reshape(-1, 1) * np.ones_like(o)
    fwd = n >= o
    mode = int(loop)
    lo, hi = np.minimum(o, n), np.maximum(o, n)

    def count(first, period):
        """#{first + k·period in the half-open interval}: (lo, hi] forward, [lo, hi) backward."""
        p = np.where(period > 0, period, 1.0)
        a = np.where(fwd, np.floor((hi - first) / p) - np.floor((lo - first) / p),
                     np.ceil((hi - first) / p) - np.ceil((lo - first) / p))
        return np.where(period > 0, a, 0.0)

    if mode == int(LoopMode.REPEAT):
        c = count(te, d)
    elif mode == int(LoopMode.PING_PONG):
        c = count(te, 2 * d) + np.where((te > 0) & (te < d), count(2 * d - te, 2 * d), 0.0)
    else:
        inside = np.where(fwd, (lo < te) & (te <= hi), (lo <= te) & (te < hi))
        c = inside.astype(np.float64)
    begin = (o == 0) & (n > o) & (te == 0)         # playing from the clip's start: (0, new] leaves 0 out
    if start is not None:
        begin &= np.asarray(start, bool)[:, None]
    c = c + begin
    return np.maximum(c, 0).astype(np.int64)
