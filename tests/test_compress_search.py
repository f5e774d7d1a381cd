"""The encoder's fast budget search (``compress._search``) against the reference search, which
encodes every trial to a bit stream and measures it through the real sampler and error kernel:
the same decisions, the fallbacks and repair, the bisection's schedules, the refinement's commits
and memo. The plan's tables and the Xiao scan: ``test_compress_plan``."""
import numpy as np
import pytest

from compress_clips import wobbly as _wobbly
from skelanim.compress import CompressionSettings, compress_clip, measure_error
from skelanim.compress import codec
from skelanim.compress.codec import _Analysis, _Search


CASES = [  # (clip kwargs, settings kwargs)
    ({}, dict(max_error_cm=0.01, unit_cm=100.0)),
    ({}, dict(max_error_cm=0.1, unit_cm=100.0, search_threshold=True)),
    ({"times": True}, dict(max_error_cm=0.05, unit_cm=100.0)),
    ({}, dict(max_error_cm=0.5, unit_cm=100.0, threshold_deg=2.0, budget_includes_keys=False)),
    ({"morphs": True}, dict(max_error_cm=0.02, unit_cm=100.0, threshold_deg=0.5, search_threshold=False)),
]


@pytest.mark.parametrize("clip_kw,st_kw", CASES)
def test_fast_search_takes_the_reference_searchs_decisions(builtin, clip_kw, st_kw):
    """Same encoding, byte for byte, as the search that measures every trial through the real
    sampler; and the error read back from the chunk is within the budget."""
    c = _wobbly(builtin, **clip_kw)
    st = CompressionSettings(**st_kw)
    fast, rf = compress_clip(builtin.skeleton, c, st)
    ref, rr = compress_clip(builtin.skeleton, c, st, fast=False)
    assert rf["search"] == "fast" and rr["search"] == "reference"
    assert fast.to_chunk() == ref.to_chunk()
    assert [t["bytes"] for t in rf["tried"]] == [t["bytes"] for t in rr["tried"]]
    e = measure_error(builtin.skeleton, c, fast, unit_cm=st.unit_cm)
    bound = st.max_error_cm if st.budget_includes_keys else np.inf
    assert e["max_cm"] <= bound


def test_segment_answers_match_the_real_path(builtin):
    """Per segment, at many budget scales (the bisection's trials and the refinement's single-track
    trials), pass / fail as the real sampler + forward kinematics + error bound measure it."""
    c = _wobbly(builtin, F=90, seed=3)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    keys = np.arange(c.num_frames)
    for packing in ("drop_w", "segment_largest", "smallest_three"):
        fast = _Search(builtin.skeleton, c, keys, st, an, packing)
        ref = _Search(builtin.skeleton, c, keys, st, an, packing, fast=False)
        G = fast.G
        rng = np.random.default_rng(1)
        n_pass = n_fail = 0
        for log_s in np.linspace(-3, 4, 15):
            s = 2.0 ** (log_s + rng.uniform(-0.3, 0.3, G))
            ok_f, all_f, nb_f = fast.trial(s)
            ok_r, all_r, nb_r = ref.trial(s)
            np.testing.assert_array_equal(ok_f, ok_r)
            assert (all_f, nb_f) == (all_r, nb_r)
            n_pass += ok_r.sum()
            n_fail += (~ok_r).sum()
        assert n_pass > 5 and n_fail > 5                 # both answers were exercised
        # single-track trials from a committed state (the refinement's path)
        s = np.full(G, 2.0)
        fast.ev.set_state(fast._widths(s))
        adj = {k: np.zeros((G, len(fast.ev.kinds[k][-1])), np.int64) for k in fast.kinds}
        for kind in fast.kinds:
            for a in range(adj[kind].shape[1]):
                trial = dict(adj)
                trial[kind] = adj[kind].copy()
                trial[kind][:, a] -= 2
                col = fast.plan.widths(kind, s, trial)[:, a]
                ok, moved = fast.ev.trial_track(kind, a, col)
                np.testing.assert_array_equal(ok, ref.trial(s, trial)[0])
                fast.ev.commit_track(kind, a, col, ok, moved)
                adj[kind][ok, a] -= 2
                np.testing.assert_array_equal(fast.ev.seg_pass, ref.trial(s, adj)[0])


