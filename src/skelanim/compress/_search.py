"""The encoder's budget search, evaluated in Numba, incrementally and over every core.

A trial of the search asks: with these bit widths, which segments keep every frame's error under the
budget? The reference answer (``codec._Search`` in reference mode) encodes the whole clip, samples it
through the packed sampler, runs forward kinematics and measures every joint at every frame. This
module answers the same question without the bit stream and with only the work that can change:

* keys are quantized and dequantized straight from the plan's values (the encoder's rounding, the
  decoder's arithmetic), only in the segments a trial reads;
* a segment's frames read the keys of at most its two neighbouring segments, so a segment whose
  widths (and its neighbours') were already evaluated reuses that answer (the bisection's memo);
* a single track's trial (the greedy refinement) changes only that joint and its descendants: their
  world matrices are recomputed from the parent's (kept), everything else is the committed state's
  per-(frame, joint) pass flag;
* a segment stops at its first frame over the budget; a joint whose Frobenius bound
  |Δt| + ‖ΔA‖_F·r is under the budget skips the exact spectral norm;
* segments run in parallel (``prange``), one thread each.

The arithmetic mirrors the runtime path the guarantee is measured on (``_sampler.sample_packed``'s
dequantization and interpolation, ``pose_to_world_f64``'s forward kinematics, ``error``'s bound),
so the answers agree with it; the encoder still measures its final choice through that real path
(``measure_error``) and falls back to the reference search if they ever disagree.
"""
from __future__ import annotations

import threading

import numpy as np

from ..threads import kernel_threads
from ._trial_kernels import (  # noqa: F401  (importable from here as before the split)
    INV255, INV_LEVELS, OTHERS, ONE, _quantize, _dequant, _decode_key, _decode_segment, _decode_track_segment,
    decode_segments_par, decode_segments_one, decode_track_one, commit_keys, frame_coords, compose, _passes,
    _segment_all, _segment_inc, eval_inc_par, eval_inc_one, _segment_sub, commit_subtree_one, eval_all_one,
    eval_all_par, eval_subtree_par, eval_subtree_one, max_reach,
)

PARALLEL_WORK = 8192     # joint-frames (or track-keys) of a call below which one thread is faster


def _pick(par, one, work):
    return par if work >= PARALLEL_WORK and kernel_threads() > 1 else one


