"""CompressedClip: the decoder and sampler of compressed clips (chunk type CLPZ).

Layout (all arrays of the CLPZ payload, see docs/format.md and docs/compression.md):

- ``keys`` (K,): kept frame indices (dropped keyframes); ``seg_starts`` (G+1,): segments of kept keys.
- per track kind ``t`` (translation), ``r`` (rotation), ``s`` (scale):
  ``{k}_const_mask`` (J,) — 0 animated, 1 constant (stored once in ``{k}_const``, rotations as full
  quaternions), 2 identity (stored nowhere);
  for the Ja animated tracks: ``{k}_clip_min`` / ``{k}_clip_ext`` (Ja, 3) float32 clip ranges,
  ``{k}_seg_range`` (G, Ja, 6) uint8 segment min / extent relative to the clip range,
  ``{k}_bits`` (G, Ja) bits per component, ``{k}_stream`` the bit stream (segment, track, key, component).
- rotations store three components; the fourth, non-negative, is rebuilt as √(1 − a² − b² − c²):
  ``r_largest`` holds which one (per key for smallest-three, per segment, or always w for drop-w).

Decoding is vectorized and done once per clip (cached); sampling then interpolates between the
kept keys around each time (binary search), like a dense clip.
"""
from __future__ import annotations

import functools

import numpy as np

from ..clip import Clip, wrap_time
from ..errors import CompressionError, FormatError
from ..package import arrays
from .bits import read_bits, unpack_bits
from .layout import (MAGIC_V2, frame_table_problem, pack_header, pack_sections, track_table_problem,
                     unpack_header, unpack_sections)

KINDS = ("t", "r", "s")
IDENTITY = {"t": np.zeros(3, np.float32), "r": np.array([0, 0, 0, 1], np.float32), "s": np.ones(3, np.float32)}
OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])


def block_layout(seg_starts, na):
    """Per value of the stream: (key index, track, component) and the block (segment, track) it is in.

    Read-only arrays, cached: the encoder's search asks for the same layout many times."""
    seg_starts = np.asarray(seg_starts, np.int64)
    return _block_layout(seg_starts.tobytes(), int(na))


