"""The encoder: dropped keyframes (Xiao et al. 2006), constant tracks, quaternion packing and
range-reduced variable-bit-rate quantization driven by an object-space error budget.

1. ``xiao_keys`` keeps a subset of frames (``-t`` degrees on bone angles; 0 keeps all).
2. A track within ``constant_eps`` of its first value is stored once.
3. Rotations keep three components; the non-negative fourth is rebuilt (drop-w, smallest-three
   with a per-key index, or the largest component per segment).
4. Animated tracks are range-reduced over the clip (float32) and over segments of 16 keys (8-bit
   min / extent, as ACL does); each (segment, track) gets the fewest bits whose rounding error keeps
   the object-space error under its share of the budget. A global scale on the shares is then
   searched so the *measured* error (ACL's virtual-vertex metric) is just under the budget.
5. ``max_error_cm`` also searches the Xiao threshold and the rotation packing, keeping the smallest.
"""
from __future__ import annotations

import numpy as np

from ..asset import Asset
from ..errors import CompressionError
from ..math import slerp
from ..runtime import Pose
from ..runtime.local_to_world import pose_to_world_f64
from .bits import write_bits, pack_bits, MAX_BITS
from .clip import CompressedClip, OTHERS, block_layout
from .layout import SECTIONS, pack_header, pack_sections
from .error import measure_error
from ._ranges import clip_range, constant_within, rotation_values, segment_min, segment_range
from .settings import CompressionSettings

SEGMENT = 16
IDENTITY = {"t": np.zeros(3), "r": np.array([0, 0, 0, 1.0]), "s": np.ones(3)}
SQRT3 = np.sqrt(3.0)


def _bone_vectors(skeleton, pose, world=None):
    """(F, bones, 3) float64: each joint's world position minus its parent's, of ``pose`` or read
    from its world matrices ``world`` (F, J, 4, 4) when given (the same numbers)."""
    w = (pose_to_world_f64(skeleton, pose) if world is None else world)[..., :3, 3].astype(np.float64)
    p = skeleton.parents
    has = p >= 0
    return w[:, has] - w[:, p[has]]


def xiao_keys(skeleton, clip, threshold_deg, cache=None):
    """Kept frame indices (Xiao et al. 2006, as the design describes it).

    From the reference frame r, the candidate c moves forward while every frame between them,
    interpolated from r and c, keeps every bone within ``threshold_deg`` of its real direction
    (θᵢ = acos(Bᵢ·B'ᵢ / |Bᵢ||B'ᵢ|)). When a bone misses, the frame before the candidate is kept and
    becomes the reference. The last frame is always kept; 0 keeps every frame.

    With explicit key times the in-between frames are interpolated at their times, and both keys of
    every step (two keys at one time) are kept: the jump stays exact.

    One Numba kernel (``_xiao``); :func:`xiao_keys_reference` is the same scan in NumPy. ``cache``: a
    dict kept across calls on the same skeleton and clip (the thresholds of one search), which holds
    the clip's real bone vectors after the first; a ``"world"`` entry there (the clip's own frames'
    ``pose_to_world_f64``, as the encoder's analysis has them) spares computing them.
    """
    F = clip.num_frames
    if threshold_deg <= 0 or F <= 2:
        return np.arange(F)
    if skeleton.compensates_scale:
        return xiao_keys_reference(skeleton, clip, threshold_deg)
    from ._xiao import xiao_scan
    kt = np.ascontiguousarray(clip.frame_times(), np.float64)
    forced = np.zeros(F, np.bool_)
    same = kt[1:] == kt[:-1]
    forced[1:] |= same
    forced[:-1] |= same
    T, R, S = (np.ascontiguousarray(x, np.float32) for x in (clip.translations, clip.rotations, clip.scales))
    cache = {} if cache is None else cache
    if "real" not in cache:
        cache["real"] = np.ascontiguousarray(_bone_vectors(skeleton, Pose(T, R, S), cache.get("world")))
        cache["rn"] = np.ascontiguousarray(np.linalg.norm(cache["real"], axis=-1))
    real, rn = cache["real"], cache["rn"]
    return xiao_scan(T, R, S, np.asarray(skeleton.parents, np.int64), real, rn, kt, forced,
                     float(np.cos(np.radians(threshold_deg))))


