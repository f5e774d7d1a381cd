"""Immutable animation clips and the clip bank that lets N characters sample N clips in one pass.

A clip is a *track set* for every joint: translation (F, J, 3), rotation (F, J, 4) and scale
(F, J, 3) at F keys. Keys are either uniform, at ``fps`` keys per second (clip-local time 0 at key 0,
``duration`` = (F - 1) / fps), or at explicit key ``times`` (F,), non-decreasing, first 0: the
source file's own key times. Two keys at one time are a step (the value jumps there; sampling is
right-continuous, the later key wins at that instant), which is how STEP / constant curves are
kept exactly. Between keys, translation and scale are lerped and rotation slerped.
Dense clips store every key; compressed clips (``skelanim.compress``) implement the same
``ClipLike`` protocol (``sample``, ``to_dense``) from sparse keys.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .console import plural
from .errors import DataError
from .math import qnormalize, hemisphere_align
from .runtime import _kernels

__all__ = ["Clip", "ClipLike", "ClipBank", "wrap_time"]


@runtime_checkable
class ClipLike(Protocol):
    name: str
    fps: float

    @property
    def duration(self) -> float: ...
    @property
    def num_frames(self) -> int: ...
    @property
    def num_joints(self) -> int: ...
    def sample(self, times, loop: bool = False): ...
    def to_dense(self) -> "Clip": ...


def sample_times(times) -> np.ndarray:
    """``times`` (a number or (N,) numbers, seconds) as a float64 array, or a DataError saying what it is."""
    if times is None:                  # np.asarray(None, float) is NaN: said as what it is
        raise DataError("sample times must be numbers (a scalar or (N,) seconds), got None")
    try:
        t = np.asarray(times, np.float64)
    except (TypeError, ValueError):
        raise DataError(f"sample times must be numbers (a scalar or (N,) seconds), got {type(times).__name__}") from None
    if t.ndim > 1:
        raise DataError(f"sample times must be a scalar or (N,) seconds, got shape {t.shape}")
    return t


def wrap_time(t, duration, loop=True):
    """Map clip-local times onto [0, duration]: modulo when looping, clamp otherwise."""
    t = np.asarray(t, np.float64)
    d = np.asarray(duration, np.float64)
    if not loop:
        return np.minimum(np.maximum(t, 0.0), np.maximum(d, 0.0))
    safe = np.where(d > 0, d, 1.0)
    return np.where(d > 0, np.mod(t, safe), 0.0)


def _rows_plain(t, r, s):
    """True when the rows certainly pass ``Clip``'s checks unchanged (one compiled pass, when the
    kernels are already loaded: building a clip never loads Numba); False: the NumPy checks decide."""
    from .runtime import _kernels
    return r.size >= 4096 and _kernels.ready() and _kernels.clip_rows_plain(t, r, s)


MIN_FPS, MAX_FPS = 1e-3, 1e6       # frames per second a clip may have (a key every 1000 s .. 1 µs)


@dataclass(frozen=True, eq=False)
class Clip:
    """Dense clip: every joint's TRS at every frame."""

    name: str
    fps: float
    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray
    times: np.ndarray | None = None     # (F,) float64 key times in seconds, or None for uniform keys
    # morph target weights at the same keys (lerped): (F, W), columns in Asset.morph_slices() order;
    # None when the clip does not animate them (the meshes' default weights hold)
    morph_weights: np.ndarray | None = None

    def __repr__(self):
        keys = (f"{self.num_frames} frames at {self.fps:g} fps" if self.times is None
                else f"{self.num_frames} keys at the source's times")
        mw = f", {self.morph_weights.shape[1]} morph weights" if self.morph_weights is not None else ""
        return f"Clip({self.name!r}, {self.num_joints} joints, {self.duration:.3f} s, {keys}{mw})"

    def __post_init__(self):
        t = np.ascontiguousarray(self.translations, np.float32)
        r = np.ascontiguousarray(self.rotations, np.float32)
        s = np.ascontiguousarray(self.scales, np.float32)
        if t.ndim != 3 or t.shape[-1] != 3 or t.shape[0] < 1:
            raise DataError(f"clip {self.name!r}: translations have shape {t.shape}, expected (F, J, 3)")
        F, J = t.shape[:2]
        if r.shape != (F, J, 4) or s.shape != (F, J, 3):
            raise DataError(f"clip {self.name!r}: rotations {r.shape} / scales {s.shape} do not match ({F}, {J})")
        try:
            rate = float(self.fps)
        except (TypeError, ValueError, OverflowError):
            raise DataError(f"clip {self.name!r}: frame rate {str(self.fps)[:40]!r} is not a number") from None
        if not (np.isfinite(rate) and rate > 0):
            raise DataError(f"clip {self.name!r}: frame rate {self.fps!r} is not a positive number")
        if not MIN_FPS <= rate <= MAX_FPS:     # 1e-300 fps gave clips of 1e300 s, and GLBs with Infinity
            raise DataError(f"clip {self.name!r}: frame rate {rate:g} fps is outside {MIN_FPS:g} to {MAX_FPS:g}")
        if not _rows_plain(t, r, s):
            r = self._checked_rotations(t, r, s)
        object.__setattr__(self, "translations", t)
        object.__setattr__(self, "rotations", np.ascontiguousarray(r, np.float32))
        object.__setattr__(self, "scales", s)
        object.__setattr__(self, "fps", float(self.fps))
        self._check_times_and_weights(F)

    def _checked_rotations(self, t, r, s):
        """The checks of the clip's rows in NumPy (what ``_rows_plain`` could not pass at once): NaN
        and inf refused, quaternions made unit and each frame moved into the hemisphere of the
        previous one (no long-way slerps)."""
        F = r.shape[0]
        for nm, a in (("translations", t), ("rotations", r), ("scales", s)):
            if not np.isfinite(a).all():
                raise DataError(f"clip {self.name!r}: {nm} contain NaN or inf")
        with np.errstate(over="ignore"):
            n = np.linalg.norm(r, axis=-1, keepdims=True)
        if (n < 1e-6).any():
            raise DataError(f"clip {self.name!r}: a rotation quaternion has zero length")
        if not np.isfinite(n).all():        # |q|^2 overflows float32: it would normalize to zero
            raise DataError(f"clip {self.name!r}: a rotation quaternion is too long to normalize")
        # copies only where a value changes, so a clip read from a package stays a view of its map
        if (np.abs(n - 1) > 1e-6).any():
            r = np.where(np.abs(n - 1) > 1e-6, r / n, r)   # idempotent: stored clips load bit-exact
        if F > 1:
            sign = np.sign(np.sum(r[1:] * r[:-1], axis=-1))
            sign[sign == 0] = 1
            flip = np.cumprod(sign, axis=0)
            if (flip < 0).any():
                r = np.array(r)
                r[1:] *= flip[..., None]
        return r

    def _check_times_and_weights(self, F):
        if self.times is not None:
            k = np.ascontiguousarray(self.times, np.float64)
            if k.shape != (F,):
                raise DataError(f"clip {self.name!r}: key times have shape {k.shape}, expected ({F},)")
            if not np.isfinite(k).all():
                raise DataError(f"clip {self.name!r}: key times contain NaN or inf")
            if k[0] != 0.0:
                raise DataError(f"clip {self.name!r}: the first key time is {k[0]:g}, expected 0 (clip-local time)")
            if F > 1 and (np.diff(k) < 0).any():
                i = int(np.nonzero(np.diff(k) < 0)[0][0])
                raise DataError(f"clip {self.name!r}: key times decrease at key {i + 1} ({k[i]:g} -> {k[i + 1]:g})")
            if F > 2 and (k[2:] == k[:-2]).any():
                raise DataError(f"clip {self.name!r}: more than two keys at one time")
            k.flags.writeable = False
            object.__setattr__(self, "times", k)
        if self.morph_weights is not None:
            w = np.ascontiguousarray(self.morph_weights, np.float32)
            if w.ndim != 2 or w.shape[0] != F:
                raise DataError(f"clip {self.name!r}: morph weights have shape {w.shape}, expected ({F}, W)")
            if not np.isfinite(w).all():
                raise DataError(f"clip {self.name!r}: morph weights contain NaN or inf")
            object.__setattr__(self, "morph_weights", w)

    @property
    def num_frames(self) -> int:
        return self.translations.shape[0]

    @property
    def num_joints(self) -> int:
        return self.translations.shape[1]

    @property
    def uniform(self) -> bool:
        """True when keys lie on the ``fps`` grid (direct-index sampling, no key search)."""
        return self.times is None

    @property
    def duration(self) -> float:
        if self.times is not None:
            return float(self.times[-1])
        return (self.num_frames - 1) / self.fps

    def frame_times(self) -> np.ndarray:
        """Key times in seconds (F,)."""
        if self.times is not None:
            return self.times.copy()
        return np.arange(self.num_frames, dtype=np.float64) / self.fps

    def sample(self, times, loop: bool = False):
        """Sample at clip-local times (scalar or (N,)); returns T (N,J,3), R (N,J,4), S (N,J,3).
        ``loop=False`` (the default, as ozz and ACL sample a clip): a time before 0 or past the end
        holds the first or last key, so ``sample(frame_times())`` gives every key, the last one
        at ``duration`` included; ``loop=True`` wraps the times into the clip (``duration`` is then
        its start again)."""
        times = sample_times(times)
        if not (isinstance(loop, (bool, np.bool_)) or (isinstance(loop, (int, np.integer)) and loop in (0, 1))):
            raise DataError(f"sample: loop must be True (wrap into the clip) or False (hold its ends), got {loop!r}")
        bank = self.__dict__.get("_bank")
        if bank is None:                         # cached: a one-clip bank views this clip's arrays
            bank = ClipBank([self])
            object.__setattr__(self, "_bank", bank)
        return bank.sample(np.zeros(np.size(times), np.int64), np.atleast_1d(times), loop)

    def sample_morph_weights(self, times, loop: bool = False):
        """Morph weights (N, W) at clip-local times (N,), lerped at the same keys as the joints; None
        when the clip animates none (the meshes' default weights hold)."""
        if self.morph_weights is None:
            return None
        self.sample(np.zeros(0), loop)               # builds the cached one-clip bank
        bank = self.__dict__["_bank"]
        t = np.atleast_1d(np.asarray(times, np.float64))
        return bank.sample_morph_weights(np.zeros(len(t), np.int64), t, loop)

    def to_dense(self) -> "Clip":
        return self

    def nbytes(self) -> int:
        return (self.translations.nbytes + self.rotations.nbytes + self.scales.nbytes
                + (0 if self.times is None else self.times.nbytes)
                + (0 if self.morph_weights is None else self.morph_weights.nbytes))