@functools.lru_cache(maxsize=8)
def _block_layout(seg_bytes, na):
    seg_starts = np.frombuffer(seg_bytes, np.int64)
    nf = np.diff(seg_starts)
    G = len(nf)
    counts = np.repeat(nf * 3, na)                     # values per block, g-major
    block = np.repeat(np.arange(G * na), counts)
    start = np.cumsum(counts) - counts
    within = np.arange(int(counts.sum())) - np.repeat(start, counts)
    g, a = block // max(na, 1), block % max(na, 1)
    out = (seg_starts[g] + within // 3, a, within % 3, block)
    for x in out:
        x.flags.writeable = False
    return out


def dequantize(q, bits, lo, ext):
    levels = (1 << bits) - 1
    return np.where(bits > 0, lo + ext * (q / np.maximum(levels, 1)), lo + 0.5 * ext)


def assemble_track(kind, out, mask, vals, largest=None):
    """Put the dequantized animated values (K, Ja, 3) into ``out`` (K, J, C) where ``mask`` is False;
    rotations rebuild their fourth component (``largest``, (K, Ja)) as √(1 − a² − b² − c²)."""
    if kind != "r":
        out[:, ~mask] = vals
        return out
    big = np.sqrt(np.maximum(0.0, 1.0 - np.sum(vals * vals, -1, keepdims=True)))
    q4 = np.empty(vals.shape[:2] + (4,))
    np.put_along_axis(q4, OTHERS[largest], vals, -1)
    np.put_along_axis(q4, largest[..., None], big, -1)
    q4 /= np.linalg.norm(q4, axis=-1, keepdims=True)
    out[:, ~mask] = q4
    return out


def finish_keys(name, T, R, S):
    """Hemisphere-continuous rotations and a finiteness check over decoded keys."""
    if len(R) > 1:
        sign = np.sign(np.sum(R[1:] * R[:-1], -1))
        sign[sign == 0] = 1
        R[1:] *= np.cumprod(sign, 0)[..., None]
    if not (np.isfinite(T).all() and np.isfinite(R).all() and np.isfinite(S).all()):
        raise CompressionError(f"compressed clip {name!r}: decoded tracks contain NaN or inf")
    return np.ascontiguousarray(T), np.ascontiguousarray(R), np.ascontiguousarray(S)




_NO_ROWS = np.zeros(0, np.int64)


class CompressedClip:
    """A compressed clip (a CLPZ chunk's payload): kept keys, per-segment quantized T, R, S streams,
    constant and identity tracks stored once. It samples as a :class:`~skelanim.clip.Clip` does
    (``sample(t)``, lerp / slerp between its keys, decoded straight from the streams), and is what
    :func:`compress_clip` returns and a package's CLPZ chunk holds (``to_chunk`` / ``from_payload``)."""

    def __repr__(self):
        return (f"CompressedClip({self.name!r}, {self.num_joints} joints, {self.duration:.3f} s, "
                f"{len(self.keys)} of {self.num_frames} keys kept, {self.nbytes():,} bytes, "
                f"{self.meta.get('packing', '?')})")

    def __init__(self, name, fps, num_frames, num_joints, data: dict, meta=None):
        self.name = name
        self.fps = float(fps)
        self._num_frames = int(num_frames)
        self._num_joints = int(num_joints)
        self.data = data
        self.meta = dict(meta or {})
        self._decoded = None
        self._tables = None       # the packed sampler's tables, built on first sample
        self._cursor = None
        from ..clip import MAX_FPS, MIN_FPS
        if not MIN_FPS <= self.fps <= MAX_FPS:         # (NaN included)
            raise CompressionError(f"compressed clip {name!r}: frame rate {self.fps:g} fps is outside "
                                   f"{MIN_FPS:g} to {MAX_FPS:g}")
        problem = frame_table_problem(data, self._num_frames)
        if problem:
            raise CompressionError(f"compressed clip {name!r}: {problem}")
        k = np.asarray(data["keys"], np.int64)
        self.keys = k if len(k) else np.arange(self._num_frames)      # empty: every frame kept
        ft = data.get("frame_times")
        if ft is None:
            ft = data.get("frame_times_f4") if data.get("frame_times_f4") is not None else data.get("frame_times_f8")
        self.times = None           # the source's key times (F,), or None: uniform keys at fps
        if ft is not None:
            ft = np.array(ft, np.float64).reshape(-1)
            ft.flags.writeable = False
            self.times = ft
        mw = data.get("morph_weights")
        self.morph_weights = None   # (F, W) float32 raw, or None
        if mw is not None:
            self.morph_weights = np.array(mw, np.float32).reshape(self._num_frames, -1)

    @property
    def num_frames(self):
        return self._num_frames

    @property
    def num_joints(self):
        return self._num_joints

    @property
    def uniform(self) -> bool:
        return self.times is None

    @property
    def duration(self):
        if self.times is not None:
            return float(self.times[-1])
        return (self._num_frames - 1) / self.fps

    def frame_times(self):
        if self.times is not None:
            return self.times.copy()
        return np.arange(self._num_frames) / self.fps

    def key_times(self):
        """Times (K,) of the kept keys, in seconds."""
        return self.keys / self.fps if self.times is None else self.times[self.keys]

    # -- decoding
    def _track(self, kind, K, J, seg_starts):
        """One track kind decoded at the kept keys (tables checked by ``validate`` first)."""
        d = self.data
        state = np.asarray(d[f"{kind}_const_mask"])
        mask = state > 0
        na = int((~mask).sum())
        C = 4 if kind == "r" else 3
        out = np.empty((K, J, C), np.float32)
        out[:, state == 1] = np.asarray(d[f"{kind}_const"], np.float32)[None]
        out[:, state == 2] = IDENTITY[kind]
        if not na:
            return out
        cmin = np.asarray(d[f"{kind}_clip_min"], np.float64)
        cext = np.asarray(d[f"{kind}_clip_ext"], np.float64)
        rng_ = np.asarray(d[f"{kind}_seg_range"], np.float64)
        bits = self.bits(kind)
        k, a, c, block = block_layout(seg_starts, na)
        g = block // na
        widths = bits.ravel()[block]
        q = read_bits(d[f"{kind}_stream"], widths)
        lo = cmin[a, c] + cext[a, c] * rng_[g, a, c] / 255.0
        ext = cext[a, c] * rng_[g, a, 3 + c] / 255.0
        vals = np.zeros((K, na, 3))
        vals[k, a, c] = dequantize(q, widths, lo, ext)
        return assemble_track(kind, out, mask, vals, self._largest(K, na, seg_starts) if kind == "r" else None)

    def bits(self, kind):
        """Bits per component of each (segment, animated track) of a track kind: (G, Ja)."""
        G = len(self.data["seg_starts"]) - 1
        na = int((np.asarray(self.data[f"{kind}_const_mask"]) == 0).sum())
        return unpack_bits(self.data[f"{kind}_bits"], 5, G * na).reshape(G, na)

    def _largest(self, K, na, seg_starts):
        packing = self.meta.get("packing", "drop_w")
        raw = np.asarray(self.data.get("r_largest", np.zeros(0, np.uint8)))
        if packing == "drop_w":
            return np.full((K, na), 3, np.int64)
        if packing == "smallest_three":
            return unpack_bits(raw, 2, K * na).reshape(K, na)
        if packing == "segment_largest":
            G = len(seg_starts) - 1
            return np.repeat(unpack_bits(raw, 2, G * na).reshape(G, na), np.diff(seg_starts), axis=0)
        raise CompressionError(f"compressed clip {self.name!r}: unknown rotation packing {packing!r}")

    def decode_keys(self):
        """Float arrays at the kept keys: T (K,J,3), R (K,J,4), S (K,J,3), R hemisphere-continuous."""
        if self._decoded is None:
            K, J = len(self.keys), self._num_joints
            self.validate()
            seg = np.asarray(self.data["seg_starts"], np.int64)
            self._set_decoded(*(self._track(kind, K, J, seg) for kind in KINDS))
        return self._decoded

    def _set_decoded(self, T, R, S):
        self._decoded = finish_keys(self.name, T, R, S)
        self._key_times = self.key_times()

    def validate(self):
        """Check every table against the others (shapes, bit widths, stream lengths, finiteness)
        without decoding; raises CompressionError naming what is damaged
        (:func:`~skelanim.compress.layout.track_table_problem`, which ``info`` uses too)."""
        problem = track_table_problem(self.data, len(self.keys), self._num_joints, self.meta.get("packing", "drop_w"))
        if problem:
            raise CompressionError(f"compressed clip {self.name!r}: {problem}")

    def sample(self, times, loop=False, cursor=None, out=None, rows=None):
        """Sample straight from the packed streams: key search from a cached cursor, two keys
        decoded per track, lerp T/S and slerp R (see ``_sampler``). ``times`` (N,) clip-local
        seconds, clamped into the clip (the default, as ``Clip.sample``) or wrapped (``loop``) in the kernel. ``cursor`` (N,) int64 may
        carry each sample slot's key position between calls; by default the clip keeps one.
        ``out``: a Pose of C-contiguous float32 arrays (M, J, 3), (M, J, 4), (M, J, 3) to fill
        (no allocation per call; M = N unless ``rows``); returns it, or a new Pose. ``rows`` (N,)
        int64: sample n goes to row ``rows[n]`` of ``out`` (several clips filling one pose buffer)."""
        from ..runtime import Pose
        from ..clip import sample_times
        t = sample_times(times)                   # a number or (N,) seconds, or a DataError saying what it is
        t = np.ascontiguousarray(t if t.ndim == 1 else np.atleast_1d(t))
        if self._tables is None:
            from ._sampler import PackedTables
            self._tables = PackedTables(self)
        N, J = len(t), self._num_joints
        if cursor is None:
            if self._cursor is None or len(self._cursor) != N:
                self._cursor = np.zeros(N, np.int64)
            cursor = self._cursor
        elif not (isinstance(cursor, np.ndarray) and cursor.dtype == np.int64 and cursor.shape == (N,)
                  and cursor.flags.c_contiguous and cursor.flags.writeable):
            raise CompressionError(f"compressed clip {self.name!r}: cursor must be a writeable int64 array of {N}")
        if rows is None:
            rows = _NO_ROWS
        elif not (isinstance(rows, np.ndarray) and rows.dtype == np.int64 and rows.shape == (N,)
                  and rows.flags.c_contiguous) or out is None:
            raise CompressionError(f"compressed clip {self.name!r}: rows must be a C-contiguous int64 array of {N} "
                                   f"beside out")
        if out is None:
            out = Pose(np.empty((N, J, 3), np.float32), np.empty((N, J, 4), np.float32), np.empty((N, J, 3), np.float32))
        elif not (all(isinstance(a, np.ndarray) and a.dtype == np.float32 and a.ndim == 3 and a.shape[1:] == (J, k)
                      and a.flags.c_contiguous and a.flags.writeable for a, k in zip(out, (3, 4, 3)))
                  and out[0].shape[0] == out[1].shape[0] == out[2].shape[0]):
            raise CompressionError(f"compressed clip {self.name!r}: out must hold writeable C-contiguous float32 "
                                   f"arrays ({N}, {J}, 3 / 4 / 3)")
        code = self._tables.sample(t, loop, self.duration, cursor, rows, out)
        if code == 1:
            raise CompressionError(f"compressed clip {self.name!r}: sample times contain NaN or inf")
        if code:
            raise CompressionError(f"compressed clip {self.name!r}: rows out of range for out of "
                                   f"{out[0].shape[0]} rows" if len(rows) else
                                   f"compressed clip {self.name!r}: out has {out[0].shape[0]} rows, not {N}")
        return out

    def sample_decoded(self, times, loop=False):
        """Reference path: decode every kept key (cached), then interpolate between them."""
        from ..runtime.sampling import sample_frames
        T, R, S = self.decode_keys()
        t = wrap_time(np.atleast_1d(np.asarray(times, np.float64)), self.duration, loop)
        kt = self._key_times
        i0 = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, max(len(kt) - 2, 0))
        i1 = np.minimum(i0 + 1, len(kt) - 1)
        span = kt[i1] - kt[i0]
        a = np.where(span > 0, np.clip((t - kt[i0]) / np.where(span > 0, span, 1.0), 0, 1), 1.0)   # step: later key
        return sample_frames(T, R, S, i0, i1, a.astype(np.float32))

    def sample_morph_weights(self, times, loop=False):
        """Morph weights (N, W) at clip-local times, lerped between the source keys (stored raw),
        or None when the clip animates none."""
        if self.morph_weights is None:
            return None
        kt = self.frame_times()
        t = wrap_time(np.atleast_1d(np.asarray(times, np.float64)), self.duration, loop)
        F = len(kt)
        i0 = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, max(F - 2, 0))
        i1 = np.minimum(i0 + 1, F - 1)
        span = kt[i1] - kt[i0]
        a = np.where(span > 0, np.clip((t - kt[i0]) / np.where(span > 0, span, 1.0), 0, 1), 1.0)
        a = np.where(F > 1, a, 0.0).astype(np.float32)[:, None]
        W = self.morph_weights
        return W[i0] + (W[i1] - W[i0]) * a

    def to_dense(self) -> Clip:
        if self.times is None:
            T, R, S = self.sample(self.frame_times(), loop=False)
        else:
            # by frame index (a step's two keys are distinct frames at one time): kept keys as
            # decoded, dropped frames interpolated at their time between the kept keys around them
            from ..runtime.sampling import sample_frames
            Tk, Rk, Sk = self.decode_keys()
            f = np.arange(self._num_frames)
            K = len(self.keys)
            i0 = np.clip(np.searchsorted(self.keys, f, side="right") - 1, 0, max(K - 2, 0))
            i1 = np.minimum(i0 + 1, K - 1)
            kt = self.key_times()
            span = kt[i1] - kt[i0]
            a = np.where(span > 0, np.clip((self.times - kt[i0]) / np.where(span > 0, span, 1.0), 0, 1),
                         (f >= self.keys[i1]).astype(float))
            T, R, S = sample_frames(Tk, Rk, Sk, i0, i1, a.astype(np.float32))
        return Clip(self.name, self.fps, T, R, S, times=self.times, morph_weights=self.morph_weights)

    # -- package chunk
    def to_chunk(self):
        """CLPZ payload: a compact binary header (:func:`pack_header`, ~50 bytes) and one byte blob
        holding every section (see :func:`pack_sections`)."""
        blob, sizes = pack_sections(self._stored())
        return "CLPZ", self.name, pack_header(self.fps, self._num_frames, self._num_joints, self.meta, sizes) + \
            blob.tobytes()

    def _stored(self):
        d = {k: v for k, v in self.data.items() if not k.startswith("frame_times")}
        t = self.times
        f4 = t is not None and np.array_equal(t.astype(np.float32).astype(np.float64), t)
        d["frame_times_f4"] = t if f4 else None
        d["frame_times_f8"] = t if (t is not None and not f4) else None
        d["morph_weights"] = self.morph_weights
        return d

    def nbytes(self) -> int:
        return len(self.to_chunk()[2])

    @classmethod
    def from_payload(cls, name, payload, where=None):
        """Read a CLPZ payload: the compact header (version 2) or the JSON-described one of version 1."""
        if bytes(memoryview(payload).cast("B")[:4]) == MAGIC_V2:
            fps, nf, nj, m, sizes, blob = unpack_header(name, payload, where)
        else:
            meta, a = arrays.decode(payload, "compressed_clip", where)
            m, blob, sizes = dict(meta), a.get("packed"), None
        try:
            if sizes is None:
                fps, nf, nj = float(m.pop("fps")), int(m.pop("num_frames")), int(m.pop("num_joints"))
                sizes = m.pop("sizes")
            data = unpack_sections(blob, sizes)
            c = cls(name, fps, nf, nj, data, m)
            c.validate()
            return c
        except KeyError as e:
            raise FormatError(f"compressed clip {name!r} lacks {e}", where) from None
        except (CompressionError, ValueError, IndexError, TypeError) as e:
            raise FormatError(getattr(e, "problem", None) or f"compressed clip {name!r} is damaged", where) from None