def xiao_keys_reference(skeleton, clip, threshold_deg):
    """:func:`xiao_keys` in NumPy, one candidate interval at a time (the tests' reference).

    From the reference frame r, the candidate c moves forward while every frame between them,
    interpolated from r and c, keeps every bone within ``threshold_deg`` of its real direction
    (θᵢ = acos(Bᵢ·B'ᵢ / |Bᵢ||B'ᵢ|)). When a bone misses, the frame before the candidate is kept and
    becomes the reference. The last frame is always kept; 0 keeps every frame.

    With explicit key times the in-between frames are interpolated at their times, and both keys of
    every step (two keys at one time) are kept: the jump stays exact.
    """
    F = clip.num_frames
    if threshold_deg <= 0 or F <= 2:
        return np.arange(F)
    kt = clip.frame_times()
    forced = np.zeros(F, bool)
    same = kt[1:] == kt[:-1]
    forced[1:] |= same
    forced[:-1] |= same
    T, R, S = clip.translations, clip.rotations, clip.scales
    real = _bone_vectors(skeleton, Pose(T, R, S))
    rn = np.linalg.norm(real, axis=-1)
    cos_thr = np.cos(np.radians(threshold_deg))

    def ok(r, c):
        k = np.arange(r + 1, c)
        a = ((kt[k] - kt[r]) / (kt[c] - kt[r])).astype(np.float32)[:, None, None]
        shape = (len(k),) + R.shape[1:]
        pose = Pose(T[r] + (T[c] - T[r]) * a, slerp(np.broadcast_to(R[r], shape), np.broadcast_to(R[c], shape), a),
                    S[r] + (S[c] - S[r]) * a)
        b = _bone_vectors(skeleton, pose)
        bn = np.linalg.norm(b, axis=-1)
        valid = (bn > 1e-9) & (rn[k] > 1e-9)
        cos = np.sum(b * real[k], -1) / np.where(valid, bn * rn[k], 1)
        return bool(np.all(np.where(valid, cos, 1.0) >= cos_thr))

    keys = [0]
    r, c = 0, 2
    while c < F:
        if forced[c - 1]:               # a step's key would be dropped: keep it
            r = c - 1
            keys.append(r)
            c = r + 2
        elif ok(r, c):
            c += 1
        else:
            r = c - 1
            keys.append(r)
            c = r + 2
    if keys[-1] != F - 1:
        keys.append(F - 1)
    return np.asarray(keys)


def keyed_clip(clip, keys):
    """The dense clip rebuilt from a subset of its frames (lerp T/S, slerp R between kept keys, at
    the frames' times; a clip's key times and morph weights are kept as they are)."""
    from ..clip import Clip
    from ..runtime.sampling import sample_frames
    keys = np.asarray(keys)
    f = np.arange(clip.num_frames)
    kt = clip.frame_times()
    i0 = np.clip(np.searchsorted(keys, f, side="right") - 1, 0, max(len(keys) - 2, 0))
    i1 = np.minimum(i0 + 1, len(keys) - 1)
    t0, t1 = kt[keys[i0]], kt[keys[i1]]
    span = np.where(t1 > t0, t1 - t0, 1)
    a = np.where(t1 > t0, np.clip((kt - t0) / span, 0, 1), (f >= keys[i1]).astype(float)).astype(np.float32)
    T, R, S = (np.ascontiguousarray(x[keys]) for x in (clip.translations, clip.rotations, clip.scales))
    p = sample_frames(T, R, S, i0, i1, a)
    return Clip(clip.name, clip.fps, *p, times=clip.times, morph_weights=clip.morph_weights)


class _Analysis:
    """Per-joint lever arms and chain depths of a clip, for the error budget shares."""

    def __init__(self, skeleton, clip, settings):
        # the raw poses where the error is measured: the frames, or, with explicit key times, the clip
        # sampled at them (right-continuous: at a step both keys' times give the later key's pose)
        pose = (Pose(clip.translations, clip.rotations, clip.scales) if clip.uniform
                else clip.sample(clip.frame_times(), loop=False))
        self.raw_world = pose_to_world_f64(skeleton, pose).astype(np.float64)
        pos = self.raw_world[..., :3, 3]
        J = skeleton.num_joints
        p = skeleton.parents
        shell = settings.shell_cm / settings.unit_cm
        reach = np.full(J, shell)
        # the farthest each joint gets from each of its ancestors (and itself), plus the shell
        from ._search import max_reach
        max_reach(np.ascontiguousarray(pos), np.asarray(p, np.int64), float(shell), reach)
        self.reach = reach
        self.skeleton = skeleton
        self.plans = {}         # what _Plan computes once per kept-key set (every packing shares it)

    def depth_share(self, animated):
        """Largest number of animated tracks on any root-to-joint chain (>= 1)."""
        p = self.skeleton.parents
        n = np.zeros(len(p))
        for j in range(len(p)):
            n[j] = animated[j] + (n[p[j]] if p[j] >= 0 else 0)
        return max(n.max(), 1.0)


