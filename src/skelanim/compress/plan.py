"""The encoder's plan of one (kept keys, quaternion packing): what does not depend on the bit widths
(constant tracks, the rotation layout, clip and segment ranges, each block's error sensitivity, the
size model), and the encoding at given widths. The budget search (``budget_search``) only picks the
widths."""
from __future__ import annotations

import numpy as np

from ..errors import CompressionError
from ..runtime import Pose
from ..runtime.local_to_world import pose_to_world_f64
from .bits import write_bits, pack_bits, MAX_BITS
from .clip import CompressedClip
from .layout import SECTIONS, pack_header, pack_sections
from ._ranges import clip_range, constant_within, rotation_constant, rotation_values, segment_min, segment_range, stream_values

SEGMENT = 16
IDENTITY = {"t": np.zeros(3), "r": np.array([0, 0, 0, 1.0]), "s": np.ones(3)}
SQRT3 = np.sqrt(3.0)


class _Analysis:
    """Per-joint lever arms and chain depths of a clip, for the error budget shares."""

    def __init__(self, skeleton, clip, settings):
        # the raw poses where the error is measured: the frames, or, with explicit key times, the clip
        # sampled at them (right-continuous: at a step both keys' times give the later key's pose)
        pose = (Pose(clip.translations, clip.rotations, clip.scales) if clip.uniform
                else clip.sample(clip.frame_times(), loop=False))
        # (F, J, 3, 4) float32 as pose_to_world_f64 rounds them, without the constant last row (the
        # error kernels read rows 0-2: a quarter less memory traffic in every trial); they take the
        # differences in float64 (a float64 copy would hold the same values in twice the traffic)
        self.raw_world = np.ascontiguousarray(pose_to_world_f64(skeleton, pose)[:, :, :3, :])
        J = skeleton.num_joints
        p = skeleton.parents
        shell = settings.shell_cm / settings.unit_cm
        reach = np.full(J, shell)
        # the farthest each joint gets from each of its ancestors (and itself), plus the shell
        from ._reach import max_reach, max_reach_par
        from ..threads import kernel_threads
        n = kernel_threads()
        if n > 1 and self.raw_world.shape[0] * J >= 8192:
            max_reach_par(self.raw_world, np.asarray(p, np.int64), float(shell), reach, n)
        else:
            max_reach(self.raw_world, np.asarray(p, np.int64), float(shell), reach)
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
    sign so that its rebuilt component is >= 0. Every frame kept: R itself (no copy); the
    components as int8."""
    Rk = R if len(keys) == len(R) else R[keys]          # keys are sorted and distinct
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
    return np.ascontiguousarray(Rk, np.float32), np.ascontiguousarray(L, np.int8), stored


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
        # float32 as the clip holds it: the kernels widen each value to float64 (no float64 copies of
        # the whole clip, 6.7 MB on cmu_01_01)
        full = {"t": clip.translations, "r": clip.rotations, "s": clip.scales}
        if shared is None:
            masks = {}
            for k in ("t", "s"):
                masks[k] = np.empty(J, np.bool_)
                constant_within(full[k], float(eps), masks[k])
            # a rotation is constant only up to sign; compare |dot| instead
            if eps > 0:
                masks["r"] = np.empty(J, np.bool_)
                rotation_constant(full["r"], 1 - eps * eps / 2 - 1e-12, masks["r"])
            else:
                masks["r"] = np.all(np.abs(full["r"] - full["r"][:1]) <= 0, axis=(0, 2))
            animated = sum((~masks[k]).astype(int) for k in masks)
            shared = analysis.plans[keys.tobytes()] = {"masks": masks, "animated": animated}
        masks = shared["masks"]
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
        self._cat = None        # widths_all's tables: the kinds' sensitivities and needs side by side

    def _kind(self, kind, data, shared, masks, full, keys, seg_starts, starts, Rk, L, stored_L, analysis, eps):
        """The tables of one track kind into ``data`` and, when it has animated tracks, self.tracks."""
        K, G = len(keys), self.G
        mask = masks[kind]
        # 0 animated, 1 constant (stored once), 2 identity (stored nowhere: ACL's default tracks)
        first = full[kind][0].astype(np.float64)
        first = np.abs(first) if kind == "r" else first                    # q and -q are the same rotation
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
            X = full[kind][keys][:, ~mask].astype(np.float64)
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
        self.tracks[kind] = dict(sens=sens, e_need=ext.max(-1), seg_starts=seg_starts, na=na, joints=joints,
                                 # per (key, track, component) / (segment, track, component),
                                 # for the search's evaluator and the stream
                                 X=X, lo3=lo, ext3=ext, es3=np.where(ext > 0, ext, 1),
                                 L=L[:, ~mask] if kind == "r" else np.full((K, na), -1, np.int8))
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
        """Bits per (segment, animated track) (G, Ja): the fewest whose rounding error fits the scaled
        share, plus ``adjust[kind]`` (G, Ja), clipped to 0..MAX_BITS (the refinement takes a track's
        column as the widths without adjustment plus its own, clipped: the same integers)."""
        tr = self.tracks[kind]
        sens, e_need = tr["sens"], tr["e_need"]
        adj = None if adjust is None else adjust.get(kind)
        emax = self.share * np.broadcast_to(np.asarray(scale, float), (self.G,))[:, None] / sens
        with np.errstate(divide="ignore", invalid="ignore"):
            b = np.ceil(np.log2(e_need / (2 * emax) + 1))
        b = np.where(e_need / 2 <= emax, 0, np.clip(b, 1, MAX_BITS)).astype(np.int64)
        if adj is not None:
            b = np.clip(b + adj, 0, MAX_BITS)
        return b

    def widths_all(self, scale, adjust=None):
        """:meth:`widths` of every kind {kind: (G, Ja)}, in one pass over the kinds' columns side by
        side (the same elementwise arithmetic: the same integers; a third of the NumPy calls)."""
        if not self.tracks:
            return {}
        if self._cat is None:
            kinds = tuple(self.tracks)
            cols = np.cumsum([0] + [self.tracks[k]["sens"].shape[1] for k in kinds])
            self._cat = (kinds, cols, np.concatenate([self.tracks[k]["sens"] for k in kinds], 1),
                         np.concatenate([self.tracks[k]["e_need"] for k in kinds], 1))
        kinds, cols, sens, e_need = self._cat
        emax = self.share * np.broadcast_to(np.asarray(scale, float), (self.G,))[:, None] / sens
        with np.errstate(divide="ignore", invalid="ignore"):
            b = np.ceil(np.log2(e_need / (2 * emax) + 1))
        b = np.where(e_need / 2 <= emax, 0, np.clip(b, 1, MAX_BITS)).astype(np.int64)
        if adjust is not None and any(k in adjust for k in kinds):
            adj = np.concatenate([adjust[k] if k in adjust else np.zeros((self.G, cols[i + 1] - cols[i]), np.int64)
                                  for i, k in enumerate(kinds)], 1)
            b = np.clip(b + adj, 0, MAX_BITS)
        return {k: np.ascontiguousarray(b[:, cols[i]:cols[i + 1]]) for i, k in enumerate(kinds)}

    def encode(self, scale, adjust=None):
        """The CompressedClip at a budget scale (per segment) and optional bit adjustments."""
        data = dict(self.data)
        for kind, tr in self.tracks.items():
            b = self.widths(kind, scale, adjust)
            n = tr["X"].size
            qv, widths = np.empty(n, np.int64), np.empty(n, np.int64)
            stream_values(tr["X"], tr["lo3"], tr["ext3"], np.asarray(tr["seg_starts"], np.int64),
                          np.ascontiguousarray(b, np.int64), qv, widths)
            data[f"{kind}_bits"] = pack_bits(b.ravel(), 5)
            data[f"{kind}_stream"] = write_bits(qv, widths)
        # key times and morph weight tracks of the source, raw (float64 / float32, every source key)
        data["frame_times"] = self.clip.times
        data["morph_weights"] = self.clip.morph_weights
        return CompressedClip(self.clip.name, self.clip.fps, self.clip.num_frames, self.clip.num_joints, data,
                              dict(self.meta))