def clip_index(names, which, path=None) -> int:
    """Index of a clip chosen by name or by index, among ``names`` (the clips in file order).

    ``which``: an int (negative counts from the end), a name, or a string of digits ("1"), which is
    an index unless a clip has that very name. A name that matches one clip but for case selects it.
    An unknown name raises :class:`DataError` naming the
    closest names (case-insensitive), e.g. ``no clip named 'wlak'; did you mean 'Walk'?``.
    """
    names = list(names)
    n = len(names)
    if isinstance(which, (bool, np.bool_)):
        raise DataError(f"a clip is chosen by name or index, got {which!r}", path)
    if isinstance(which, (int, np.integer)):
        i = int(which)
        if not -n <= i < n:
            raise DataError(f"clip index {i} out of range: {plural(n, 'clip')} (0..{n - 1}: {_listing(names)})", path)
        return i % n
    if not isinstance(which, str):
        raise DataError(f"a clip is chosen by name or index, got {type(which).__name__} {which!r}", path)
    if which in names:
        return names.index(which)
    s = which.strip()
    if s.lstrip("+-").isdigit():
        return clip_index(names, int(s), path)
    low = [x.lower() for x in names]
    if low.count(s.lower()) == 1:          # the one clip whose name differs only in case
        return low.index(s.lower())
    import difflib
    close = [names[low.index(m)] for m in difflib.get_close_matches(s.lower(), low, n=3, cutoff=0.6)]
    close += [x for x in names if s.lower() in x.lower() and x not in close][:3 - len(close)] if len(close) < 3 else []
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    raise DataError(f"no clip named {which!r}{hint} (have: {_listing(names)})", path)