def _rotation_layout(R, keys, seg_starts, packing):
    """The kept keys' quaternions (K, J, 4), which component is rebuilt (K, J) and what is stored of
    that choice (per key, per segment or nothing); :func:`_ranges.rotation_values` flips each key's
    sign so that its rebuilt component is >= 0."""
    Rk = R[keys]
    if packing == "drop_w":
        L = np.full(Rk.shape[:2], 3)
        stored = None
    elif packing == "smallest_three":
        L = np.argmax(np.abs(Rk), -1)
        stored = L.astype(np.uint8)
    elif packing == "segment_largest":
        nf = np.diff(seg_starts)
        g_of_k = np.repeat(np.arange(len(nf)), nf)
        # per segment and joint: the component whose smallest magnitude is largest (best conditioned)
        mins = np.minimum.reduceat(np.abs(Rk), seg_starts[:-1], axis=0)
        Lg = np.argmax(mins, -1)
        L = Lg[g_of_k]
        stored = Lg.astype(np.uint8)
    else:
        raise CompressionError(f"unknown quaternion packing {packing!r}")
    return np.ascontiguousarray(Rk, np.float32), np.ascontiguousarray(L, np.int64), stored


class _Plan:
    """Everything of an encoding that does not depend on the bit widths, for one (keys, packing):
    constant tracks, rotation layout, clip and segment ranges, error sensitivities, the stream
    layout and the values to quantize. The budget search then only picks widths and quantizes."""

    def __init__(self, skeleton, clip, keys, settings, analysis, packing):
        K, J = len(keys), clip.num_joints
        self.clip = clip
        seg_starts = np.unique(np.concatenate([np.arange(0, K, SEGMENT), [K]]))
        self.G = G = len(seg_starts) - 1
        starts = seg_starts[:-1]
        Rk, L, stored_L = _rotation_layout(clip.rotations, keys, seg_starts, packing)
        eps = settings.constant_eps
        shared = analysis.plans.get(keys.tobytes())
        if shared is None:
            full = {"t": clip.translations.astype(np.float64), "r": clip.rotations.astype(np.float64),
                    "s": clip.scales.astype(np.float64)}
            masks = {}
            for k in ("t", "s"):
                masks[k] = np.empty(J, np.bool_)
                constant_within(full[k], float(eps), masks[k])
            # a rotation is constant only up to sign; compare |dot| instead
            dots = np.abs(np.sum(full["r"] * full["r"][:1], -1))
            masks["r"] = np.all(dots >= 1 - eps * eps / 2 - 1e-12, axis=0) if eps > 0 else np.all(np.abs(full["r"] - full["r"][:1]) <= 0, axis=(0, 2))
            animated = sum((~masks[k]).astype(int) for k in masks)
            shared = analysis.plans[keys.tobytes()] = {"full": full, "masks": masks, "animated": animated}
        full, masks = shared["full"], shared["masks"]
        self.share = (settings.max_error_cm / settings.unit_cm) / analysis.depth_share(shared["animated"])
        # all frames kept: no key list is stored (the decoder uses 0..F-1)
        data = {"keys": (keys if K != clip.num_frames else np.zeros(0)).astype(np.uint32),
                "seg_starts": seg_starts.astype(np.uint32)}
        self.tracks = {}
        for kind in ("t", "r", "s"):
            if kind != "r" and kind in shared:       # translations and scales do not depend on the packing
                entries, track = shared[kind]
                data.update(entries)
                if track is not None:
                    self.tracks[kind] = track
                continue
            before = set(data)
            self._kind(kind, data, shared, masks, full, keys, seg_starts, starts, Rk, L, stored_L, analysis, eps)
            if kind != "r":
                shared[kind] = ({k: data[k] for k in data if k not in before}, self.tracks.get(kind))
        self.data = data
        self.meta = {"packing": packing, "threshold_deg": float(settings.threshold_deg), "segment": SEGMENT}
        self._size = None

    def _kind(self, kind, data, shared, masks, full, keys, seg_starts, starts, Rk, L, stored_L, analysis, eps):
        """The tables of one track kind into ``data`` and, when it has animated tracks, self.tracks."""
        K, G = len(keys), self.G
        mask = masks[kind]
        # 0 animated, 1 constant (stored once), 2 identity (stored nowhere: ACL's default tracks)
        first = np.abs(full[kind][0]) if kind == "r" else full[kind][0]     # q and -q are the same rotation
        ident = np.all(np.abs(first - IDENTITY[kind]) <= eps, -1) & mask
        state = mask.astype(np.uint8) + ident.astype(np.uint8)
        data[f"{kind}_const_mask"] = state
        data[f"{kind}_const"] = full[kind][0, mask & ~ident].astype(np.float32)
        na = int((~mask).sum())
        joints = np.nonzero(~mask)[0]
        if kind == "r":
            X = np.empty((K, na, 3), np.float32)                           # the stored components
            kL = np.empty((K, na), np.float32)                             # the rebuilt one (>= 0)
            rotation_values(Rk, L, joints, X, kL)
            data["r_largest"] = (pack_bits(stored_L[:, ~mask].ravel(), 2) if stored_L is not None
                                 else np.zeros(0, np.uint8))
        else:
            X = full[kind][keys][:, ~mask]
        if na == 0:
            for nm, shp in (("clip_min", (0, 3)), ("clip_ext", (0, 3))):
                data[f"{kind}_{nm}"] = np.zeros(shp, np.float32)
            data[f"{kind}_seg_range"] = np.zeros((G, 0, 6), np.uint8)
            data[f"{kind}_bits"] = np.zeros(0, np.uint8)
            data[f"{kind}_stream"] = np.zeros(0, np.uint8)
            return
        X = np.ascontiguousarray(X)
        cmin, cmax = np.empty((na, 3)), np.empty((na, 3))
        clip_range(X, cmin, cmax)                                         # X.min(0), X.max(0)
        cmin = cmin.astype(np.float32).astype(np.float64)
        cext = (cmax - cmin)
        cext = np.nextafter(cext.astype(np.float32), np.float32(np.inf)).astype(np.float64)   # float32 that encloses
        safe = np.where(cext > 0, cext, 1.0)
        smin, smax = np.empty((G, na, 3)), np.empty((G, na, 3))          # of u = (X - cmin) / safe
        segment_range(X, cmin, safe, np.asarray(seg_starts, np.int64), smin, smax)
        q8min = np.clip(np.floor(smin * 255 + 1e-9), 0, 255)
        q8max = np.clip(np.ceil(smax * 255 - 1e-9), 0, 255)
        q8max = np.maximum(q8max, q8min)
        lo = cmin + cext * q8min / 255.0                                  # (G, na, 3), as the decoder
        ext = cext * (q8max - q8min) / 255.0                              # computes them
        # the rounding error each block may have per unit of share, from its lever arm
        reach = analysis.reach[joints][None, :]
        if kind == "r":
            cond = np.empty((G, na), np.float32)
            segment_min(kL, np.asarray(seg_starts, np.int64), cond)
            sens = 2 * SQRT3 * reach / np.maximum(cond, 0.05)
        elif kind == "t":
            sens = np.full((G, na), SQRT3)
        else:
            sens = SQRT3 * reach * np.ones((G, 1))
        # the stream order of the values (block, val, lo, ext_safe) is built by :meth:`_stream` when an
        # encoding is written: most plans of a search are only evaluated, never written
        self.tracks[kind] = dict(sens=sens, e_need=ext.max(-1), seg_starts=seg_starts, na=na,
                                 # per (key, track, component) / (segment, track, component),
                                 # for the search's evaluator and the stream
                                 X=X, lo3=lo, ext3=ext, es3=np.where(ext > 0, ext, 1),
                                 L=L[:, ~mask] if kind == "r" else np.full((K, na), -1))
        data[f"{kind}_clip_min"] = cmin.astype(np.float32)
        data[f"{kind}_clip_ext"] = cext.astype(np.float32)
        data[f"{kind}_seg_range"] = np.concatenate([q8min, q8max - q8min], -1).astype(np.uint8)
        data[f"{kind}_bits"] = data[f"{kind}_stream"] = None                 # per encoding

    def nbytes(self, widths):
        """``encode(...).nbytes()`` of the encoding with bit widths {kind: (G, Ja)}, without encoding:
        only the stream lengths (and the header's varints of them) depend on the widths."""
        if self._size is None:
            data = dict(self.data)
            for kind, tr in self.tracks.items():
                data[f"{kind}_bits"] = pack_bits(np.zeros(tr["sens"].size, np.int64), 5)
                data[f"{kind}_stream"] = np.zeros(0, np.uint8)
            data["frame_times"] = self.clip.times
            data["morph_weights"] = self.clip.morph_weights
            cc = CompressedClip(self.clip.name, self.clip.fps, self.clip.num_frames, self.clip.num_joints, data,
                                dict(self.meta))
            blob, sizes = pack_sections(cc._stored())
            names = [n for n, _, _ in SECTIONS]
            self._size = (len(blob), sizes, {k: names.index(f"{k}_stream") for k in self.tracks})
        fixed, sizes, where = self._size
        sizes = list(sizes)
        nf = np.diff(np.asarray(self.data["seg_starts"], np.int64))[:, None]
        n = fixed
        for kind, i in where.items():
            nb_ = (int((np.asarray(widths[kind], np.int64) * 3 * nf).sum()) + 7) // 8
            sizes[i] = nb_
            n += nb_ + (-nb_) % 4
        return n + len(pack_header(self.clip.fps, self.clip.num_frames, self.clip.num_joints, self.meta, sizes))

    def widths(self, kind, scale, adjust=None):
        """Bits per (segment, animated track): the fewest whose rounding error fits the scaled share."""
        tr = self.tracks[kind]
        emax = self.share * np.broadcast_to(np.asarray(scale, float), (self.G,))[:, None] / tr["sens"]
        e_need = tr["e_need"]
        with np.errstate(divide="ignore", invalid="ignore"):
            b = np.ceil(np.log2(e_need / (2 * emax) + 1))
        b = np.where(e_need / 2 <= emax, 0, np.clip(b, 1, MAX_BITS)).astype(np.int64)
        if adjust is not None and kind in adjust:
            b = np.clip(b + adjust[kind], 0, MAX_BITS)
        return b

    @staticmethod
    def _stream(tr):
        """The values of a track kind in stream order (``block_layout``): their block (segment, track),
        value, segment minimum and extent (1 where 0), into ``tr`` once."""
        if "block" in tr:
            return
        na, X, lo, ext = tr["na"], tr["X"], tr["lo3"], tr["ext3"]
        k, a, c, block = block_layout(tr["seg_starts"], na)
        g = block // na
        e = ext[g, a, c]
        tr.update(block=block, val=X[k, a, c], lo=lo[g, a, c], ext_safe=np.where(e > 0, e, 1))

    def encode(self, scale, adjust=None):
        """The CompressedClip at a budget scale (per segment) and optional bit adjustments."""
        data = dict(self.data)
        for kind, tr in self.tracks.items():
            b = self.widths(kind, scale, adjust)
            self._stream(tr)
            widths = b.ravel()[tr["block"]]
            levels = (1 << widths) - 1
            qv = np.where(widths > 0, np.round((tr["val"] - tr["lo"]) / tr["ext_safe"] * levels), 0)
            qv = np.clip(qv, 0, levels).astype(np.int64)
            data[f"{kind}_bits"] = pack_bits(b.ravel(), 5)
            data[f"{kind}_stream"] = write_bits(qv, widths)
        # key times and morph weight tracks of the source, raw (float64 / float32, every source key)
        data["frame_times"] = self.clip.times
        data["morph_weights"] = self.clip.morph_weights
        return CompressedClip(self.clip.name, self.clip.fps, self.clip.num_frames, self.clip.num_joints, data,
                              dict(self.meta))