def test_a_disagreeing_fast_answer_falls_back_to_the_reference(builtin, monkeypatch):
    """If the fast evaluator passed an encoding the real path measures over the budget, the result
    comes from the reference search: the budget holds whatever the evaluator says."""
    from skelanim.compress import _search
    c = _wobbly(builtin)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    monkeypatch.setattr(_search.Evaluator, "trial", lambda self, w: np.ones(self.G, bool))
    cc, rep = compress_clip(builtin.skeleton, c, st)
    assert rep["search"] == "reference"
    assert measure_error(builtin.skeleton, c, cc, unit_cm=100.0)["max_cm"] <= 0.01


def test_an_encoding_just_over_the_budget_is_repaired_through_the_real_path(builtin, monkeypatch):
    """The fast evaluator is compiled apart from the real path, so at the budget's edge it can pass a
    joint that the real path measures just over (cmu_01_01 at -t 1: 0.01002 cm, which sent the
    encoder to the reference search, 5x slower). Such an encoding is repaired: the chains of the
    joints over the budget get a bit more in those segments, measured through the real path until
    it holds (on clips of at least ``codec.REPAIR_FROM`` joint-frames; smaller ones take the
    reference search, whose answer is smaller there). Here the refined encoding is made short by 2
    bits in the first segment."""
    from skelanim.compress import budget_search
    c = _wobbly(builtin)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    orig = budget_search._Search.refine

    def short(self, passes):
        orig(self, passes)
        nbytes, scale, adjust = self.best
        adjust = self.no_adjust() if adjust is None else {k: v.copy() for k, v in adjust.items()}
        for k in adjust:
            adjust[k][0] -= 2
        self.best = (nbytes, scale, adjust)
        return self.best

    monkeypatch.setattr(budget_search._Search, "refine", short)
    monkeypatch.setattr(codec, "REPAIR_FROM", 0)      # a small clip: else the reference search answers
    cc, rep = compress_clip(builtin.skeleton, c, st)
    assert rep["search"] == "fast" and rep["repaired_segments"] >= 1
    assert rep["max_cm"] <= 0.01
    # an independent evaluator (float64 forward kinematics, NumPy's SVD) agrees within float32 rounding
    from test_compress import reference_ball_bound
    assert reference_ball_bound(builtin.skeleton, c, cc, 100.0)[0] == pytest.approx(rep["max_cm"], rel=1e-3, abs=1e-6)


def test_segments_see_their_neighbours_keys(builtin):
    """With dropped keys the frames after a segment's last key interpolate towards the next
    segment's first key: changing only the neighbours' widths must change a segment's answer as
    the real path measures it (no stale memo or kept world matrices)."""
    c = _wobbly(builtin, F=200, seed=7)
    keys = np.unique(np.concatenate([np.arange(0, c.num_frames, 3), [c.num_frames - 1]]))   # two of three dropped
    st = CompressionSettings(max_error_cm=2.75, unit_cm=100.0)      # the dropped keys alone: 1.9-2.8 cm
    an = _Analysis(builtin.skeleton, c, st)
    fast = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
    ref = _Search(builtin.skeleton, c, keys, st, an, "segment_largest", fast=False)
    G = fast.G
    assert G >= 4
    rng = np.random.default_rng(2)
    odd = np.arange(G) % 2 == 1
    differ = 0
    for _ in range(12):
        s = 2.0 ** rng.uniform(0, 6, G)
        for part in (odd, ~odd, odd):                      # only every other segment changes
            s = np.where(part, 2.0 ** rng.uniform(0, 6, G), s)
            ok_f, ok_r = fast.trial(s)[0], ref.trial(s)[0]
            np.testing.assert_array_equal(ok_f, ok_r)
            differ += ok_r.sum() not in (0, G)
    assert differ > 3