def _listing(names, k=12):
    from .console import shown
    out = ", ".join(f"{i}:{shown(x)}" for i, x in enumerate(names[:k]))
    return out + (f", ... {len(names) - k} more" if len(names) > k else "")


def clip_indices(names, which, path=None) -> np.ndarray:
    """Like :func:`clip_index` for one selection or an array-like of them (names or ints) -> int64 array."""
    if isinstance(which, (str, int, np.integer)):
        return np.asarray(clip_index(names, which, path), np.int64)
    a = np.asarray(which)
    if a.dtype.kind in "iu":
        n = len(names)
        if a.size and (a.min() < -n or a.max() >= n):
            bad = int(a.max() if a.max() >= n else a.min())
            raise DataError(f"clip index {bad} out of range: {plural(n, 'clip')} (0..{n - 1}: {_listing(names)})", path)
        return np.asarray(a % max(n, 1), np.int64)
    if a.dtype.kind in "UO":
        return np.array([clip_index(names, x.item() if hasattr(x, "item") else x, path) for x in a.ravel()],
                        np.int64).reshape(a.shape)
    raise DataError(f"a clip is chosen by name or index, got an array of {a.dtype}", path)


def _check_skeleton(clips, skeleton=None):
    """Refuse clips stamped with different skeletons (``clip.skeleton_signature``, set by Asset)."""
    from .skeleton import signature_mismatch
    ref = None if skeleton is None else skeleton.signature
    for c in clips:
        sig = getattr(c, "skeleton_signature", None)
        if sig is None:
            continue
        why = signature_mismatch(sig, ref)
        if why:
            raise DataError(f"clip {c.name!r} belongs to another skeleton ({why})")
        ref = sig