def _segment_of_frames(keys, seg_starts, F):
    k = np.clip(np.searchsorted(keys, np.arange(F), side="right") - 1, 0, len(keys) - 1)
    return np.searchsorted(seg_starts, k, side="right") - 1


SEED_STEP = 0.125     # the first step from a seeded start (log2 scale)
SEEDED, SEEDED_STEPS, SEEDED_TOL = True, 14, 1 / 64   # seeded bisection (False: the old schedule), its trials and bracket


class _Search:
    """The budget search of one (keys, packing): per segment, the largest share scale whose measured
    error (on that segment's frames) stays under the budget, a bisection in log space run for every
    segment at once (:meth:`bisect`); then greedy passes taking one bit off a track in every segment
    whose frames stay under budget (:meth:`refine`).

    ``fast`` answers each trial with the incremental Numba evaluator (``_search``: no bit stream,
    only the segments and joints a trial changes, every core); the reference mode encodes and
    measures the whole clip through the real sampler for every trial (the original search, kept
    for skeletons with scale compensation and as the tests' oracle). Both take the same decisions."""

    def __init__(self, skeleton, clip, keys, settings, analysis, packing, fast=True):
        K = len(keys)
        seg_starts = np.unique(np.concatenate([np.arange(0, K, SEGMENT), [K]]))
        self.G = G = len(seg_starts) - 1
        seg_of_f = _segment_of_frames(keys, seg_starts, clip.num_frames)
        self.first_frame = np.searchsorted(seg_of_f, np.arange(G))     # frames of a segment are contiguous
        self.budget = settings.max_error_cm
        self.skeleton, self.clip, self.settings, self.analysis = skeleton, clip, settings, analysis
        self.plan = plan = _Plan(skeleton, clip, keys, settings, analysis, packing)
        self.kinds = tuple(plan.tracks)
        self.ev = None
        if fast and not skeleton.compensates_scale:
            from ._search import Evaluator
            kt = (keys / clip.fps) if clip.times is None else clip.times[keys]
            self.ev = Evaluator(plan, skeleton, clip.frame_times(), kt, clip.fps, K == clip.num_frames and clip.uniform,
                                analysis.raw_world, seg_of_f, settings)
        self.best = None          # (nbytes, scale, adjust) of the smallest encoding that passed
        self.trials = 0

    def _widths(self, scale, adjust=None):
        return {kind: self.plan.widths(kind, scale, adjust) for kind in self.kinds}

    def trial(self, scale, adjust=None):
        """(pass per segment (G,), every segment passes, nbytes) of the encoding at a scale per
        segment and bit adjustments."""
        self.trials += 1
        if self.ev is not None:
            w = self._widths(scale, adjust)
            ok = self.ev.trial(w)
            return ok, bool(ok.all()), self.plan.nbytes(w)
        cc, err = self.materialize(scale, adjust)
        ok = np.maximum.reduceat(err["per_frame"], self.first_frame) <= self.budget
        return ok, err["max_cm"] <= self.budget, cc.nbytes()

    def materialize(self, scale, adjust=None):
        """(CompressedClip, measured error) of an encoding, through the real sampler."""
        cc = self.plan.encode(scale, adjust)
        s = self.settings
        return cc, measure_error(self.skeleton, self.clip, cc, s.unit_cm, s.shell_cm, self.analysis.raw_world)

    def _keep(self, passed, nbytes, scale, adjust=None):
        if passed and (self.best is None or nbytes < self.best[0]):
            self.best = (nbytes, np.array(scale), None if adjust is None else {k: v.copy() for k, v in adjust.items()})

    def seed_from(self, other):
        """log2 scale per segment to start :meth:`bisect` from: the answer of ``other`` (a finished
        search of the same clip) at each segment's first frame."""
        prev = np.log2(other.final)
        return prev[np.searchsorted(other.first_frame, self.first_frame, side="right") - 1]

    def bisect(self, steps=14, seed=None, tol=None):
        """Per segment, the largest log2 scale found to pass. From 0 (scale 1: every track at its share
        of the linear bound) by steps of +1 / -2 until bracketed, then halving, ``steps`` trials; or,
        with ``seed`` (G,), from there by steps of ±``SEED_STEP`` doubling until bracketed, then halving
        until the bracket is under ``tol`` in every segment (a segment already there stays at its
        passing end, so it is still checked against its neighbours' new widths)."""
        G, budget = self.G, self.budget
        lo = np.full(G, -np.inf)          # log2 scale known to pass (or -inf)
        hi = np.full(G, np.inf)           # log2 scale known to fail
        cur = np.zeros(G) if seed is None else np.clip(np.asarray(seed, float), -20, 12)
        up = np.full(G, 1.0 if seed is None else SEED_STEP)
        down = np.full(G, 2.0 if seed is None else SEED_STEP)
        first = True
        for _ in range(steps):
            at_most = cur <= -20
            if self.ev is not None and self.best is None and at_most.any():
                # a segment at the most bits that fails ends the search whatever the others do:
                # evaluate those first (the trial's other segments only if they all pass)
                self.trials += 1
                if not self.ev.trial(self._widths(2.0 ** cur), only=at_most)[at_most].all():
                    return None
                self.trials -= 1
            ok, passed, nbytes = self.trial(2.0 ** cur)
            if tol is not None:
                # a finished segment kept at its passing end that now fails (its neighbours' widths
                # moved): its end no longer passes, search down again
                lo = np.where(~ok & (cur == lo), -np.inf, lo)
            lo = np.where(ok, np.maximum(lo, cur), lo)
            hi = np.where(ok, hi, np.minimum(hi, cur))
            self._keep(passed, nbytes, 2.0 ** cur)
            if self.best is None and (hi <= -20).any():
                # a segment fails even at the most bits: no later trial (nor the final one) can pass
                return None
            # next point: double / halve until bracketed, then bisect
            nxt = np.where(np.isinf(hi), cur + up, np.where(np.isinf(lo), cur - down, (lo + hi) / 2))
            if seed is not None:
                up = np.where(np.isinf(hi), 2 * up, up)
                down = np.where(np.isinf(lo), 2 * down, down)
            elif tol is not None and first:
                # failing at scale 1 (the linear bound's own widths) is a packing that cannot hold
                # the budget there (drop-w near w = 0): try the most bits at once
                nxt = np.where(ok, nxt, -20.0)
            first = False
            if tol is not None:
                done = hi - lo <= tol
                if done.all():
                    break
                nxt = np.where(done, lo, nxt)
            nxt = np.clip(nxt, -20, 12)
            if np.array_equal(nxt, cur):    # at the ends of the range: the same trial again would change nothing
                break
            cur = nxt
        self.bracket = (lo, hi)
        # the passing scales of every segment together (segments interact only through interpolation)
        self.final = final = 2.0 ** np.where(np.isinf(lo), -20.0, lo)
        ok, passed, nbytes = self.trial(final)
        self._keep(passed, nbytes, final)
        return self.best

    def refine(self, passes):
        """Greedy per track: take one bit off a track in every segment whose frames stay under budget."""
        if self.best is None or not passes:
            return self.best
        final, G = self.final, self.G
        adjust = {kind: np.zeros((G, int((self.plan.data[f"{kind}_const_mask"] == 0).sum())), np.int64)
                  for kind in ("t", "r", "s")}
        ev = self.ev
        if ev is not None:
            ev.set_state(self._widths(final, adjust))
        for _ in range(passes):
            changed = False
            for kind in ("r", "t", "s"):
                for a in range(adjust[kind].shape[1]):
                    trial_adj = dict(adjust)
                    trial_adj[kind] = adjust[kind].copy()
                    trial_adj[kind][:, a] -= 1
                    if ev is not None:
                        self.trials += 1
                        col = self.plan.widths(kind, final, trial_adj)[:, a]
                        ok, moved = ev.trial_track(kind, a, col)
                        ev.commit_track(kind, a, col, ok, moved)
                    else:
                        ok = self.trial(final, trial_adj)[0]
                    if ok.any():
                        adjust[kind][ok, a] -= 1
                        changed = True
            if not changed:
                break
        if ev is not None:
            self.trials += 1
            passed, nbytes = bool(ev.seg_pass.all()), self.plan.nbytes(self._widths(final, adjust))
        else:
            _, passed, nbytes = self.trial(final, adjust)
        self._keep(passed, nbytes, final, adjust)
        return self.best

    def result(self):
        """(CompressedClip, measured error) of the best encoding found, or None."""
        if self.best is None:
            return None
        return self.materialize(self.best[1], self.best[2])


