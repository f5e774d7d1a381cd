"""The encoder's budget search of one plan: per segment the largest share scale that keeps every
frame under the error budget (a bisection over every segment at once, optionally seeded from another
search), then greedy passes taking bits off single tracks. Trials are answered by the incremental
evaluator (``_search``) or, in reference mode, by encoding and measuring through the real sampler."""
from __future__ import annotations

import numpy as np

from .error import error_stats, measure_error, object_space_errors
from .bits import MAX_BITS
from .plan import SEGMENT, _Plan
from ..threads import beside, kernel_threads


def _segment_of_frames(keys, seg_starts, F):
    k = np.clip(np.searchsorted(keys, np.arange(F), side="right") - 1, 0, len(keys) - 1)
    return np.searchsorted(seg_starts, k, side="right") - 1


SEED_STEP = 0.125     # the first step from a seeded start (log2 scale)
# where an unseeded bisection starts (log2 scale): the linear bound's shares are conservative, and
# 95 % of the 453 segments of the shared clips' first searches end at 2.13 or above (median 2.88,
# some at -2.4); from 0 every segment passed the first two trials (full evaluations of the clip)
START = 2.0
# the refinement of a plan whose segments read only their own keys (every frame kept) runs segment
# by segment in one compiled kernel, over every core (False: track by track, the reference loop)
FUSED_REFINE = True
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
        return self.plan.widths_all(scale, adjust)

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
        return cc, self.measure(cc)

    def measure(self, cc):
        """``measure_error`` of an encoding of this search's clip, through the real sampler."""
        s = self.settings
        return measure_error(self.skeleton, self.clip, cc, s.unit_cm, s.shell_cm, self.analysis.raw_world)

    def _keep(self, passed, nbytes, scale, adjust=None):
        if passed and (self.best is None or nbytes < self.best[0]):
            self.best = (nbytes, np.array(scale), None if adjust is None else {k: v.copy() for k, v in adjust.items()})

    def seed_from(self, other):
        """log2 scale per segment to start :meth:`bisect` from: the answer of ``other`` (a finished
        search of the same clip) at each segment's first frame."""
        prev = np.log2(other.final)
        return prev[np.searchsorted(other.first_frame, self.first_frame, side="right") - 1]

    def size_floor(self, hi):
        """Bytes that no trial of the bisection from here on can go under: every later trial's scale
        is at most ``hi`` (G,) log2 in each segment (the failing end of its bracket; the top of the
        range, 12, where none failed yet), and the widths and the size grow as the scale shrinks."""
        return self.plan.nbytes(self._widths(2.0 ** np.minimum(hi, 12.0)))

    def bisect(self, steps=14, seed=None, tol=None, bound=None):
        """Per segment, the largest log2 scale found to pass. From ``START`` (2: scale 4, four times
        every track's share of the linear bound) by steps of +1 / -2 until bracketed, then halving,
        ``steps`` trials; or,
        with ``seed`` (G,), from there by steps of ±``SEED_STEP`` doubling until bracketed, then halving
        until the bracket is under ``tol`` in every segment (a segment already there stays at its
        passing end, so it is still checked against its neighbours' new widths).

        ``bound``: bytes another candidate already reached. Once neither a passing trial so far nor
        any later one (:meth:`size_floor`) can be at most that, the search stops and returns None
        (``self.stopped`` holds the floor): this packing cannot be the smallest."""
        G = self.G
        self.stopped = None
        lo = np.full(G, -np.inf)          # log2 scale known to pass (or -inf)
        hi = np.full(G, np.inf)           # log2 scale known to fail
        cur = np.full(G, START) if seed is None else np.clip(np.asarray(seed, float), -20, 12)
        up = np.full(G, 1.0 if seed is None else SEED_STEP)
        down = np.full(G, 2.0 if seed is None else SEED_STEP)
        ev = self.ev
        # segments whose answers depend on their own widths alone (their frames on keys): their
        # steps can be taken ahead of the others'
        alone = ev.own() if ev is not None else np.zeros(G, np.bool_)
        for _ in range(steps):
            at_most = cur <= -20
            if ev is not None and self.best is None and at_most.any():
                # a segment at the most bits that fails ends the search whatever the others do:
                # evaluate those first (the trial's other segments only if they all pass)
                self.trials += 1
                if not ev.trial(self._widths(2.0 ** cur), only=at_most)[at_most].all():
                    return None
                self.trials -= 1
            first_down = (cur == 0) & np.isinf(lo) & np.isfinite(hi) & alone
            if seed is None and tol is not None and self.best is None and first_down.any():
                # segments that failed at START and now try scale 1: one that fails there goes to the
                # most bits next, where a failure ends the search; with independent segments both of
                # their steps are taken first (the answers kept in the evaluator's memo for the full
                # trials), and the other segments' trial is spared when it ends (drop-w near w = 0)
                w = self._widths(2.0 ** cur)
                sent = first_down & ~ev.trial(w, only=first_down)
                if sent.any():
                    self.trials += 2
                    if not ev.trial(self._widths(2.0 ** np.where(sent, -20.0, cur)), only=sent)[sent].all():
                        return None
                    self.trials -= 2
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
            if bound is not None and (self.best is None or self.best[0] > bound):
                floor = self.size_floor(hi)
                if floor > bound:
                    self.stopped = floor
                    return None
            # next point: double / halve until bracketed, then bisect
            nxt = np.where(np.isinf(hi), cur + up, np.where(np.isinf(lo), cur - down, (lo + hi) / 2))
            if seed is not None:
                up = np.where(np.isinf(hi), 2 * up, up)
                down = np.where(np.isinf(lo), 2 * down, down)
            elif tol is not None:
                # failing at scale 1 (the linear bound's own widths) before any pass is a packing
                # that cannot hold the budget there (drop-w near w = 0): try the most bits at once
                nxt = np.where(ok | (cur != 0) | ~np.isinf(lo), nxt, -20.0)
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

    def no_adjust(self):
        """Bit adjustments {kind: (G, animated tracks)} of zeros (the widths as the scales give them)."""
        return {kind: np.zeros((self.G, int((self.plan.data[f"{kind}_const_mask"] == 0).sum())), np.int64)
                for kind in ("t", "r", "s")}

    def refine(self, passes):
        """Greedy per track: take one bit off a track in every segment whose frames stay under budget."""
        if self.best is None or not passes:
            return self.best
        final = self.final
        adjust = self.no_adjust()
        ev = self.ev
        if ev is not None:
            ev.set_state(self._widths(final, adjust))
            # the scales stay: a track's widths are its column of these plus its adjustment, clipped
            # (``_Plan.widths``'s last step, the same integers)
            base = self.plan.widths_all(final)
        todo = np.ones(self.G, np.bool_)       # the segments the track-by-track loop below refines
        ran = 0
        if ev is not None and FUSED_REFINE:
            # segments that read only their own keys (and are read by no other): each refined alone,
            # compiled whole; the loop below refines the rest, which read each other's keys. The
            # two share no segment, key or frame: with threads, the loop runs beside the kernel
            solo = ev.solo()
            if solo.any():
                rest = ~solo
                if rest.any() and kernel_threads() > 1:
                    loop = beside(self._refine_track_by_track, rest, base, adjust, passes)
                    try:
                        ran = ev.refine_segments(solo, base, adjust, passes)
                    finally:
                        ran = max(ran, loop.result())
                    rest[:] = False
                else:
                    ran = ev.refine_segments(solo, base, adjust, passes)
                todo = rest
        if ev is not None:
            ran = max(ran, self._refine_track_by_track(todo, base, adjust, passes) if todo.any() else 0)
        for p in range(passes if todo.any() and ev is None else 0):
            changed = False
            for kind in ("r", "t", "s"):
                for a in range(adjust[kind].shape[1]):
                    trial_adj = dict(adjust)
                    trial_adj[kind] = adjust[kind].copy()
                    trial_adj[kind][:, a] -= 1
                    ok = self.trial(final, trial_adj)[0]
                    if ok.any():
                        adjust[kind][ok, a] -= 1
                        changed = True
            ran = max(ran, p + 1)
            if not changed:
                break
        # the evaluator's trials: those of the track-by-track loop over every segment at once, which
        # stops after a pass where no segment took a bit (as many passes as any segment or group ran)
        if ev is not None:
            self.trials += ran * sum(v.shape[1] for v in adjust.values()) + 1
            passed, nbytes = bool(ev.seg_pass.all()), self.plan.nbytes(self._widths(final, adjust))
        else:
            _, passed, nbytes = self.trial(final, adjust)
        self._keep(passed, nbytes, final, adjust)
        return self.best

    def _refine_track_by_track(self, todo, base, adjust, passes):
        """The evaluator's greedy passes over the segments ``todo`` (G,) bool, track by track (one
        bit off a track in every such segment that stays under the budget; the other segments
        neither read nor written); returns the passes run (it stops after one where no segment took
        a bit)."""
        ev = self.ev
        ran = 0
        for p in range(passes):
            changed = False
            for kind in ("r", "t", "s"):
                for a in range(adjust[kind].shape[1]):
                    col = np.clip(base[kind][:, a] + (adjust[kind][:, a] - 1), 0, MAX_BITS)
                    col = np.where(todo, col, ev.widths[kind][:, a])    # the other segments as they are
                    ok, moved = ev.trial_track(kind, a, col, only=todo)
                    ok &= todo
                    ev.commit_track(kind, a, col, ok, moved)
                    if ok.any():
                        adjust[kind][ok, a] -= 1
                        changed = True
            ran = p + 1
            if not changed:
                break
        return ran

    def repair(self, cc, err, rounds=4):
        """(CompressedClip, measured error, segments given bits) of the best encoding made to hold the
        budget through the real path, or None (needs the fast evaluator). The evaluator mirrors the
        real path's arithmetic but not its vectorized decode (the rebuilt rotation component's square
        root in float32: an ulp of a key), so a joint it passed at the budget's edge can measure just
        over it: in each segment with a joint over the budget, that joint's own tracks get one more
        bit, in later rounds the tracks of its whole chain, and the encoding is measured again (the
        real path decides), ``rounds`` times at most."""
        if self.best is None:
            return None
        _, scale, adjust = self.best
        adjust = self.no_adjust() if adjust is None else {k: v.copy() for k, v in adjust.items()}
        below = self.ev.below       # (J, J): joint j at or below joint k; over @ below marks the chains of the joints over
        s = self.settings
        given = np.zeros(self.G, np.bool_)
        t = self.clip.frame_times()
        e = None
        for rnd in range(rounds):
            if err["max_cm"] <= self.budget:
                self.best = (cc.nbytes(), scale, adjust)
                return cc, err, int(given.sum())
            if e is None:       # the caller's measurement: its per-joint figures once more
                e, _ = object_space_errors(self.skeleton, None, cc.sample(t, loop=False), s.unit_cm, s.shell_cm,
                                           self.analysis.raw_world)
            over = np.maximum.reduceat(e > self.budget, self.first_frame, axis=0)      # (G, J)
            if rnd:
                over = over.astype(np.int64) @ below > 0
            given |= over.any(1)
            for k in self.kinds:
                adjust[k] += over[:, self.plan.tracks[k]["joints"]]
            cc = self.plan.encode(scale, adjust)
            e, acl = object_space_errors(self.skeleton, None, cc.sample(t, loop=False), s.unit_cm, s.shell_cm,
                                         self.analysis.raw_world)
            err = error_stats(e, acl)
        return None

    def result(self):
        """(CompressedClip, measured error) of the best encoding found, or None."""
        if self.best is None:
            return None
        return self.materialize(self.best[1], self.best[2])