class ClipBank:
    """Several clips of one skeleton concatenated frame-wise, sampled per character in one gather.

    ``sample(clip_ids, times)`` gives every character its own clip and time. This is the CPU twin
    of the GPU's shared clip storage buffers. ``sources`` keeps the clips as given
    (``compressed``: which are not dense); the playback paths sample compressed ones from their
    packed streams. The dense frames (``translations``, ``rotations``, ``scales``, ``clips``), with
    compressed clips decoded onto their frame grid, are built on first use only: a bank of
    compressed clips played from their streams never holds them.
    """

    def __init__(self, clips, skeleton=None, morph_defaults=None):
        """``morph_defaults`` (W,): the meshes' default morph weights, used for the frames of clips
        that animate none (``Asset.morph_defaults()``; None: zeros, W from the clips)."""
        self.sources = list(clips)        # as given: compressed clips stay sampleable from their streams
        if not self.sources:
            raise DataError("a clip bank needs at least one clip")
        _check_skeleton(self.sources, skeleton)
        clips = self.sources
        if skeleton is not None and clips[0].num_joints != skeleton.num_joints:
            raise DataError(f"clip {clips[0].name!r} has {clips[0].num_joints} joints, the skeleton {skeleton.num_joints}")
        J = {c.num_joints for c in clips}
        if len(J) != 1:
            raise DataError(f"clips have different joint counts {sorted(J)}")
        self.num_joints = clips[0].num_joints
        self.compressed = np.array([not isinstance(c, Clip) for c in clips], bool)
        self._dense = None
        self.names = [c.name for c in clips]
        self.frames = np.array([c.num_frames for c in clips], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.frames)[:-1]]).astype(np.int64)
        self.fps = np.array([c.fps for c in clips], np.float64)
        self.durations = np.array([c.duration for c in clips], np.float64)
        # key times of every clip, concatenated (uniform clips too, for the GPU's key search), and
        # the same shifted by a per-clip base so the whole array increases: one searchsorted finds
        # every character's key whatever its clip
        self.uniform = np.array([getattr(c, "uniform", True) for c in clips], bool)
        self.key_times = np.concatenate([c.frame_times() for c in clips])
        self._shift = np.concatenate([[0.0], np.cumsum(self.durations + 1.0)[:-1]])
        self._shifted_times = self.key_times + np.repeat(self._shift, self.frames)
        # morph weight tracks of every clip, concatenated like the joints: (total frames, W) or None
        widths = {c.morph_weights.shape[1] for c in clips if getattr(c, "morph_weights", None) is not None}
        if morph_defaults is not None:
            d = np.ascontiguousarray(morph_defaults, np.float32).reshape(-1)
        else:
            d = np.zeros(max(widths, default=0), np.float32)
        if widths - {len(d)}:
            raise DataError(f"clips animate {sorted(widths)} morph weights, the meshes have {len(d)} targets")
        self.morph_defaults = d
        self.morph_weights = None
        if len(d):
            self.morph_weights = np.ascontiguousarray(np.concatenate(
                [c.morph_weights if getattr(c, "morph_weights", None) is not None
                 else np.repeat(d[None], c.num_frames, 0) for c in clips]), np.float32)

    def __len__(self):
        return len(self.sources)

    def _frames(self):
        if self._dense is None:
            clips = [c if isinstance(c, Clip) else c.to_dense() for c in self.sources]
            one = len(clips) == 1
            self._dense = (clips,) + tuple(getattr(clips[0], k) if one else np.concatenate([getattr(c, k) for c in clips])
                                           for k in ("translations", "rotations", "scales"))
        return self._dense

    @property
    def clips(self) -> list:
        """The clips as dense :class:`Clip` (compressed ones decoded; built on first use)."""
        return self._frames()[0]

    @property
    def translations(self) -> np.ndarray:
        """Every clip's frames concatenated (total frames, J, 3) float32 (built on first use)."""
        return self._frames()[1]

    @property
    def rotations(self) -> np.ndarray:
        return self._frames()[2]

    @property
    def scales(self) -> np.ndarray:
        return self._frames()[3]

    def index(self, which) -> int:
        """Index of a clip chosen by name or index (see :func:`clip_index`)."""
        return clip_index(self.names, which)

    def frame_coords(self, clip_ids, times, loop=True):
        """Global frame indices (N,), (N,) and blend factors (N,) for per-character clips and times."""
        clip_ids = np.asarray(clip_ids, np.int64)
        if clip_ids.size and (clip_ids.min() < 0 or clip_ids.max() >= len(self.sources)):
            raise DataError(f"clip index out of range [0, {len(self.sources)})")
        times = np.asarray(times, np.float64)
        if not np.isfinite(times).all():
            raise DataError("sample times contain NaN or inf")
        t = np.ascontiguousarray(wrap_time(times, self.durations[clip_ids], loop))
        if t.ndim == 1 and _kernels.available():       # one pass: direct index or binary search per character
            n = len(t)
            f0, f1, a = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.float32)
            _kernels.frame_coords(np.ascontiguousarray(clip_ids), t, self.frames, self.offsets, self.fps,
                                  self.uniform, self.key_times, f0, f1, a)
            return f0, f1, a
        return self._frame_coords_numpy(clip_ids, t)

    def _frame_coords_numpy(self, clip_ids, t):
        """NumPy twin of the Numba key search (reference, and the path without Numba)."""
        nf = self.frames[clip_ids]
        base = self.offsets[clip_ids]
        if self.uniform.all():
            u = t * self.fps[clip_ids]
            i0 = np.minimum(np.maximum(u.astype(np.int64), 0), np.maximum(nf - 2, 0))   # u >= 0: floor
            alpha = u - i0
        else:
            # key search: the last key at or before t (right-continuous at a step), then lerp to the next
            g = np.searchsorted(self._shifted_times, t + self._shift[clip_ids], side="right") - 1
            i0 = np.minimum(np.maximum(g - base, 0), np.maximum(nf - 2, 0))
            k0 = self.key_times[base + i0]
            k1 = self.key_times[base + np.minimum(i0 + 1, nf - 1)]
            span = k1 - k0
            alpha = np.where(span > 0, (t - k0) / np.where(span > 0, span, 1.0), 1.0)
            uni = self.uniform[clip_ids]
            if uni.any():                  # uniform clips in a mixed bank: the direct index
                u = t[uni] * self.fps[clip_ids[uni]]
                i0[uni] = np.minimum(np.maximum(u.astype(np.int64), 0), np.maximum(nf[uni] - 2, 0))
                alpha[uni] = u - i0[uni]
        i1 = np.minimum(i0 + 1, nf - 1)
        alpha = np.minimum(np.maximum(alpha, 0.0), 1.0)
        alpha[nf == 1] = 0.0
        return base + i0, base + i1, alpha.astype(np.float32)

    @property
    def num_morph_weights(self) -> int:
        return len(self.morph_defaults)

    def morph_weights_at(self, coords, out=None):
        """Morph weights (N, W) at frame coords from :meth:`frame_coords` (lerp), or None when W = 0."""
        if self.morph_weights is None:
            return None
        f0, f1, a = coords
        if out is None:
            out = np.empty((len(f0), self.morph_weights.shape[1]), np.float32)
        if _kernels.available():
            _kernels.lerp_rows(self.morph_weights, np.asarray(f0, np.int64), np.asarray(f1, np.int64),
                               np.asarray(a, np.float32), out)
        else:
            W = self.morph_weights
            out[...] = W[f0] + (W[f1] - W[f0]) * np.asarray(a, np.float32)[:, None]
        return out

    def sample_morph_weights(self, clip_ids, times, loop=True, out=None):
        """Morph weights (N, W) of per-character clips and times, or None when W = 0."""
        if self.morph_weights is None:
            return None
        return self.morph_weights_at(self.frame_coords(clip_ids, times, loop), out)

    def sample(self, clip_ids, times, loop=True, out=None):
        from .runtime.sampling import sample_frames
        f0, f1, a = self.frame_coords(clip_ids, times, loop)
        return sample_frames(self.translations, self.rotations, self.scales, f0, f1, a, out=out, check=False)
