"""Time and fade scheduling of the layer stack: the per-slot state, the layer API, weights and times.

A *layer* is a clip with its own time (an unbounded phase mapped onto the clip by its loop mode), a
time scale, a weight that follows a schedule (from → to over a duration, on the character's fade
clock), a joint mask and a mode (override or additive). A cross-fade is two scheduled weight
changes: the layer faded from goes 1 → 0 (and is released at 0), the one faded to 0 → 1; the
design's frozen transition is the same with the faded-from layer's time held. Every character also
has the controls of the design's Time Controller, which act on all its layers at once: ``speed``,
``direction`` (+1 / −1) and ``playing``. Blend spaces (phase-synchronized groups of slots) and the
events / user curves of the layers' clips are scheduled here too.

State is a struct of arrays, ``(N,)`` per character and ``(N, L)`` per layer slot; :meth:`advance`
moves everything with array formulas. The per-character controls and the checks of what callers
give are :mod:`skelanim.playback.controls`. :class:`~skelanim.playback.layers.LayerStack` adds the pose
evaluation (sampling, blending, root motion, IK) on top.

Time semantics (compared with three.js r187 ``AnimationAction._updateTime`` / the mixer's fade
interpolants): a layer's phase advances by ``dt · speed · direction · time_scale`` while playing
(``ONCE`` clamps the phase, so a reversed clip at its start stays at 0 and is finished); the fade
clock advances by ``dt`` while playing, negative ``dt`` included and unclamped (like the mixer's
time: a fade rewound to before its start is at its start weight).
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError, TimeError
from ..runtime import _kernels
from ..runtime.blending import OVERRIDE, ADDITIVE
from .controls import (Controls, _first, _per_character, check_crowd_memory, check_duration, check_finite_time,
                       check_layer_weight)
from .time_controller import LoopMode, advance_phase, phase_to_time

def _compiled():
    """The compiled schedule formulas (:mod:`skelanim.runtime._stack_kernels`), or None (NumPy)."""
    global _stack_kernels
    if not _kernels.available():
        return None
    if _stack_kernels is None:
        from ..runtime import _stack_kernels as K
        _stack_kernels = K
    return _stack_kernels


_stack_kernels = None


FREE, BASE, USER = 0, 1, 2          # slot roles: empty, a base clip (cross-faded), a user layer
MODES = {"override": OVERRIDE, "additive": ADDITIVE}


def _mode(m):
    if isinstance(m, str):
        if m.lower() not in MODES:
            raise DataError(f"unknown layer mode {m!r} (override, additive)")
        return MODES[m.lower()]
    if int(m) not in (OVERRIDE, ADDITIVE):
        raise DataError(f"unknown layer mode {m!r} (override, additive)")
    return int(m)



MAX_DT = 1e12     # seconds a step may take: float64 phases keep ~0.1 ms there; applied root motion stays finite


def _largest(x) -> float:
    """max |x| of an array (NaN if any is NaN), without a temporary array."""
    x = np.asarray(x)
    return max(abs(float(x.max())), abs(float(x.min()))) if x.size else 0.0

class LayerSchedule(Controls):
    """The slots of N characters × L layers over ``self.bank`` (a :class:`~skelanim.clip.ClipBank`
    set by the subclass before :meth:`_init_slots`)."""

    def _init_slots(self, skeleton, n, clip, time, speed, loop, threshold):
        import numbers
        if isinstance(n, bool) or not isinstance(n, numbers.Integral):
            raise DataError(f"n, the number of characters, must be a whole number, got {n!r}")
        n = int(n)
        if n < 1:
            raise DataError(f"a crowd needs at least one character, got {n}")
        if self.bank.num_joints != skeleton.num_joints:
            raise DataError(f"clips have {self.bank.num_joints} joints, the skeleton {skeleton.num_joints}")
        check_crowd_memory(n, skeleton.num_joints)
        self.n = n
        self._loop = LoopMode.parse(loop)
        self.threshold = float(threshold)
        clip = _per_character(self._clip_id(clip), (n,), "clip")
        speed = _per_character(check_finite_time(speed, "speed"), (n,), "speed")
        phase = _per_character(check_finite_time(time, "time"), (n,), "time")
        # per character: the Time Controller's controls (validated properties), and which slot is the base clip
        self.speed = speed
        self.direction = 1.0
        self.playing = True
        self.primary = np.zeros(n, np.int64)
        # per layer slot
        L = 2
        self.clip_ids = np.full((n, L), -1, np.int64)
        self.phases = np.zeros((n, L), np.float64)
        self.loops = np.full((n, L), int(self._loop), np.int8)
        self.time_scale = np.ones((n, L), np.float64)
        self.frozen = np.zeros((n, L), bool)
        self.role = np.zeros((n, L), np.int8)
        self.modes = np.zeros((n, L), np.int8)
        self.mask_idx = np.zeros((n, L), np.int64)
        self.w_from = np.zeros((n, L), np.float64)
        self.w_to = np.zeros((n, L), np.float64)
        self.w_clock = np.zeros((n, L), np.float64)
        self.w_span = np.zeros((n, L), np.float64)
        self.release = np.zeros((n, L), bool)        # freed when its weight schedule ends at 0
        self.sync = np.full((n, L), -1, np.int64)     # blend-space group of the slot (-1: none)
        self.sync_k = np.zeros((n, L), np.int64)      # which clip of the group's space
        self.w_scale = np.ones((n, L), np.float64)    # the blend space's weight of the slot
        self._groups = []
        self._tracks = {}                 # clip index -> ClipTracks (events, user curves)
        self.fired = []                   # events crossed by the last update (see advance)
        self.clip_ids[:, 0] = clip
        self.phases[:, 0] = phase
        self.role[:, 0] = BASE
        self.w_from[:, 0] = self.w_to[:, 0] = 1.0
        self.masks = np.ones((1, skeleton.num_joints), np.float32)   # mask 0: every joint
        self._cursor = np.zeros((n, L), np.int64)
        self._buf = None

    # ------------------------------------------------------------------ slots
    @property
    def num_slots(self) -> int:
        return self.clip_ids.shape[1]

    def _grow(self):
        extra = {"clip_ids": -1, "phases": 0.0, "loops": int(self._loop), "time_scale": 1.0, "frozen": False,
                 "role": FREE, "modes": 0, "mask_idx": 0, "w_from": 0.0, "w_to": 0.0, "w_clock": 0.0,
                 "w_span": 0.0, "release": False, "_cursor": 0, "sync": -1, "sync_k": 0, "w_scale": 1.0}
        for name, fill in extra.items():
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.full((self.n, 1), fill, a.dtype)], 1))
        self._buf = None

    def _free_slots(self, idx):
        """One free slot per character of ``idx`` (grows the stack when a character has none)."""
        while True:
            free = self.clip_ids[idx] < 0
            if free.any(1).all():
                return np.argmax(free, 1)
            self._grow()

    def _clear(self, idx, slots):
        self.clip_ids[idx, slots] = -1
        self.role[idx, slots] = FREE
        self.release[idx, slots] = False
        self.frozen[idx, slots] = False
        self.w_from[idx, slots] = self.w_to[idx, slots] = 0.0
        self.sync[idx, slots] = -1
        self.w_scale[idx, slots] = 1.0

    def _which(self, which):
        if which is None:
            return np.arange(self.n)
        w = np.asarray(which)
        if w.size == 0 and w.dtype != bool:       # [] : nobody
            return np.arange(0)
        if w.dtype == bool and w.shape != (self.n,):
            raise DataError(f"a mask of characters has one boolean per character ({self.n}), got shape {w.shape}")
        if w.dtype != bool and (w.dtype.kind not in "iu" or (w.size and not (-self.n <= w.min() and w.max() < self.n))):
            raise DataError(f"characters are chosen by a mask of {self.n} booleans or indices in 0..{self.n - 1}, "
                            f"got {'indices out of range' if w.dtype.kind in 'iu' else f'an array of {w.dtype}'}")
        return np.arange(self.n)[w]

    def _slot_ids(self, slots, idx, what):
        """Layer slots (int64, one per character of ``idx``), or a DataError naming ``what`` and the slot
        when one is not a slot of the stack."""
        a = np.asarray(slots)
        if a.dtype.kind not in "iu" or a.dtype == bool:
            if a.dtype.kind == "f" and np.isfinite(a).all() and (a == np.round(a)).all():
                a = a.astype(np.int64)
            else:
                raise DataError(f"{what}: a layer is chosen by its slot (the int add_layer returned), got {slots!r}"[:300])
        try:
            sl = np.broadcast_to(a.astype(np.int64), idx.shape)
        except ValueError:
            raise DataError(f"{what}: one layer slot or one per character chosen ({len(idx)}), got shape {a.shape}") from None
        L = self.num_slots
        if sl.size and (sl.min() < 0 or sl.max() >= L):
            bad = int(sl.min() if sl.min() < 0 else sl.max())
            raise DataError(f"{what}: no layer {bad}: the stack has {L} layer slots (0..{L - 1}), "
                            f"{self._live_listing(idx)}")
        return sl

    def _live_listing(self, idx):
        live = np.nonzero((self.clip_ids[idx] >= 0).any(0))[0]
        return f"holding layers {', '.join(map(str, live))}" if len(live) else "none holding a layer"

    def add_mask(self, weights) -> int:
        """Register per-joint weights (J,) in [0, 1] (see :mod:`skelanim.runtime.masks`); returns its id."""
        w = np.asarray(weights, np.float32)
        if w.shape != (self.skeleton.num_joints,):
            raise DataError(f"a mask has one weight per joint ({self.skeleton.num_joints}), got shape {w.shape}")
        if not np.isfinite(w).all() or (w < 0).any() or (w > 1).any():
            raise DataError("mask weights must lie in [0, 1]")
        self.masks = np.concatenate([self.masks, w[None]])
        return len(self.masks) - 1

    def _mask_id(self, mask):
        if mask is None:
            return 0
        if np.ndim(mask) == 0:
            m = int(mask)
            if not 0 <= m < len(self.masks):
                raise DataError(f"no mask {m} (have {len(self.masks)})")
            return m
        return self.add_mask(mask)

    def _clip_id(self, clip):
        """Clip ids (int64) from a name, an index, or an array of names / indices; unknown names
        suggest the closest ones (:func:`skelanim.clip.clip_index`)."""
        from ..clip import clip_indices
        return clip_indices(self.bank.names, clip)

    # ------------------------------------------------------------------ layer API
    def add_layer(self, clip, which=None, weight=1.0, mode="override", mask=None, time=0.0, time_scale=1.0,
                  loop=None, fade_in=0.0) -> np.ndarray:
        """Add a user layer to characters ``which`` (default all): ``clip`` (name or index), its
        start time (s), ``weight`` (reached over ``fade_in`` s), ``mode`` override / additive,
        ``mask`` (per-joint weights (J,) or a mask id). Returns the slot of each character (k,).
        ``time_scale`` (the layer's rate factor) and ``loop`` (default the stack's).
        ``weight`` outside [0, 1] (or NaN) is a DataError; ``time``, ``time_scale`` or ``fade_in``
        NaN or inf (or a negative ``fade_in``) a TimeError naming it; all raised before any slot is taken."""
        check_layer_weight(weight)
        idx = self._which(which)
        cid = _per_character(self._clip_id(clip), idx.shape, "add_layer clip")
        m = _mode(mode)
        lm = int(self._loop if loop is None else LoopMode.parse(loop))
        t0 = check_finite_time(time, "add_layer time", idx.shape)
        ts = check_finite_time(time_scale, "add_layer time_scale", idx.shape)
        fi = check_duration(fade_in, "add_layer fade_in", idx.shape)
        mk = self._mask_id(mask)
        slots = self._free_slots(idx)
        self.clip_ids[idx, slots] = cid
        self.phases[idx, slots] = t0
        self._phase_set(idx, slots)
        self.loops[idx, slots] = lm
        self.time_scale[idx, slots] = ts
        self.frozen[idx, slots] = False
        self.role[idx, slots] = USER
        self.modes[idx, slots] = m
        self.mask_idx[idx, slots] = mk
        self.release[idx, slots] = False
        self._cursor[idx, slots] = 0
        self._schedule(idx, slots, 0.0, weight, fi)     # (w_from is the target where there is no fade)
        return slots

    def _schedule(self, idx, slots, w0, w1, duration, what="fade duration"):
        d = check_duration(duration, what, np.shape(idx))
        w0 = np.broadcast_to(np.asarray(w0, np.float64), np.shape(idx))
        w1 = np.broadcast_to(np.asarray(w1, np.float64), np.shape(idx))
        check_layer_weight(w1)
        w0 = np.clip(w0, 0.0, 1.0)      # the current weight (rounding may leave it an ulp outside)
        self.w_from[idx, slots] = np.where(d > 0, w0, w1)
        self.w_to[idx, slots] = w1
        self.w_clock[idx, slots] = 0.0
        self.w_span[idx, slots] = d

    def set_weight(self, slots, weight, which=None, duration=0.0):
        """Schedule layer ``slots`` of characters ``which`` to reach ``weight`` in ``duration`` s
        (from its current weight; the fade clock runs while the character plays). ``weight`` in
        [0, 1] (else a DataError naming it); a slot that is not one of the stack's, or holds no layer
        for any character chosen, is a DataError too (characters whose slot is free are left alone)."""
        check_layer_weight(weight)
        idx = self._which(which)
        sl = self._slot_ids(slots, idx, "set_weight")
        live = self.clip_ids[idx, sl] >= 0
        if len(idx) and not live.any():
            raise DataError(f"set_weight: layer {int(sl[0]) if (sl == sl[0]).all() else _first(sl)} holds no layer "
                            f"(removed, or never added): {self._live_listing(idx)}")
        w = np.broadcast_to(check_layer_weight(weight), idx.shape)
        d = np.broadcast_to(check_finite_time(duration, "set_weight duration", idx.shape), idx.shape)
        idx, sl, w, d = idx[live], sl[live], w[live], d[live]
        self._schedule(idx, sl, self.weights[idx, sl], w, d, "set_weight duration")

    def remove_layer(self, slots, which=None, fade_out=0.0):
        """Fade layer ``slots`` of ``which`` out over ``fade_out`` s and free it (at once for 0). A
        slot that is not one of the stack's is a DataError; one already free is left as it is."""
        idx = self._which(which)
        sl = self._slot_ids(slots, idx, "remove_layer")
        fo = check_duration(fade_out, "remove_layer fade_out", idx.shape)
        base = (self.role[idx, sl] == BASE) & (sl == self.primary[idx])
        if base.any():
            raise DataError(f"remove_layer: layer {int(sl[base][0])} is the base clip of characters "
                            f"{_first(idx[base])}: the base layer is replaced with crossfade_to, not removed")
        if np.all(fo <= 0):
            self._clear(idx, sl)
            return
        self._schedule(idx, sl, self.weights[idx, sl], 0.0, fo, "remove_layer fade_out")
        self.release[idx, sl] = True

    def crossfade_to(self, which, clip=None, duration=1.0, frozen=True):
        """Cross-fade characters ``which`` (mask or indices) from their base clip to ``clip``
        (index or name; default: the next clip): a new base layer 0 → 1, starting at the new clip's
        time 0, and the old one 1 → 0 over ``duration`` s; ``frozen`` holds the old clip's time (the
        design's frozen transition). A fade
        still running is not cut: every base layer fades out from the weight it has now, together,
        while the new one fades in, so the pose goes on from the blend on screen (Unity's
        CrossFade; before, the running fade jumped to its target first: a 0.17-0.24 m pop of a
        joint in one frame)."""
        idx = self._which(which)
        if idx.size == 0:
            return
        d = np.broadcast_to(np.asarray(duration, np.float64), idx.shape)
        if not np.isfinite(d).all() or (d < 0).any():
            raise TimeError("cross-fade duration must be finite and >= 0")
        old = self.primary[idx]
        cur = self.clip_ids[idx, old]
        new = (cur + 1) % len(self.bank) if clip is None else _per_character(self._clip_id(clip), idx.shape, "clip")
        # every base layer now on (the primary and those a running fade is taking out) fades out
        # from its current weight: the weights go on summing to what they sum to now
        w_now = self.weights[idx]
        stale = ((self.role[idx] == BASE) & (self.clip_ids[idx] >= 0)
                 & (np.arange(self.num_slots)[None] != old[:, None]))
        r, c = np.nonzero(stale)
        slots = self._free_slots(idx)
        self.clip_ids[idx, slots] = new
        self.phases[idx, slots] = 0.0
        self._phase_set(idx, slots)
        self.loops[idx, slots] = self.loops[idx, old]
        self.time_scale[idx, slots] = 1.0
        self.frozen[idx, slots] = False
        self.role[idx, slots] = BASE
        self.modes[idx, slots] = OVERRIDE
        self.mask_idx[idx, slots] = self.mask_idx[idx, old]
        self.release[idx, slots] = False
        self._cursor[idx, slots] = 0
        self._schedule(idx, slots, 0.0, 1.0, d)
        fading = d > 0
        scale = self.w_scale[idx, old]
        self._schedule(idx, old, w_now[np.arange(len(idx)), old] / np.where(scale > 0, scale, 1.0), 0.0, d)
        self.release[idx, old] = True
        self.frozen[idx, old] = frozen
        if len(r):
            sc = self.w_scale[idx[r], c]
            self._schedule(idx[r], c, w_now[r, c] / np.where(sc > 0, sc, 1.0), 0.0, d[r])
            self.release[idx[r], c] = True
        self.primary[idx] = slots
        done = ~fading
        if done.any():
            self._clear(idx[done], old[done])
            gone = done[r]
            self._clear(idx[r][gone], c[gone])

    # ------------------------------------------------------------------ events and user curves
    def set_tracks(self, tracks):
        """Events and user curves per clip: {clip name: :class:`~skelanim.tracks.ClipTracks`}
        (e.g. ``asset.tracks``), replacing those set before. A name that is no clip of the stack (a
        typo would leave its events silent) and an event past its clip's end are DataErrors, raised
        before anything changes; to give a stack of some of an asset's clips their tracks, pass
        ``{k: v for k, v in asset.tracks.items() if k in names}``."""
        from ..clip import clip_index
        from ..tracks import ClipTracks, check_within
        out = {}
        for name, t in dict(tracks).items():
            try:
                cid = clip_index(self.bank.names, name)
            except DataError as e:
                raise DataError(f"set_tracks: {e.problem}") from None
            if not isinstance(t, ClipTracks):
                raise DataError(f"set_tracks: clip {name!r} maps to a {type(t).__name__}, not a ClipTracks")
            if cid in out:
                raise DataError(f"set_tracks: clip {self.bank.names[cid]!r} is given twice")
            check_within(t, float(self.bank.durations[cid]))
            out[cid] = t
        self._tracks = out

    def _phase_set(self, rows, slots):
        """Phases set by hand (a new layer, a cross-fade, a seek): playback from 0 there fires an
        event at 0 again (:meth:`_fire`)."""
        back = getattr(self, "_back_at_start", None)
        if back is not None and back.shape == self.phases.shape:
            back[rows, slots] = False

    def _fire(self, old):
        """Events crossed between ``old`` and the new phases, for every live layer of weight > 0:
        a list of (character, slot, clip name, event name, times crossed), in slot order."""
        from ..tracks import crossings
        out = []
        live = (self.clip_ids >= 0) & (self.weights > 0)
        # a slot that arrived at 0 on an earlier update (in reverse, or forward at a repeating clip's
        # seam) fired its event at 0 then: leaving 0 forward does not fire it again (unless the phase
        # was set since: a seek, a new layer)
        prev, back = getattr(self, "_fired_phases", None), getattr(self, "_back_at_start", None)
        held = np.zeros(old.shape, bool)           # back at 0 since an update that fired it, not set since
        if prev is not None and prev.shape == old.shape and back.shape == old.shape:
            held = back & (old == prev)
        again = ~held
        self._fired_phases = self.phases.copy()
        self._back_at_start = (self.phases == 0) & ((self.phases != old) | held)   # arriving at 0 fires it
        for cid, tr in self._tracks.items():       # a loop over clips with events
            if not len(tr.event_times):
                continue
            r, c = np.nonzero(live & (self.clip_ids == cid))
            if not len(r):
                continue
            loops = self.loops[r, c]
            for mode in np.unique(loops):
                sel = loops == mode
                cnt = crossings(tr.event_times, old[r[sel], c[sel]], self.phases[r[sel], c[sel]],
                                self.bank.durations[cid], int(mode), start=again[r[sel], c[sel]])
                for i, e in zip(*np.nonzero(cnt)):
                    out.append((int(r[sel][i]), int(c[sel][i]), self.bank.names[cid], tr.event_names[e], int(cnt[i, e])))
        out.sort(key=lambda x: (x[0], x[1]))
        return out

    def curve(self, name: str) -> np.ndarray:
        """User curve ``name`` per character (N,): the weighted mean over the override layers whose
        clip has it (NaN where none has)."""
        times = self.layer_times()
        w = self.weights
        acc, tot = np.zeros(self.n), np.zeros(self.n)
        for cid, tr in self._tracks.items():
            if name not in tr.curves:
                continue
            on = (self.clip_ids == cid) & (self.modes == OVERRIDE) & (w > 0)
            r, c = np.nonzero(on)
            np.add.at(acc, r, w[r, c] * tr.value(name, times[r, c]))
            np.add.at(tot, r, w[r, c])
        return np.where(tot > 0, acc / np.where(tot > 0, tot, 1), np.nan)

    # ------------------------------------------------------------------ blend spaces
    def add_blend_space(self, space, param, which=None, weight=1.0, fade_in=0.0, mask=None, phase=0.0) -> int:
        """Add a :class:`~skelanim.playback.blend_space.BlendSpace` to characters ``which``: one slot
        per clip, weights from ``param`` ((k,) or (k, 2), see :meth:`set_blend_param`), times phase
        synchronized (normalized ``phase`` in cycles). Returns the group id. ``weight`` in [0, 1]
        (else a DataError naming it, before the group is added)."""
        check_layer_weight(weight)
        idx = self._which(which)
        ids = np.array([self._clip_id(c) for c in space.clips], np.int64)
        d = self.bank.durations[ids]
        if (d <= 0).any():
            raise DataError("blend space clips must have a duration > 0")
        phase = check_finite_time(phase, "add_blend_space phase", idx.shape)
        fi = check_duration(fade_in, "add_blend_space fade_in", idx.shape)
        mask = self._mask_id(mask)           # one mask for the space's slots (registered once)
        dims = space.dims
        p = np.asarray(param, np.float64)
        if not np.isfinite(p).all() or p.size not in (dims, len(idx) * dims):
            raise DataError(f"add_blend_space param: finite, {dims} value(s) for every character or per character "
                            f"chosen ({len(idx)}), got {np.shape(param)}")
        g = len(self._groups)
        N = self.n
        grp = {"space": space, "clips": ids, "durations": d, "phase": np.zeros(N), "param": np.zeros((N, space.dims)),
               "members": np.zeros(N, bool)}
        self._groups.append(grp)
        grp["members"][idx] = True
        grp["phase"][idx] = phase
        for k, cid in enumerate(ids):
            sl = self.add_layer(int(cid), which=idx, weight=weight, mask=mask, fade_in=fi, loop=LoopMode.REPEAT)
            self.sync[idx, sl] = g
            self.sync_k[idx, sl] = k
        self.set_blend_param(g, param, which=idx)
        self._advance_group(g, 0.0)
        return g

    def remove_blend_space(self, group: int, which=None, fade_out=0.0):
        """Fade blend-space ``group`` out of characters ``which`` (its slots are released at 0)."""
        idx = self._which(which)
        self._group(group, "remove_blend_space")
        r, c = np.nonzero((self.sync[idx] == group) & (self.clip_ids[idx] >= 0))
        if len(r):
            self.remove_layer(c, which=idx[r], fade_out=fade_out)

    def _group(self, group, what):
        """Blend-space group ``group``'s record, or a DataError naming it and the groups there are."""
        import numbers
        g = len(self._groups)
        if isinstance(group, bool) or not isinstance(group, numbers.Integral) or not 0 <= int(group) < g:
            raise DataError(f"{what}: no blend space {group!r}: the stack has {g} "
                            f"({'0..' + str(g - 1) if g else 'add_blend_space returns their ids'})")
        return self._groups[int(group)]

    def set_blend_param(self, group: int, param, which=None):
        """The blend parameter of characters ``which`` in blend-space ``group`` ((k,) or (k, 2))."""
        idx = self._which(which)
        grp = self._group(group, "set_blend_param")
        dims = grp["space"].dims
        p = np.asarray(param, np.float64)
        if not np.isfinite(p).all():
            raise DataError("blend parameter must be finite")
        if p.size not in (dims, len(idx) * dims):
            raise DataError(f"set_blend_param: {dims} value(s) for every character or per character chosen "
                            f"({len(idx)}), got shape {p.shape}")
        grp["param"][idx] = np.broadcast_to(p.reshape(-1, dims), (len(idx), dims))

    def blend_phase(self, group: int) -> np.ndarray:
        """Normalized time (cycles) of blend-space ``group`` per character (N,)."""
        return self._group(group, "blend_phase")["phase"].copy()

    def _advance_group(self, g, dt):
        grp = self._groups[g]
        on = (self.sync == g) & (self.clip_ids >= 0)
        rows = on.any(1)
        if not rows.any():
            return
        w = grp["space"].weights(grp["param"])                      # (N, K)
        cycle = w @ grp["durations"]                                 # (N,) weighted cycle length
        grp["phase"] = np.where(rows, grp["phase"] + dt * self.rate / np.maximum(cycle, 1e-9), grp["phase"])
        r, c = np.nonzero(on)
        k = self.sync_k[r, c]
        self.phases[r, c] = grp["phase"][r] * grp["durations"][k]
        self._phase_set(r, c)
        self.w_scale[r, c] = w[r, k]

    # ------------------------------------------------------------------ state
    @property
    def loop(self) -> LoopMode:
        return self._loop

    @loop.setter
    def loop(self, mode):
        """Loop mode of every layer (and of layers added later); phases are kept."""
        self._loop = LoopMode.parse(mode)
        self.loops[...] = int(self._loop)

    @property
    def progress(self) -> np.ndarray:
        """Weight schedule progress (N, L) in [0, 1]."""
        span = self.w_span
        return np.where(span > 0, np.clip(self.w_clock / np.where(span > 0, span, 1.0), 0.0, 1.0), 1.0)

    @property
    def weights(self) -> np.ndarray:
        """Current layer weights (N, L) (0 for free slots)."""
        w = (self.w_from + (self.w_to - self.w_from) * self.progress) * self.w_scale
        return np.where(self.clip_ids >= 0, w, 0.0)

    def durations(self) -> np.ndarray:
        """Duration in seconds of each slot's clip, (N, L) (a free slot reads clip 0's)."""
        return self.bank.durations[np.maximum(self.clip_ids, 0)]

    def _loop_modes(self):
        """The loop modes (N, L), or one int when every slot has the same (one formula, not three)."""
        m = self.loops
        first = int(m.flat[0])
        return first if (m == first).all() else m

    def layer_times(self) -> np.ndarray:
        """Clip-local time of every layer slot (N, L), seconds."""
        return phase_to_time(self.phases, self.durations(), self._loop_modes())

    @property
    def rate(self) -> np.ndarray:
        """Effective playback rate per character (N,): speed × direction while playing, else 0."""
        return np.where(self.playing, self.speed * self.direction, 0.0)

    def _snapshot(self):
        """(weights (N, L), clip-local times (N, L)) of the current state, computed together (one
        evaluation reads both)."""
        return self._snapshot3()[:2]

    def _snapshot3(self):
        """(weights (N, L) float64, times (N, L), weights as float32): one compiled pass (the
        formulas of :attr:`weights` and :meth:`layer_times`, same bits) or those properties.
        ``self._snap_ok``: False where a slot's clip id or time would make sampling fail."""
        K = _compiled()
        if K is None:
            self._snap_ok = False
            w = self.weights
            return w, self.layer_times(), w.astype(np.float32)
        args, out = self._snapshot_args()
        k = K.blocks(self.phases.shape[0])
        self._snap_ok = K.snapshot_par(*args, k) if k else K.snapshot(*args)
        return out

    def _snapshot_args(self):
        """(the compiled snapshot's arguments, its outputs (weights float64, times, weights float32)
        (N, L), fresh arrays among those arguments): for ``_stack_kernels.snapshot`` and the kernels
        that run it with more."""
        shape = self.phases.shape
        out = np.empty(shape), np.empty(shape), np.empty(shape, np.float32)
        return (self.phases, self.clip_ids, self.loops, self.bank.durations, self.w_from, self.w_to, self.w_clock,
                self.w_span, self.w_scale, *out), out

    def advance(self, dt: float):
        """Advance every layer's time and every weight schedule by ``dt`` seconds of wall time."""
        try:
            if isinstance(dt, (str, bytes)):       # float("0.1") would take it: a string is a caller's mistake
                raise TypeError
            dt = float(dt)
        except (TypeError, ValueError):
            raise TimeError(f"time step dt must be a number, got {dt!r}") from None
        if not np.isfinite(dt):
            raise TimeError(f"time step dt must be finite, got {dt}")
        if abs(dt) > MAX_DT:
            raise TimeError(f"time step dt={dt:g} s is beyond {MAX_DT:g} s (about 31,700 years): a clip's time "
                            f"there has no precision left, and applied root motion overflows")
        if dt and not abs(dt) * _largest(self.speed) * _largest(self.time_scale) <= MAX_DT:   # a bound first (~4 us)
            live = self.clip_ids >= 0
            with np.errstate(over="ignore", invalid="ignore"):
                clip_dt = np.abs(dt * np.asarray(self.speed, np.float64))[:, None] * np.abs(self.time_scale)
            worst = float(np.max(np.where(live, clip_dt, 0.0), initial=0.0))
            inputs_finite = bool(np.isfinite(np.asarray(self.speed, np.float64)).all()
                                 and np.isfinite(np.where(live, self.time_scale, 0.0)).all())
            # (a speed or time_scale that is itself not finite is said by the checks below, by name)
            if inputs_finite and not worst <= MAX_DT:     # checked before anything changes
                raise TimeError(f"one update moves a clip {worst:g} s (dt {dt:g} s × speed × time_scale), beyond "
                                f"{MAX_DT:g} s: a clip's time there has no precision left (nothing was changed)")
        K = None if self._groups else _compiled()
        if K is not None:                        # one compiled pass: the formulas below, same bits
            old = self.phases.copy() if self._tracks else None
            phases, clock = np.empty_like(self.phases), np.empty_like(self.w_clock)
            gone = K.advance_slots(dt, self.phases, self.w_clock, self.clip_ids, self.frozen, self.playing, self.speed,
                                   self.direction, self.time_scale, self.loops, self.bank.durations, self.release,
                                   self.w_span, phases, clock)
            if gone < 0:                         # an in-place write left a bad speed / direction: said
                self._check_controls()           # (the kernel checks them as it goes; nothing changed)
                raise TimeError("Crowd.speed / direction: a value is not finite or not +1 / -1")
            self.phases, self.w_clock = phases, clock
            self.fired = self._fire(old) if old is not None else []
            if gone:
                r, c = np.nonzero(self.release & (self.progress >= 1.0))
                self._clear(r, c)
            return
        self._check_controls()                   # what in-place writes left in speed / direction
        live = self.clip_ids >= 0
        moving = live & ~self.frozen
        if self._groups:
            moving &= self.sync < 0
        step = np.where(moving, (dt * self.rate)[:, None] * self.time_scale, 0.0)
        old = self.phases.copy() if self._tracks else None
        self.phases = advance_phase(self.phases, step, self.durations(), self._loop_modes())
        self.w_clock = np.where(live & self.playing[:, None], self.w_clock + dt, self.w_clock)
        for g in range(len(self._groups)):       # blend spaces: one normalized time per group
            self._advance_group(g, dt)
        self.fired = self._fire(old) if old is not None else []
        if self.release.any():                   # slots faded out to 0 are freed
            gone = self.release & (self.progress >= 1.0)
            if gone.any():
                r, c = np.nonzero(gone)
                self._clear(r, c)