def compress_clip(skeleton, clip, settings: CompressionSettings = CompressionSettings(), fast=True):
    """Returns (CompressedClip, report dict). ``fast=False`` runs the reference search (every trial
    encoded and measured through the real sampler: the same result, many times slower)."""
    clip = clip.to_dense()
    if fast:
        from ..runtime import _kernels
        # the evaluator mirrors the Numba forward kinematics measure_error uses; wait for a background
        # warm-up rather than have it measure with the NumPy path meanwhile
        fast = _kernels.wait()
    if clip.num_joints != skeleton.num_joints:
        raise CompressionError(f"clip {clip.name!r} has {clip.num_joints} joints, skeleton {skeleton.num_joints}")
    analysis = _Analysis(skeleton, clip, settings)
    thresholds = [settings.threshold_deg] if not settings.search_threshold else \
        sorted({settings.threshold_deg, 0.0, 0.05, 0.2})
    packings = ["drop_w", "smallest_three", "segment_largest"] if settings.quat_packing == "auto" else [settings.quat_packing]
    # every candidate gets the (cheap) per-segment scale search; only the smallest is refined
    results, tried = [], []
    seen = set()
    # a uniform clip's analysis measured at its own frames: the Xiao scan's real bones from those
    bones = {"world": analysis.raw_world} if clip.uniform else {}
    prev = None             # the last finished search: its answers seed the next one's bisection
    for thr in thresholds:
        keys = xiao_keys(skeleton, clip, thr, bones)
        if keys.tobytes() in seen:          # a threshold that keeps the same frames encodes the same
            tried.append({"threshold_deg": thr, "packing": None, "bytes": None, "skipped": "same keys as a lower threshold"})
            continue
        seen.add(keys.tobytes())
        # the budget bounds the total error, or (with -t alone) the quantization error on top of the
        # dropped keyframes: then the target is the clip rebuilt from its kept keys
        target, an = clip, analysis
        if len(keys) < clip.num_frames:
            target = keyed_clip(clip, keys)
            if settings.budget_includes_keys:
                # the dropped keyframes alone must leave room for quantization: else skip this threshold
                e, every = _keys_alone_error(skeleton, clip, target, keys, settings, analysis.raw_world,
                                             0.5 * settings.max_error_cm)
                if e["max_cm"] > 0.5 * settings.max_error_cm:
                    tried.append({"threshold_deg": thr, "packing": None, "bytes": None,
                                  "skipped": f"keyframes alone {'' if every else '>= '}{e['max_cm']:.4g} cm"})
                    continue
                target = clip
            else:
                an = _Analysis(skeleton, target, settings)
        for packing in packings:
            search = _Search(skeleton, target, keys, settings, an, packing, fast)
            if SEEDED and prev is not None:
                r = search.bisect(steps=SEEDED_STEPS, seed=search.seed_from(prev), tol=SEEDED_TOL)
            else:
                r = search.bisect(tol=SEEDED_TOL if SEEDED else None)
            if hasattr(search, "final"):
                prev = search
            tried.append({"threshold_deg": thr, "packing": packing, "bytes": None if r is None else r[0]})
            if r is not None:
                results.append((r[0], thr, packing, keys, target, an, search))
    if not results:
        msg = f"clip {clip.name!r}: no setting meets the {settings.max_error_cm} cm budget"
        if settings.threshold_deg > 0 and not settings.search_threshold:
            e = measure_error(skeleton, clip, keyed_clip(clip, xiao_keys(skeleton, clip, settings.threshold_deg)),
                              settings.unit_cm, settings.shell_cm, analysis.raw_world)["max_cm"]
            msg += f" (the dropped keyframes of -t {settings.threshold_deg:g} alone give {e:.4g} cm: lower -t or raise --max-error)"
        raise CompressionError(msg)
    size, thr, packing, keys, target, an, search = min(results, key=lambda x: x[0])
    search.refine(settings.refine)
    cc, err = search.result()
    if err["max_cm"] > settings.max_error_cm and search.ev is not None:
        # the fast evaluator and the real sampler disagreed at the budget's edge: the reference search
        search = _Search(skeleton, target, keys, settings, an, packing, fast=False)
        search.bisect()
        search.refine(settings.refine)
        cc, err = search.result()
        fast = False
    cc.meta["threshold_deg"] = float(thr)
    if target is not clip:      # report the error against the raw clip
        err = measure_error(skeleton, clip, cc, settings.unit_cm, settings.shell_cm, analysis.raw_world)
    between = error_between_keys(skeleton, clip, cc, settings)
    size = cc.nbytes()
    raw = raw_bytes(clip)
    report = {"clip": clip.name, "frames": clip.num_frames, "keys_kept": int(len(cc.keys)), "joints": clip.num_joints,
              "threshold_deg": cc.meta["threshold_deg"], "packing": cc.meta["packing"],
              "mean_bits": _mean_bits(cc), "bytes": size, "raw_bytes": raw, "ratio": raw / size,
              **{k: v for k, v in err.items() if k != "per_frame"}, "per_frame_error": err["per_frame"],
              "max_cm_between_keys": between["max_cm"],
              "tried": tried, "search": "fast" if fast else "reference", "trials": search.trials}
    return cc, report