class Evaluator:
    """Pass / fail per segment of a plan's encodings, as the real path would measure them.

    ``plan`` is a ``codec._Plan``; ``times`` the frame times the error is measured at, ``raw_world``
    (F, J, 3, 4) or (F, J, 4, 4), float32 or float64, the raw world matrices there (rows 0-2 are read),
    ``seg_of_frame`` (F,) the segment each frame
    counts for (frames of a segment contiguous)."""

    REMEMBER_FAILURES = True      # trial_track answers a repeated failure from its memo (False: the tests' oracle)

    def __init__(self, plan, skeleton, times, kt, fps, every_frame, raw_world, seg_of_frame, settings):
        self.plan = plan
        self.parents = np.ascontiguousarray(skeleton.parents, np.int64)
        J = len(self.parents)
        self.seg_starts = np.asarray(plan.data["seg_starts"], np.int64)
        G = self.G = len(self.seg_starts) - 1
        K = self.seg_starts[-1]
        F = len(times)
        self.i0 = np.empty(F, np.int64)
        self.i1 = np.empty(F, np.int64)
        self.alpha = np.empty(F, np.float32)
        frame_coords(np.ascontiguousarray(times, np.float64), np.ascontiguousarray(kt, np.float64), float(fps),
                     bool(every_frame), self.i0, self.i1, self.alpha)
        # a frame on a key (alpha 0) reads only that key: the next one's weight is 0 exactly in the
        # lerp (a + (b - a)·0) and in the slerp (Eberly's weights: t·(...) = 0 for it, and 1 for
        # this key, whose outer factor u0·1 - v0 is 0), so reading this key twice gives the same
        # bits (signed zeros aside, which no error figure sees) at half the key traffic
        self.i1 = np.where(self.alpha == 0, self.i0, self.i1)
        self.first_frame = np.searchsorted(seg_of_frame, np.arange(G + 1)).astype(np.int64)
        self.frames_per_segment = max(1, F // max(G, 1))
        # the segments whose keys each segment's frames read (itself and at most its neighbours; a
        # frame on a key, above, only its own)
        key_seg = np.searchsorted(self.seg_starts, np.arange(K), side="right") - 1
        lo = np.full(G, G, np.int64)
        hi = np.full(G, -1, np.int64)
        for arr in (self.i0, self.i1):
            s = key_seg[arr]
            np.minimum.at(lo, seg_of_frame, s)
            np.maximum.at(hi, seg_of_frame, s)
        self.dep_lo, self.dep_hi = lo, hi                  # segment g reads segments dep_lo[g]..dep_hi[g]
        self.wr = np.ascontiguousarray(raw_world)        # float32 (the analysis') or float64
        self.d = float(settings.shell_cm / settings.unit_cm)
        self.unit = float(settings.unit_cm)
        self.budget = float(settings.max_error_cm)
        # keys: the fixed tracks once, the animated ones per trial
        data = plan.data
        self.keys = {}
        self.kinds = {}
        ident = {"t": (0, 0, 0), "r": (0, 0, 0, 1), "s": (1, 1, 1)}
        for kind in ("t", "r", "s"):
            state = np.asarray(data[f"{kind}_const_mask"])
            C = 4 if kind == "r" else 3
            row = np.zeros((J, C), np.float32)          # one key's fixed tracks, the animated ones 0
            row[state == 1] = np.asarray(data[f"{kind}_const"], np.float32)
            row[state == 2] = np.asarray(ident[kind], np.float32)
            arr = np.empty((K, J, C), np.float32)
            arr[:] = row
            self.keys[kind] = arr
            anim = np.nonzero(state == 0)[0].astype(np.int64)
            if len(anim):
                tr = plan.tracks[kind]
                # X as the plan holds it (float32 rotations: the kernels widen each value to float64,
                # exactly, as a float64 copy would hold it)
                self.kinds[kind] = (np.ascontiguousarray(tr["X"]), np.ascontiguousarray(tr["lo3"], np.float64),
                                    np.ascontiguousarray(tr["es3"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_clip_min"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_clip_ext"], np.float64),
                                    np.ascontiguousarray(data[f"{kind}_seg_range"], np.uint8),
                                    np.ascontiguousarray(tr["L"], np.int8), anim)
        # the bisection's trials, then (from set_state on) committed + one track's trial: one copy
        # of the kinds with animated tracks (a kind without one is never written: the same array
        # serves every state)
        self.scratch_keys = {k: v.copy() if k in self.kinds else v for k, v in self.keys.items()}
        self.trial_keys = self.scratch_keys
        self.scratch_have = {k: np.full((G, len(v[-1])), -1, np.int64) for k, v in self.kinds.items()}
        self.W = np.zeros((F, J, 3, 4), np.float32)      # world matrices without their constant last row
        self.Wt = np.zeros((F, J, 3, 4), np.float32)
        self.P = np.zeros((F, J), np.bool_)
        self.Pt = np.zeros((F, J), np.bool_)
        self.hot = np.zeros(G, np.int64)       # per segment, the frame (from its first) where it failed last
        self.hot_track = {}                    # the same per (kind, track) for the single-track trials
        # the bisection's scratch Wt / Pt: per segment, the widths its frames were computed at
        self.track_joint = np.concatenate([v[-1] for v in self.kinds.values()] + [np.zeros(0, np.int64)])
        D = int((self.dep_hi - self.dep_lo).max(initial=0)) + 1
        self.last = np.full((G, D, len(self.track_joint)), -1, np.int64)
        self._key_new = np.zeros(K, np.bool_)        # commit_track's scratch: keys taken, keys not sent back
        self._key_same = np.zeros(K, np.bool_)
        self.complete = np.zeros(G, np.bool_)
        self.dirty = np.zeros((G, J), np.bool_)      # _segment_inc's joints to recompute, per segment
        self.local = np.zeros((G, J, 16), np.float32)  # the kernels' sampled joints of one frame, per segment
        self.seg_pass = np.zeros(G, np.bool_)
        self.widths = None
        self._memo = {}
        children = [[] for _ in range(J)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        self.subtree = []
        for j in range(J):
            m = np.zeros(J, np.bool_)
            stack = [j]
            while stack:
                k = stack.pop()
                m[k] = True
                stack.extend(children[k])
            self.subtree.append((np.nonzero(m)[0].astype(np.int64), m))
        # (J, J) int64: column j marks the joints at or below joint j (``below``), and the joints
        # whose keys a trial of joint j's track reads: its ancestors (below's rows), itself and its
        # descendants (``chain``: ``trial_track``'s memo of failures)
        self.below = np.stack([m for _, m in self.subtree], axis=1).astype(np.int64)
        self.chain = self.below | self.below.T
        self.ver = np.zeros((G, J), np.int64)
        self.failed = {}
        self.skipped = 0                # segment trials answered from that memo
        self._counting = threading.Lock()   # skipped is added to by the refinement's two parts at once
        self._commit_local = np.zeros((J, 16), np.float32)   # commit_track's scratch (the fused kernel has local)

    def _reads(self, changed):
        """Segments whose frames read a segment in ``changed`` (G,) bool."""
        c = np.concatenate([[0], np.cumsum(changed)])
        return c[self.dep_hi + 1] - c[self.dep_lo] > 0

    def _readers(self, todo):
        """(G,) int64: per segment, how many of the segments in ``todo`` (G,) bool have frames that
        read it (segment g reads dep_lo[g]..dep_hi[g]: a count of open ranges, summed)."""
        G = self.G
        opened = np.bincount(self.dep_lo[todo], minlength=G + 1) - np.bincount(self.dep_hi[todo] + 1, minlength=G + 1)
        return np.cumsum(opened[:G])

    def _read_by(self, todo):
        """Segments that the frames of a segment in ``todo`` (G,) bool read: the union of their ranges."""
        return self._readers(todo) > 0

    def _work(self, todo, per):
        """Joint-frames of a call over the segments ``todo`` with ``per`` joints each."""
        return int(todo.sum()) * self.frames_per_segment * per

    def _decode_all(self, keys, widths, todo, have=None):
        for kind, (X, lo3, es3, cmin, cext, srange, L, anim) in self.kinds.items():
            run = _pick(decode_segments_par, decode_segments_one, self._work(todo, len(anim)))
            h = np.full((self.G, len(anim)), -1, np.int64) if have is None else have[kind]
            run(todo, self.seg_starts, X, lo3, es3, cmin, cext, srange, L, widths[kind], anim, keys[kind], h)

    def _args(self):
        return self.first_frame, self.i0, self.i1, self.alpha

    def trial(self, widths, only=None):
        """Pass per segment (G,) bool at bit widths {kind: (G, Ja)}; segments already evaluated at the
        same widths (theirs and their neighbours') are answered from a memo. ``only`` (G,) bool:
        evaluate just those segments (the others answer False; a later call at the same widths
        takes their answers from the memo)."""
        G = self.G
        rows = self._rows(widths)
        # memo key of segment g: its index and the widths of the segments it reads (-1 past them)
        D, NT = self.last.shape[1], rows.shape[1]
        win = np.full((G, 1 + D * NT), -1, np.int32)
        win[:, 0] = np.arange(G)
        for o in range(D):
            s = np.minimum(self.dep_lo + o, G - 1)
            win[:, 1 + o * NT:1 + (o + 1) * NT] = np.where((self.dep_lo + o <= self.dep_hi)[:, None], rows[s], -1)
        raw = win.tobytes()
        n = win.shape[1] * 4
        memo_keys = [raw[g * n:(g + 1) * n] for g in range(G)]
        ok = np.zeros(G, np.bool_)
        todo = np.zeros(G, np.bool_)
        for g, key in enumerate(memo_keys):
            r = self._memo.get(key)
            if r is None:
                todo[g] = True
            else:
                ok[g] = r
        if only is not None:
            todo &= only
        if todo.any():
            need = self._read_by(todo)
            keys = self.scratch_keys
            self._decode_all(keys, widths, need, self.scratch_have)
            res = np.zeros(G, np.bool_)
            run = _pick(eval_inc_par, eval_inc_one, self._work(todo, len(self.parents)))
            run(todo, *self._args(), keys["t"], keys["r"], keys["s"], self.parents, self.wr, self.Wt,
                self.Pt, self.d, self.unit, self.budget, self.hot, rows, self.last, self.complete, self.dep_lo,
                self.dep_hi, self.track_joint, self.dirty, self.local, res)
            for g in np.nonzero(todo)[0]:
                self._memo[memo_keys[g]] = bool(res[g])
                ok[g] = res[g]
        return ok

    def _rows(self, widths):
        """The widths of every track per segment, (G, NT) int64 in ``track_joint`` order."""
        G = self.G
        return np.ascontiguousarray(np.concatenate([np.asarray(widths[k], np.int64).reshape(G, -1) for k in self.kinds]
                                                   + [np.zeros((G, 0), np.int64)], 1))

    def _current(self, rows):
        """Segments whose bisection scratch (Wt, Pt) holds every frame at widths ``rows`` (G, NT):
        their last evaluation read these widths in every segment it depends on and passed."""
        G = self.G
        same = self.complete.copy()
        for o in range(self.last.shape[1]):
            s = self.dep_lo + o
            read = s <= self.dep_hi
            same &= ~read | np.all(self.last[:, o, :] == rows[np.minimum(s, G - 1)], axis=1)
        return same

    def set_state(self, widths):
        """Commit an encoding: keys, world matrices and pass flags of every frame; returns seg pass.
        What the bisection's scratch already holds at these widths is taken from it (the same
        arithmetic on the same keys), the rest computed; the scratch is then no longer current."""
        self.widths = {k: np.array(v, np.int64) for k, v in widths.items()}
        todo = ~self._current(self._rows(self.widths))
        for k in self.kinds:                # keys already decoded at their width, then the others
            self.keys[k][...] = self.scratch_keys[k]
        have = {k: v.copy() for k, v in self.scratch_have.items()}
        self._decode_all(self.keys, self.widths, np.ones(self.G, np.bool_), have)
        for k in self.kinds:                # the scratch becomes the refinement's trial keys
            self.trial_keys[k][...] = self.keys[k]
            self.scratch_have[k][...] = -1
        self.W, self.Wt = self.Wt, self.W
        self.P, self.Pt = self.Pt, self.P
        self.complete[:] = False
        self.seg_pass[:] = True
        self.ver[:] = 0
        self.failed = {}
        run = _pick(eval_all_par, eval_all_one, self._work(todo, len(self.parents)))
        run(todo, *self._args(), self.keys["t"], self.keys["r"], self.keys["s"], self.parents, self.wr,
            self.W, self.P, self.d, self.unit, self.budget, True, self.hot, self.local, self.seg_pass)
        return self.seg_pass.copy()

    def trial_track(self, kind, a, col, only=None):
        """Pass per segment with animated track a of ``kind`` at widths ``col`` (G,), every other
        track as committed. Leaves the trial's keys ready for :meth:`commit_track`. ``only`` (G,)
        bool: change no other segment (the refinement's segments refined by the fused kernel at the
        same time: their widths are not read into the trial)."""
        X, lo3, es3, cmin, cext, srange, L, anim = self.kinds[kind]
        j = int(anim[a])
        col = np.asarray(col, np.int64)
        changed = col != self.widths[kind][:, a]
        if only is not None:
            changed &= only
        ok = self.seg_pass.copy()
        if not changed.any():
            return ok, changed
        todo = self._reads(changed)
        # a segment where this track's trial failed before, every joint then and now passing (the
        # kernel then reads no other joint's flags) and no key of its chain changed since in the
        # segments it reads (``ver``, bumped by each commit): the same inputs, so it fails again
        fp = self.ver @ self.chain[:, j]
        rec = self.failed.get((kind, a)) if self.REMEMBER_FAILURES else None
        known = np.zeros(self.G, np.bool_) if rec is None else rec[1] & (rec[0] == fp) & self.seg_pass & todo
        with self._counting:
            self.skipped += int(known.sum())
        run_todo = todo & ~known
        res = np.zeros(self.G, np.bool_)
        if run_todo.any():
            keys = self.trial_keys
            decode_track_one(changed, self.seg_starts, X, lo3, es3, cmin, cext, srange, L, col, a, keys[kind], j)
            sub, insub = self.subtree[j]
            run = _pick(eval_subtree_par, eval_subtree_one, self._work(run_todo, len(sub)))
            hot = self.hot_track.setdefault((kind, a), np.zeros(self.G, np.int64))
            run(run_todo, *self._args(), keys["t"], keys["r"], keys["s"], self.parents, sub, insub, self.wr, self.W,
                self.Wt, self.P, self.d, self.unit, self.budget, self.seg_pass, hot, self.local, res)
        ok[todo] = res[todo]
        self.failed[(kind, a)] = (fp, todo & ~res & self.seg_pass)
        self._trial = (todo, res)
        return ok, changed

    def own(self):
        """(G,) bool: the segments whose frames read only their own keys (their answers depend on
        their own widths alone)."""
        g = np.arange(self.G)
        return (self.dep_lo == g) & (self.dep_hi == g)

    def solo(self):
        """(G,) bool: the :meth:`own` segments whose keys no other segment's frames read (every frame
        kept; a frame just before a segment's start can read the previous key when ``t·fps`` rounds
        under the frame: factor 1): their refinement decisions depend on no other segment's widths
        (:meth:`refine_segments`)."""
        return self.own() & (self._readers(np.ones(self.G, np.bool_)) == 1)

    def refine_segments(self, todo, base, adjust, passes):
        """The greedy refinement from the committed state (:meth:`set_state`) of the segments with
        ``todo`` (:meth:`solo` ones), compiled whole (``_refine_kernels``): per segment, ``passes``
        passes at most over the animated tracks (r, t, s), one bit off a track where the segment
        stays under the budget, the same decisions as :meth:`trial_track` / :meth:`commit_track`
        track by track. ``base`` {kind: (G, Ja)} the widths at the final scales, ``adjust`` {kind:
        (G, Ja)} int64, updated in place. Returns the most passes a segment ran (the track-by-track
        loop stops after a pass where no segment took a bit)."""
        from ..threads import get_threads
        from ._refine_kernels import refine_one, refine_par
        G, J = self.G, len(self.parents)
        sizes = np.array([len(s) for s, _ in self.subtree], np.int64)    # the subtrees as CSR rows
        sub_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        sub_idx = np.concatenate([s for s, _ in self.subtree]).astype(np.int64)
        insub = np.stack([m for _, m in self.subtree])
        K = self.seg_starts[-1]
        kinds = []
        for kind in ("r", "t", "s"):
            if kind in self.kinds and adjust[kind].shape[1]:
                X, lo3, es3, cmin, cext, srange, L, anim = self.kinds[kind]
                na = len(anim)
                kinds.append((X, lo3, es3, cmin, cext, srange, L, anim,
                              np.ascontiguousarray(base[kind], np.int64), adjust[kind], self.widths[kind],
                              self.keys[kind], self.trial_keys[kind], np.zeros((na, G), np.int64),
                              np.full((G, na), -1, np.int64)))
            else:       # no animated track of this kind: a kind of no tracks (its loop runs 0 times)
                kinds.append(self._no_tracks(kind, G, K))
        runs, skips = np.zeros(G, np.int64), np.zeros(G, np.int64)
        ctx = (bool(self.REMEMBER_FAILURES), skips, self.seg_starts, *self._args(), self.trial_keys["t"],
               self.trial_keys["r"], self.trial_keys["s"], self.parents, sub_ptr, sub_idx, insub, self.chain, self.wr,
               self.W, self.Wt, self.P, self.d, self.unit, self.budget, self.seg_pass, self.ver)
        args = (np.ascontiguousarray(todo, np.bool_), int(passes), tuple(kinds), ctx, self.local, runs)
        # every core, even beside another job (threads.beside): the pool's threads are Python threads
        # that block, not spin, between segments, and they take a core as soon as it is free (the
        # bisection run beside a refinement holds one for a third of it)
        t = get_threads()
        if t > 1 and todo.sum() > 1 and self._work(todo, J) >= PARALLEL_WORK:
            refine_par(*args, min(t, G))
        else:
            refine_one(*args)
        with self._counting:
            self.skipped += int(skips.sum())
        return int(runs.max(initial=0))

    def _no_tracks(self, kind, G, K):
        """The kernel's arguments of a kind without animated tracks (the dtypes of one with them:
        the plan's values are float32 rotations and float64 vectors)."""
        z = np.zeros
        X = z((K, 0, 3), np.float32 if kind == "r" else np.float64)
        return (X, z((G, 0, 3)), z((G, 0, 3)), z((0, 3)), z((0, 3)), z((G, 0, 6), np.uint8), z((K, 0), np.int8),
                z(0, np.int64), z((G, 0), np.int64), z((G, 0), np.int64), z((G, 0), np.int64), self.keys[kind],
                self.trial_keys[kind], z((0, G), np.int64), z((G, 0), np.int64))

    def commit_track(self, kind, a, col, accept, changed):
        """Keep the trial's widths of track a in the segments ``accept`` (G,) bool; the rest go back."""
        X, lo3, es3, cmin, cext, srange, L, anim = self.kinds[kind]
        j = int(anim[a])
        take = accept & changed
        if changed.any():
            # the keys of the accepted segments (rows) become committed, the refused ones go back
            rows, same = self._key_new, self._key_same
            commit_keys(take, changed & ~take, self.seg_starts, self.keys[kind], self.trial_keys[kind], j, rows, same)
        if take.any():
            self.widths[kind][take, a] = np.asarray(col, np.int64)[take]
            todo = self._reads(take)
            self.ver[todo, j] += 1
            sub, _ = self.subtree[j]
            # segments that passed the trial reading only keys as now committed (none of a segment
            # whose change was refused) take the trial's matrices; the others are recomputed
            tried, res = self._trial
            commit_subtree_one(todo, tried & res, same, rows, *self._args(), self.keys["t"], self.keys["r"],
                               self.keys["s"], self.parents, sub, self.wr, self.Wt, self.W, self.P, self.d,
                               self.unit, self.budget, self._commit_local, self.seg_pass)