def test_refinement_commits_reuse_only_matrices_that_are_still_right(builtin):
    """A single-track commit takes the trial's world matrices only for frames of segments that
    passed the trial and read no key whose change was refused; every other frame is recomputed.
    With two keys of three dropped, a segment's frames interpolate towards its neighbours' keys, so
    accepted and refused segments sit side by side; after each commit the committed world matrices
    and pass flags equal a fresh evaluation of the committed widths, and the pass per segment is the
    real path's (the reference search's) answer. Reusing stale trial matrices fails this."""
    from skelanim.compress import _search
    c = _wobbly(builtin, F=300, seed=11)
    keys = np.unique(np.concatenate([np.arange(0, c.num_frames, 3), [c.num_frames - 1]]))
    st = CompressionSettings(max_error_cm=2.75, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    fast = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
    ref = _Search(builtin.skeleton, c, keys, st, an, "segment_largest", fast=False)
    ev, G = fast.ev, fast.G
    s = np.full(G, 1.0)
    adj = {k: np.zeros((G, len(ev.kinds[k][-1])), np.int64) for k in fast.kinds}
    ev.set_state(fast._widths(s, adj))
    rng = np.random.default_rng(4)
    stale = 0
    for kind in ("r", "t"):
        for a in range(adj[kind].shape[1]):
            trial = dict(adj)
            trial[kind] = adj[kind].copy()
            trial[kind][:, a] -= rng.integers(0, 9, G)               # some segments pass, some fail
            col = fast.plan.widths(kind, s, trial)[:, a]
            ok, moved = ev.trial_track(kind, a, col)
            take = ok & moved
            tried, res = ev._trial
            redo = ev._reads(take) & ~(tried & res)                   # segments a stale reuse would hit
            redo |= ev._reads(take) & ev._reads(moved & ~take)
            stale += int(redo.sum())
            ev.commit_track(kind, a, col, ok, moved)
            adj[kind][ok, a] = trial[kind][ok, a]
            fresh = _search.Evaluator(fast.plan, builtin.skeleton, c.frame_times(), keys / c.fps, c.fps, False,
                                      an.raw_world, _search_seg_of_frames(fast, c, keys), st)
            want_pass = fresh.set_state(fast._widths(s, adj))
            np.testing.assert_array_equal(ev.W, fresh.W)
            np.testing.assert_array_equal(ev.P, fresh.P)
            np.testing.assert_array_equal(ev.seg_pass, want_pass)
            np.testing.assert_array_equal(ev.seg_pass, ref.trial(s, adj)[0])
    assert stale > 5                  # the case under test (a commit next to a refused segment) occurred


def _search_seg_of_frames(search, clip, keys):
    seg_starts = np.unique(np.concatenate([np.arange(0, len(keys), codec.SEGMENT), [len(keys)]]))
    return codec._segment_of_frames(keys, seg_starts, clip.num_frames)


def test_seeded_bisection_brackets_every_segment_from_another_search(builtin):
    """A bisection seeded with another packing's answers ends with every segment's passing scale
    within ``SEEDED_TOL`` (log2) of one that failed, in fewer trials than the unseeded schedule at
    the same tolerance, and
    its answer passes as the real path measures it (the reference search's trial of those scales)."""
    c = _wobbly(builtin, F=160, seed=9)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    keys = np.arange(c.num_frames)
    first = _Search(builtin.skeleton, c, keys, st, an, "smallest_three")
    assert first.bisect() is not None
    seeded = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
    ref = _Search(builtin.skeleton, c, keys, st, an, "segment_largest", fast=False)
    seed = seeded.seed_from(first)
    assert seed.shape == (seeded.G,) and np.isfinite(seed).all()
    assert seeded.bisect(seed=seed, tol=codec.SEEDED_TOL) is not None
    lo, hi = seeded.bracket
    assert (hi - lo <= codec.SEEDED_TOL).all()
    unseeded = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
    unseeded.bisect(tol=codec.SEEDED_TOL)                          # the same tolerance, unseeded
    assert seeded.trials < min(first.trials, unseeded.trials)
    ok, passed, nbytes = ref.trial(seeded.final)
    assert passed and ok.all()
    assert seeded.best[0] <= nbytes


@pytest.mark.parametrize("case", ["wobbly", "CesiumMan"])
def test_unseeded_bisection_from_scale_4_ends_where_a_start_from_scale_1_does(builtin, monkeypatch, case):
    """The unseeded bisection starts at log2 scale ``START`` (2) instead of 0: it reaches the same
    passing scale in every segment (the same dyadic points, bracketed from the other side when a
    segment ends under 2) and the same size; in fewer trials where the segments end above 2 (the
    wobbly walk: 2.3-3.1; most clips, budget_search.START), in at most one more (a failing, early
    ending trial) where they end under it (CesiumMan in drop-w: -1.7 to -0.2)."""
    from skelanim.compress import budget_search
    if case == "wobbly":
        sk, c, unit, packing = builtin.skeleton, _wobbly(builtin, F=160, seed=9), 100.0, "segment_largest"
    else:
        from conftest import asset
        from skelanim.io import load
        a = load(asset("gltf/CesiumMan.gltf"))
        sk, c, unit, packing = a.skeleton, a.clips[0].to_dense(), 100.0, "drop_w"
    st = CompressionSettings(max_error_cm=0.01, unit_cm=unit)
    an = _Analysis(sk, c, st)
    keys = np.arange(c.num_frames)
    runs = {}
    for start in (0.0, budget_search.START):
        monkeypatch.setattr(budget_search, "START", start)
        s = _Search(sk, c, keys, st, an, packing)
        runs[start] = (s.bisect(tol=codec.SEEDED_TOL), s)
    (b0, s0), (b2, s2) = runs[0.0], runs[budget_search.START]
    assert budget_search.START == 2.0
    assert np.array_equal(s0.final, s2.final) and b0[0] == b2[0]
    f = np.log2(s0.final)
    if case == "wobbly":
        assert (f >= 2).all() and s2.trials < s0.trials
    else:
        assert (f < 2).all() and s2.trials <= s0.trials + 1


def test_single_track_trials_from_a_failing_state_see_the_other_joints(builtin):
    """From a committed encoding where some segments fail (a joint outside the trial's subtree over
    the budget), a single-track trial of that segment fails too; where every joint passed the
    trial skips that check. Each trial is compared with the reference search's full measurement,
    and run twice (the second starts at the frame where the first failed)."""
    c = _wobbly(builtin, F=90, seed=3)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    keys = np.arange(c.num_frames)
    fast = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
    ref = _Search(builtin.skeleton, c, keys, st, an, "segment_largest", fast=False)
    G, ev = fast.G, fast.ev
    s = 2.0 ** np.linspace(0.0, 5.0, G)                      # the later segments fail
    adj = {k: np.zeros((G, len(ev.kinds[k][-1])), np.int64) for k in fast.kinds}
    base = ev.set_state(fast._widths(s, adj))
    assert base.any() and not base.all()
    leaves = [a for a, j in enumerate(ev.kinds["r"][-1]) if len(ev.subtree[int(j)][0]) == 1]
    seen_other = 0
    for a in leaves:
        for step in (-1, 1, 1):
            trial = dict(adj)
            trial["r"] = adj["r"].copy()
            trial["r"][:, a] += step
            col = fast.plan.widths("r", s, trial)[:, a]
            ok, moved = ev.trial_track("r", a, col)
            want = ref.trial(s, trial)[0]
            np.testing.assert_array_equal(ok, want)
            # a failing segment whose trial joint alone passes: only the other joints fail it
            tried, res = ev._trial
            seen_other += int((tried & ~base & ~res).sum())
            ev.commit_track("r", a, col, np.zeros(G, bool), moved)  # refuse: back to the state
    assert seen_other > 0


def _drop_w_searches(builtin, F, frames, joints):
    """(fast, reference) drop-w searches of the wobbly walk of F frames whose joints ``joints`` turn
    near 180 degrees at ``frames`` (w crosses 0 there)."""
    from skelanim.clip import Clip
    c = _wobbly(builtin, F=F, seed=2)
    R = c.rotations.copy()
    w = 0.004 * np.cos(frames / 3.0)
    for j in joints:
        R[frames, j] = np.concatenate([np.sqrt(1 - w * w)[:, None] * [0.6, 0.0, 0.8], w[:, None]], 1)
    c = Clip("flip", c.fps, c.translations, R.astype(np.float32), c.scales)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    keys = np.arange(c.num_frames)
    return (_Search(builtin.skeleton, c, keys, st, an, "drop_w"),
            _Search(builtin.skeleton, c, keys, st, an, "drop_w", fast=False))


def test_a_packing_failing_at_scale_one_is_searched_as_the_reference_does(builtin):
    """Drop-w near w = 0 fails at scale 1 and is sent to the most bits, where the fast search first
    evaluates only those segments (stopping the search if one fails) and then the rest of the
    trial from its memo: the same answers and trial count as the reference search."""
    fast, ref = _drop_w_searches(builtin, 64, np.arange(64), (5, 9))
    ok1 = ref.trial(np.ones(ref.G))[0]
    assert not ok1.all() and ok1.any()                                 # the case under test
    ref.trials = 0
    rf, rr = fast.bisect(tol=codec.SEEDED_TOL), ref.bisect(tol=codec.SEEDED_TOL)
    assert rf is not None and rf[0] == rr[0]
    np.testing.assert_array_equal(rf[1], rr[1])
    np.testing.assert_array_equal(fast.final, ref.final)
    assert fast.trials == ref.trials


def test_a_packing_failing_at_every_width_ends_before_its_second_full_trial(builtin):
    """Drop-w with w near 0 on a joint near the root fails even at the most bits: the reference
    search finds it after its second full trial (the failing segments at scale 1) and the most-bits
    check; the fast search, whose segments here read only their own keys, takes the failing
    segments' two steps first and stops there, sparing the other segments' second trial: the same
    answer (none) and trial count, fewer segment evaluations (its memo: one per evaluation)."""
    fast, ref = _drop_w_searches(builtin, 160, np.arange(40, 56), (1, 5, 9))   # two segments of ten
    G = fast.G
    assert (fast.ev.dep_lo == np.arange(G)).all() and (fast.ev.dep_hi == np.arange(G)).all()
    assert fast.bisect(tol=codec.SEEDED_TOL) is None and ref.bisect(tol=codec.SEEDED_TOL) is None
    assert fast.trials == ref.trials == 3
    from skelanim.compress.budget_search import START
    first = fast.ev.trial(fast._widths(np.full(G, 2.0 ** START)))     # from the memo
    assert first.any() and not first.all()
    assert len(fast.ev._memo) == G + 2 * int((~first).sum()) < 2 * G


def test_a_stopped_bisection_could_not_have_won(builtin, monkeypatch):
    """A packing whose bisection stops once its size floor passes the smallest encoding so far
    (smallest-three here: its 2 bits per key and track), run in full instead, ends at or above
    that floor, so above the winner: the chunk is the one every search run in full gives."""
    c = _wobbly(builtin)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    cc, rep = compress_clip(builtin.skeleton, c, st)
    stopped = [t for t in rep["tried"] if "floor_bytes" in t]
    assert stopped and all(t["bytes"] is None for t in stopped)
    monkeypatch.setattr(codec, "STOP_LOSERS", False)
    full, rfull = compress_clip(builtin.skeleton, c, st)
    assert full.to_chunk() == cc.to_chunk()
    sizes = {(t["threshold_deg"], t["packing"]): t["bytes"] for t in rfull["tried"]}
    best = min(b for b in sizes.values() if b is not None)
    for t in stopped:
        assert sizes[(t["threshold_deg"], t["packing"])] >= t["floor_bytes"] > best


@pytest.mark.parametrize("clip_kw,st_kw", [CASES[1], CASES[4]])
def test_one_thread_and_two_give_the_same_chunk(builtin, clip_kw, st_kw):
    """With two threads the search builds plans, finds the other thresholds' keys and bisects the
    last candidate beside other work; the decisions and the chunk are those of one thread."""
    from skelanim.threads import get_threads, set_threads
    c = _wobbly(builtin, **clip_kw)
    st = CompressionSettings(**st_kw)
    before = get_threads()
    try:
        out = {}
        for n in (1, 2):
            set_threads(n)
            cc, rep = compress_clip(builtin.skeleton, c, st)
            out[n] = (cc.to_chunk(), [(t["threshold_deg"], t["packing"], t["bytes"]) for t in rep["tried"]])
    finally:
        set_threads(before)
    assert out[1] == out[2]


def test_encoder_kernels_compile_without_reference_counting():
    """The search's kernels and the error measure's forward kinematics run per joint and frame; with
    Numba's reference counting each array handed to an inlined helper kept an atomic incref /
    decref pair per call (pose_to_world_f64: 42 -> 17 ns per joint-frame without). They are
    compiled with ``njit(refcounts=False)``; the machine code of one of them is checked too."""
    import numba as nb
    from skelanim.compress import _trial_kernels as tk, error
    from skelanim.runtime import _world_kernels as wk
    kernels = [tk.eval_all_one, tk.eval_inc_one, tk.eval_inc_par, tk.eval_subtree_one, tk.eval_subtree_par,
               tk.commit_subtree_one, tk.eval_all_par, tk.decode_segments_one, tk.decode_segments_par, tk.decode_track_one,
               tk.commit_keys, error._shell_error, error.joint_error, wk.pose_to_world_f64]
    assert [k.__name__ for k in kernels if k.targetoptions.get("_nrt", True)] == []
    opts = {k: v for k, v in wk.pose_to_world_f64.targetoptions.items() if k != "cache"}
    fresh = nb.njit(**opts)(wk.pose_to_world_f64.py_func)
    f32, f64 = nb.types.Array(nb.float32, 3, "C"), nb.types.Array(nb.float64, 4, "C")
    sig = (f32, f32, f32, nb.types.Array(nb.int64, 1, "C"), f64)
    fresh.compile(sig)
    asm = fresh.inspect_asm(sig)
    assert "NRT_incref" not in asm and "NRT_decref" not in asm


@pytest.mark.parametrize("threshold", [0.0, 2.0])
def test_refinement_memo_of_failures_takes_the_same_decisions(builtin, monkeypatch, threshold):
    """A single-track trial that failed in a segment, where no key of its joint's chain changed since
    in the segments it reads and every joint passed then and now, is answered from the memo
    (``Evaluator.failed``, versions ``ver`` bumped by each commit): the refinement with it takes
    the very decisions it takes without it (every trial evaluated), and answers some trials
    from it. Every frame kept (segments read only their own keys: a frame on a key reads only
    that key) and keys dropped (frames between keys read the next segment's first key)."""
    from skelanim.compress import _search
    from skelanim.compress.keyframes import xiao_keys
    from skelanim.compress.keyframes import keyed_clip
    c = _wobbly(builtin, F=160, seed=9)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    keys = xiao_keys(builtin.skeleton, c, threshold)
    if threshold:
        assert len(keys) < c.num_frames
        c = keyed_clip(c, keys)         # the budget on top of the dropped keys (-t alone)
    an = _Analysis(builtin.skeleton, c, st)
    out = {}
    for memo in (False, True):
        monkeypatch.setattr(_search.Evaluator, "REMEMBER_FAILURES", memo)
        s = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
        s.bisect(tol=codec.SEEDED_TOL)
        best = s.refine(3)
        out[memo] = (best, s.ev.skipped, s.ev.dep_lo.copy(), s.ev.dep_hi.copy())
    (b0, k0, lo, hi), (b1, k1, _, _) = out[False], out[True]
    assert k0 == 0 and k1 > 0
    assert b0[0] == b1[0] and np.array_equal(b0[1], b1[1])
    assert all(np.array_equal(b0[2][k], b1[2][k]) for k in b0[2])
    G = len(lo)
    if threshold == 0:
        assert np.array_equal(lo, np.arange(G)) and np.array_equal(hi, np.arange(G))
    else:
        assert (hi[:-1] > np.arange(G - 1)).any()        # some frames read the next segment's key


@pytest.mark.parametrize("threads", [1, 2])
def test_segment_by_segment_refinement_takes_the_track_by_track_decisions(builtin, monkeypatch, threads):
    """The refinement compiled whole, segment by segment (``_refine_kernels``, for segments that
    read only their own keys), ends in the state the track-by-track loop over every segment at once
    ends in: the same bit adjustments, widths, keys, world matrices, pass flags and trial count.
    A frame rate at which t·fps rounds under a segment's first frame (that frame reads the previous
    key at factor 1) couples some segments to their neighbour: those stay with the loop. Two
    threads: the segments over a pool (``refine_par``, forced for this small clip)."""
    from skelanim.clip import Clip
    from skelanim.compress import _search, budget_search
    from skelanim.threads import get_threads, set_threads
    w = _wobbly(builtin, F=224, seed=4)
    c = Clip("w", 1 / 0.041667, w.translations, w.rotations, w.scales)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    keys = np.arange(c.num_frames)
    an = _Analysis(builtin.skeleton, c, st)
    monkeypatch.setattr(_search, "PARALLEL_WORK", 0)
    out = {}
    prev = get_threads()
    set_threads(threads)
    try:
        for fused in (False, True):
            monkeypatch.setattr(budget_search, "FUSED_REFINE", fused)
            s = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
            s.bisect(tol=codec.SEEDED_TOL)
            if fused:
                solo = s.ev.solo()
                assert solo.any() and not solo.all()     # both kinds of segment
            best = s.refine(3)
            ev = s.ev
            out[fused] = (best, s.trials, ev.seg_pass.copy(), ev.W.copy(), ev.P.copy(),
                          {k: v.copy() for k, v in ev.keys.items()}, {k: v.copy() for k, v in ev.widths.items()})
    finally:
        set_threads(prev)
    (b0, n0, p0, W0, P0, K0, w0), (b1, n1, p1, W1, P1, K1, w1) = out[False], out[True]
    assert b0[0] == b1[0] and np.array_equal(b0[1], b1[1])
    assert all(np.array_equal(b0[2][k], b1[2][k]) for k in b0[2])
    assert any((b0[2][k] < 0).any() for k in b0[2])             # the refinement took bits
    assert n0 == n1
    assert np.array_equal(p0, p1) and np.array_equal(P0, P1) and np.array_equal(W0, W1)
    assert all(np.array_equal(K0[k], K1[k]) for k in K0) and all(np.array_equal(w0[k], w1[k]) for k in w0)


def test_refinement_pool_is_made_again_in_a_forked_child(monkeypatch):
    """The refinement's thread pool (``_refine_kernels._workers``) is the same pool while the
    process is, and a new one in a forked child (the parent's copy there has no threads: work
    queued on it would never run and the refinement would wait forever)."""
    import os
    from skelanim.compress import _refine_kernels as rk
    p1 = rk._workers(1)
    assert rk._workers(1) is p1
    pid = os.getpid()
    monkeypatch.setattr(os, "getpid", lambda: pid + 1)          # as in a forked child
    p2 = rk._workers(1)
    assert p2 is not p1 and p2.submit(lambda: 7).result(timeout=10) == 7


def test_segments_read_by_a_trial_are_the_union_of_their_ranges():
    """Evaluator._read_by: the segments that the frames of the segments in ``todo`` read (each reads
    dep_lo[g]..dep_hi[g]), the union of those ranges, as the loop over them gives it."""
    from skelanim.compress._search import Evaluator
    rng = np.random.default_rng(7)
    for G in (1, 2, 5, 40):
        ev = Evaluator.__new__(Evaluator)
        ev.G = G
        for _ in range(30):
            lo = rng.integers(0, G, G)
            ev.dep_lo = np.minimum(lo, np.arange(G))
            ev.dep_hi = np.minimum(np.maximum(lo, np.arange(G)) + rng.integers(0, 2, G), G - 1)
            todo = rng.uniform(size=G) < 0.4
            want = np.zeros(G, np.bool_)
            for g in np.nonzero(todo)[0]:
                want[ev.dep_lo[g]:ev.dep_hi[g] + 1] = True
            np.testing.assert_array_equal(ev._read_by(todo), want)


def test_the_committed_state_is_the_same_over_every_core(builtin):
    """The refinement's committed state (``Evaluator.set_state``: world matrices, pass flags, the
    frame each segment failed at) is computed segment by segment over every core on a long clip
    (``eval_all_par``): bit for bit what one thread computes."""
    from skelanim.compress import _search
    from skelanim.threads import get_threads, set_threads
    c = _wobbly(builtin, F=900, seed=4)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    keys = np.arange(c.num_frames)
    an = _Analysis(builtin.skeleton, c, st)
    before = get_threads()
    out, picked = {}, []
    real = _search._pick
    try:
        _search._pick = lambda par, one, work: picked.append((par.__name__, get_threads())) or real(par, one, work)
        for n in (1, 2):
            set_threads(n)
            s = _Search(builtin.skeleton, c, keys, st, an, "segment_largest")
            s.bisect(tol=codec.SEEDED_TOL)
            ev = s.ev
            ok = ev.set_state(s._widths(s.final))
            out[n] = (ok, ev.W.copy(), ev.P.copy(), ev.hot.copy())
    finally:
        _search._pick = real
        set_threads(before)
    assert ("eval_all_par", 2) in picked
    assert ev._work(np.ones(ev.G, bool), len(ev.parents)) >= _search.PARALLEL_WORK
    for a, b in zip(out[1], out[2]):
        assert np.array_equal(a, b)


def test_the_track_by_track_loop_beside_the_fused_refinement_takes_the_same_decisions():
    """cmu_01_01 (every frame kept at 120 fps) has two segments that read each other's keys (a
    frame just before a segment's start reads the previous key when t·fps rounds under it): with
    threads they are refined track by track beside the fused kernel refining the 170 others, which
    they share no segment, key or frame with. The chunk and the report are those of one thread, and
    the concurrent path ran."""
    from conftest import asset
    from skelanim.compress import budget_search
    from skelanim.offline.bvh import load_bvh
    from skelanim.threads import get_threads, set_threads
    a = load_bvh(asset("bvh/cmu_01_01_forward_jumps.bvh"))
    st = CompressionSettings.from_cli(None, 0.01, 5.644, a)
    st = CompressionSettings(**{**st.__dict__, "search_threshold": False, "quat_packing": "segment_largest"})
    before = get_threads()
    side = []
    real = budget_search.beside
    try:
        budget_search.beside = lambda fn, *args: side.append(int(args[0].sum())) or real(fn, *args)
        out = {}
        for n in (1, 2):
            set_threads(n)
            cc, rep = compress_clip(a.skeleton, a.clips[0], st)
            out[n] = (cc.to_chunk(), rep["trials"], rep["max_cm"], rep["bytes"])
    finally:
        budget_search.beside = real
        set_threads(before)
    assert side == [2]                  # once, at two threads: the two segments beside
    assert out[1] == out[2]