def _keys_alone_error(skeleton, clip, keyed, keys, settings, raw_world, limit):
    """(``measure_error`` of the clip rebuilt from its kept keys, True), or, when a sample of its
    dropped frames (every 8th) is already over ``limit`` cm, (the error at those frames, False): the
    full measurement's at those frames (each frame is sampled and measured alone), so its maximum is
    at most the full one's."""
    dropped = np.setdiff1d(np.arange(clip.num_frames), keys)[::8]
    if len(dropped) and len(dropped) * 4 < clip.num_frames:
        t = clip.frame_times()[dropped]
        e = measure_error(skeleton, _AtTimes(clip, t), _AtTimes(keyed, t), settings.unit_cm, settings.shell_cm,
                          raw_world[dropped])
        if e["max_cm"] > limit:
            return e, False
    return measure_error(skeleton, clip, keyed, settings.unit_cm, settings.shell_cm, raw_world), True


def raw_bytes(clip):
    """Bytes of the clip stored dense: 40 per joint and key (T, R, S as float32), plus its key times
    (float64) and morph weights (float32) when it has them."""
    n = 40 * clip.num_joints * clip.num_frames
    if getattr(clip, "times", None) is not None:
        n += 8 * clip.num_frames
    if getattr(clip, "morph_weights", None) is not None:
        n += clip.morph_weights.nbytes
    return n


