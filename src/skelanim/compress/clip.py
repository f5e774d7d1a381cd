"""CompressedClip: kept keys + constant tracks + range-reduced, bit-packed components.

Sampling decodes the packed keys once into float arrays (cached), then interpolates between the
kept keys around each time (binary search of the key times), like any other clip.
"""
from __future__ import annotations

import numpy as np

from ..clip import Clip, ClipBank
from ..errors import CompressionError, FormatError
from ..package import arrays

TRACKS = (("t", 3), ("r", 3), ("s", 3))   # rotations keep x, y, z with w >= 0 rebuilt as sqrt(1 - x² - y² - z²)


def pack_bits(q: np.ndarray, bits: int) -> np.ndarray:
    """Unsigned ints < 2**bits -> a dense little bit stream (uint8)."""
    q = np.ascontiguousarray(q, np.uint32).ravel()
    b = ((q[:, None] >> np.arange(bits, dtype=np.uint32)) & 1).astype(np.uint8)
    return np.packbits(b.ravel(), bitorder="little")


def unpack_bits(buf: np.ndarray, bits: int, count: int) -> np.ndarray:
    need = (count * bits + 7) // 8
    if len(buf) < need:
        raise CompressionError(f"packed track is truncated: {len(buf)} of {need} bytes")
    b = np.unpackbits(np.asarray(buf, np.uint8)[:need], bitorder="little")[:count * bits].reshape(count, bits)
    return (b.astype(np.uint32) << np.arange(bits, dtype=np.uint32)).sum(1, dtype=np.uint32)


class CompressedClip:
    def __init__(self, name, fps, num_frames, keys, tracks, bits, meta=None):
        self.name = name
        self.fps = float(fps)
        self._num_frames = int(num_frames)
        self.keys = np.asarray(keys, np.uint32)      # kept frame indices, increasing, first 0, last F-1
        self.tracks = tracks                          # dict of arrays (see codec.encode)
        self.bits = int(bits)
        self.meta = meta or {}
        self._decoded = None
        self._validate()

    def _validate(self):
        k = self.keys.astype(np.int64)
        if len(k) == 0 or k[0] != 0 or k[-1] != self._num_frames - 1 or (np.diff(k) <= 0).any():
            raise CompressionError(f"compressed clip {self.name!r}: kept keys are damaged")
        if not 1 <= self.bits <= 16:
            raise CompressionError(f"compressed clip {self.name!r}: bit width {self.bits} out of range")

    @property
    def num_frames(self):
        return self._num_frames

    @property
    def num_joints(self):
        return int(self.tracks["t_const_mask"].shape[0])

    @property
    def duration(self):
        return (self._num_frames - 1) / self.fps

    def frame_times(self):
        return np.arange(self._num_frames) / self.fps

    def decode_keys(self):
        """Float arrays at the kept keys: T (K,J,3), R (K,J,4), S (K,J,3)."""
        if self._decoded is not None:
            return self._decoded
        K, J = len(self.keys), self.num_joints
        out = []
        for tr, C in TRACKS:
            mask = self.tracks[f"{tr}_const_mask"].astype(bool)
            vals = np.empty((K, J, C), np.float32)
            const = self.tracks[f"{tr}_const"]
            if const.shape != (int(mask.sum()), C):
                raise CompressionError(f"compressed clip {self.name!r}: constant {tr} track is damaged")
            vals[:, mask] = const[None]
            na = int((~mask).sum())
            if na:
                lo, ext = self.tracks[f"{tr}_min"], self.tracks[f"{tr}_ext"]
                if lo.shape != (na, C) or ext.shape != (na, C):
                    raise CompressionError(f"compressed clip {self.name!r}: {tr} ranges are damaged")
                q = unpack_bits(self.tracks[f"{tr}_packed"], self.bits, K * na * C).reshape(K, na, C)
                vals[:, ~mask] = lo[None] + q.astype(np.float32) / np.float32((1 << self.bits) - 1) * ext[None]
            out.append(vals)
        t, r3, s = out
        big_c = np.sqrt(np.maximum(0.0, 1.0 - np.sum(r3 * r3, -1, keepdims=True)))
        if self.meta.get("packing", "drop_w") == "smallest_three":
            mask = self.tracks["r_const_mask"].astype(bool)
            big = np.empty((K, J), np.int64)
            big[:, mask] = self.tracks["r_const_largest"][None]
            na = int((~mask).sum())
            if na:
                big[:, ~mask] = unpack_bits(self.tracks["r_largest"], 2, K * na).reshape(K, na)
            r = np.empty((K, J, 4), np.float32)
            keep = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[big]
            np.put_along_axis(r, keep, r3, -1)
            np.put_along_axis(r, big[..., None], big_c, -1)
        else:
            r = np.concatenate([r3, big_c], -1)
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
        if not (np.isfinite(t).all() and np.isfinite(r).all() and np.isfinite(s).all()):
            raise CompressionError(f"compressed clip {self.name!r}: decoded tracks contain NaN or inf")
        self._decoded = (t, r.astype(np.float32), s)
        return self._decoded

    def sample(self, times, loop=True):
        """Sparse key search + interpolation between the kept keys (lerp T/S, slerp R)."""
        from ..clip import wrap_time
        from ..runtime.sampling import sample_frames
        T, R, S = self.decode_keys()
        t = wrap_time(np.atleast_1d(np.asarray(times, np.float64)), self.duration, loop)
        kt = self.keys / self.fps
        i0 = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, max(len(kt) - 2, 0))
        i1 = np.minimum(i0 + 1, len(kt) - 1)
        span = np.where(kt[i1] > kt[i0], kt[i1] - kt[i0], 1.0)
        a = np.clip((t - kt[i0]) / span, 0, 1).astype(np.float32)
        return sample_frames(T, self._hemi(R), S, i0, i1, a)

    def _hemi(self, R):
        if not hasattr(self, "_R"):
            r = R.copy()
            if len(r) > 1:
                sign = np.sign(np.sum(r[1:] * r[:-1], -1))
                sign[sign == 0] = 1
                r[1:] *= np.cumprod(sign, 0)[..., None]
            self._R = np.ascontiguousarray(r)
        return self._R

    def to_dense(self) -> Clip:
        T, R, S = self.sample(self.frame_times(), loop=False)
        return Clip(self.name, self.fps, T, R, S)

    # -- package chunk
    def to_chunk(self):
        return "CLPZ", self.name, arrays.encode("compressed_clip", dict(self.tracks, keys=self.keys),
                                                {"fps": self.fps, "num_frames": self._num_frames,
                                                 "bits": self.bits, **self.meta})

    def nbytes(self) -> int:
        return len(self.to_chunk()[2])

    @classmethod
    def from_payload(cls, name, payload, where=None):
        meta, a = arrays.decode(payload, "compressed_clip", where)
        try:
            keys = a.pop("keys")
            m = dict(meta)
            fps, nf, bits = float(m.pop("fps")), int(m.pop("num_frames")), int(m.pop("bits"))
            c = cls(name, fps, nf, keys, a, bits, m)
            c.decode_keys()
            return c
        except KeyError as e:
            raise FormatError(f"compressed clip {name!r} lacks {e}", where) from None
        except CompressionError as e:
            raise FormatError(e.problem, where) from None