class _AtTimes:
    """A clip seen at other times: ``measure_error`` measures at ``frame_times()``."""

    def __init__(self, clip, times):
        self.clip, self.times = clip, times

    def frame_times(self):
        return self.times

    def sample(self, times, loop=False):
        return self.clip.sample(times, loop=loop)


def probe_times(clip, n_random=64, seed=0):
    """Times between the source keys: every midpoint between two keys at different times, and
    seeded random times over the clip."""
    kt = clip.frame_times()
    mid = ((kt[1:] + kt[:-1]) / 2)[kt[1:] > kt[:-1]]
    rnd = np.random.default_rng(seed).uniform(0, clip.duration, n_random if clip.duration > 0 else 0)
    return np.sort(np.concatenate([mid, rnd]))


def error_between_keys(skeleton, raw_clip, lossy_clip, settings):
    """The error metric at :func:`probe_times` (between the source keys) instead of at them."""
    t = probe_times(raw_clip)
    if not len(t):
        return {"max_cm": 0.0}
    return measure_error(skeleton, _AtTimes(raw_clip, t), _AtTimes(lossy_clip, t), settings.unit_cm, settings.shell_cm)


def _mean_bits(cc):
    bits, w = [], []
    for kind in ("t", "r", "s"):
        b = cc.bits(kind).astype(float)
        if b.size:
            nf = np.diff(np.asarray(cc.data["seg_starts"], np.int64))[:, None]
            bits.append((b * nf).sum()); w.append((np.ones_like(b) * nf).sum())
    return float(sum(bits) / sum(w)) if w else 0.0


def compress_asset(asset: Asset, settings: CompressionSettings, progress=None):
    clips, reports = [], []
    for i, c in enumerate(asset.clips):
        if progress:
            progress(f"compressing clip {i + 1}/{len(asset.clips)} {c.name!r} ({c.num_frames} frames)")
        cc, rep = compress_clip(asset.skeleton, c, settings)
        clips.append(cc)
        reports.append(rep)
    return Asset(asset.skeleton, clips, asset.meshes, asset.skins, asset.source, dict(asset.meta),
                 user_chunks=list(asset.user_chunks)), reports
