"""The crowd's fast paths against its general path: the fused layer-stack frame (every slot sampled,
blended, world and skinning matrices in one kernel) against sample_pose + pose_to_world +
skinning_matrices of the NumPy reference, and the compiled schedule formulas (advance, weights,
times) against the NumPy formulas of playback.schedule, bit for bit: random times, clip ends,
mid-fade, masks, additive layers, every loop mode, non-uniform keys, root motion, 1 and 2 threads."""
import numpy as np
import pytest

from skelanim import Crowd
from skelanim.clip import Clip
from skelanim.math import qnormalize, qangle
from skelanim.playback import schedule
from skelanim.runtime import Pose, _kernels, pose_to_world, skinning_matrices
from skelanim.synthetic import synthetic_skeleton, synthetic_clips
from skelanim.threads import get_threads, set_threads

pytestmark = pytest.mark.skipif(not _kernels.wait(), reason="needs the compiled kernels (Numba)")


def _clips(sk, rng):
    """Two uniform clips and a non-uniform one (uneven keys and a step: two keys at one time)."""
    clips = synthetic_clips(sk, n_clips=2, frames=12, seed=3)
    F, J = 9, sk.num_joints
    times = np.array([0, .05, .2, .2, .31, .5, .52, .8, 1.1])
    r = qnormalize(sk.rest_rotations[None] + rng.normal(0, .3, (F, J, 4))).astype(np.float32)
    t = (sk.rest_translations[None] + rng.normal(0, .05, (F, J, 3))).astype(np.float32)
    s = rng.uniform(.8, 1.2, (F, J, 3)).astype(np.float32)
    return clips + [Clip("uneven", 30.0, t, r, s, times=times)]


def _crowd(sk, clips, n, rng, root_motion="keep"):
    c = Crowd(sk, clips, n, clip=rng.integers(0, 3, n), time=rng.uniform(-2, 2, n), speed=rng.uniform(-1.5, 2, n),
              root_motion=root_motion)
    c.loops[...] = rng.integers(0, 3, c.loops.shape)
    sel = rng.uniform(size=n) < .6
    c.crossfade_to(sel, duration=rng.uniform(0, .3, sel.sum()))
    m = c.add_mask(rng.uniform(0, 1, sk.num_joints) * (rng.uniform(size=sk.num_joints) < .7))
    c.add_layer(2, which=np.arange(0, n, 3), weight=0.6, mask=m, loop="ping_pong", time_scale=1.3)
    c.add_layer(1, which=np.arange(1, n, 4), weight=0.4, mode="additive", loop="once", fade_in=0.2)
    c.add_layer(0, which=np.arange(2, n, 5), weight=0.05)
    low = np.arange(4, n, 10)                                     # total under the threshold: the rest pose fills in
    c.set_weight(c.primary[low], 0.03, which=low)
    c.playing[::7] = False
    return c


def _general(c):
    """The general path, NumPy reference world and skinning matrices."""
    pose = c.sample_pose()
    world = pose_to_world(c.skeleton, pose, backend="numpy")
    if c.root_motion == "apply":
        world = np.matmul(c.root_transform[:, None], world)
    return pose, world, skinning_matrices(c.skeleton, world, backend="numpy")


@pytest.mark.parametrize("threads,root_motion", [(1, "keep"), (2, "keep"), (1, "apply")])
def test_fused_frame_equals_general_path(threads, root_motion):
    rng = np.random.default_rng(threads)
    sk = synthetic_skeleton(J=23, seed=2)
    clips = _clips(sk, rng)
    n = 300 if threads > 1 else 40                 # 300: the multi-threaded wrapper (>= 2 blocks)
    prev = get_threads()
    set_threads(threads)
    try:
        c = _crowd(sk, clips, n, rng, root_motion)
        dts = [0.0, 0.07, 0.11, 0.5, -0.3, 1 / 60, 2.0]       # mid-fade, fades ending, reversing, clip ends
        for k, dt in enumerate(dts):
            if k == 3:
                c.crossfade_to(rng.uniform(size=n) < .5, duration=0.4, frozen=bool(k % 2))
            if k == 5:                                        # clip ends exactly: ONCE clamps, REPEAT wraps
                c.phases[:, 0] = c.durations()[:, 0] * rng.integers(-2, 3, n)
            f = c.update(dt)
            assert c._static is not None and c._static[2] is not None      # the fused path ran
            got = [x.copy() for x in (*f.pose, f.world, f.skinning)]
            pose, world, skin = _general(c)
            np.testing.assert_allclose(got[0], pose.translations, atol=1e-6)
            np.testing.assert_allclose(got[2], pose.scales, atol=1e-6)
            assert qangle(got[1], pose.rotations).max() < 1e-5
            np.testing.assert_allclose(got[3], world, atol=2e-5)
            np.testing.assert_allclose(got[4], skin, atol=2e-5)
    finally:
        set_threads(prev)


def _pair(seed):
    from skelanim.tracks import ClipTracks
    rng = np.random.default_rng(seed)
    sk = synthetic_skeleton(J=5, seed=1)
    clips = _clips(sk, rng)
    tracks = {"c0": ClipTracks("c0", [(0.0, "start"), (0.2, "step")]), "uneven": ClipTracks("uneven", [(1.1, "end")])}
    pair = _crowd(sk, clips, 50, np.random.default_rng(seed)), _crowd(sk, clips, 50, np.random.default_rng(seed))
    for c in pair:
        c.set_tracks(tracks)
    return pair


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_schedule_equals_numpy_formulas(seed, monkeypatch):
    fast, ref = _pair(seed)
    real = schedule._compiled
    fired = 0
    for k, dt in enumerate([1 / 60, 0.0, -0.25, 0.4, 0.13, 3.0, -5.0, 0.05]):
        if k == 4:
            for c in (fast, ref):
                c.direction[::3] = -1
                idx = np.arange(2, 50, 5)
                c.remove_layer(np.argmax(c.role[idx] == schedule.USER, 1), which=idx, fade_out=0.2)
        fast.advance(dt)
        monkeypatch.setattr(schedule, "_compiled", lambda: None)
        ref.advance(dt)
        wr, tr, w32r = ref._snapshot3()
        monkeypatch.setattr(schedule, "_compiled", real)
        wf, tf, w32f = fast._snapshot3()
        for name in ("phases", "w_clock", "clip_ids", "role", "release", "w_from", "w_to"):
            assert np.array_equal(getattr(fast, name), getattr(ref, name)), name
        assert np.array_equal(wf, wr) and np.array_equal(tf, tr) and np.array_equal(w32f, w32r)
        assert np.array_equal(wf, ref.weights) and np.array_equal(tf, ref.layer_times())
        assert fast.fired == ref.fired
        fired += len(fast.fired)
    assert fired > 0                    # events were crossed (and fired alike)


@pytest.mark.parametrize("bad", [None, "clip", "phase"])
def test_threaded_snapshot_is_the_one_thread_pass(bad):
    """The schedule's snapshot over threads (``snapshot_par``: each thread on the characters the
    fused frame gives it next) writes the one-thread pass's bits, and says a slot is unusable (a
    clip id past the bank, a time that is not finite) wherever that slot falls: 3 to 5 blocks, a
    few hundred characters, two layers fading."""
    if not _kernels.available():
        pytest.skip("numba missing: only the NumPy path exists")
    from skelanim.runtime import _stack_kernels as K
    sk = synthetic_skeleton(J=5, seed=2)
    c = _crowd(sk, synthetic_clips(sk, n_clips=3, frames=7), 301, np.random.default_rng(4))
    c.advance(0.37)
    if bad == "clip":
        c.clip_ids[287, 0] = 7
    elif bad == "phase":
        c.phases[150, 0] = np.nan
    args = (c.phases, c.clip_ids, c.loops, c.bank.durations, c.w_from, c.w_to, c.w_clock, c.w_span, c.w_scale)
    shape = c.phases.shape
    outs = lambda: (np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan, np.float32))
    ref = outs()
    ok = K.snapshot(*args, *ref)
    assert ok == (bad is None)
    for blocks in (3, 4, 5):
        got = outs()
        assert K.snapshot_par(*args, *got, blocks) == ok
        for x, y in zip(got, ref):
            assert np.array_equal(x, y, equal_nan=True)


def test_fused_frame_leaves_bad_slots_to_the_general_path_errors():
    """A clip id past the bank or a NaN phase written into the state directly: the general path's
    error (the fused kernel, which does not check bounds, must not read such a slot)."""
    from skelanim.errors import SkelanimError
    sk = synthetic_skeleton(J=4, seed=1)
    for bad in ("clip", "phase"):
        c = Crowd(sk, synthetic_clips(sk, n_clips=2, frames=5), 3)
        c.update(0.1)
        if bad == "clip":
            c.clip_ids[1, 0] = 7
        else:
            c.phases[2, 0] = np.nan
        with pytest.raises(SkelanimError, match="out of range|NaN"):
            c.update(0.1)


@pytest.mark.parametrize("bad", [None, "clip", "phase"])
def test_snapshot_and_frame_in_one_call_give_the_two_calls_bits(bad):
    """``snapshot_frame_par`` (the schedule's snapshot and the fused frame in one parallel call, as
    ``Crowd.update`` runs them over threads) writes the one-thread snapshot's bits and, where every
    slot is valid, the one-thread fused frame's pose, world and skinning matrices bit for bit, at 2
    to 5 threads' worth of home ranges; a bad slot anywhere makes it answer False. Then a crowd of
    300 at 2 threads with such a slot raises the general path's error."""
    if not _kernels.available():
        pytest.skip("numba missing: only the NumPy path exists")
    from skelanim.errors import SkelanimError
    from skelanim.runtime import _stack_kernels as K
    from skelanim.runtime import frame as F
    sk = synthetic_skeleton(J=6, seed=2)
    c = _crowd(sk, synthetic_clips(sk, n_clips=3, frames=7), 301, np.random.default_rng(5))
    c.advance(0.41)
    live = np.nonzero((c.clip_ids[:, 0] >= 0) & (c.weights[:, 0] > 0))[0]
    if bad == "clip":
        c.clip_ids[live[-1], 0] = 7                  # in the last thread's range
    elif bad == "phase":
        c.phases[live[len(live) // 2], 0] = np.nan
    st = F.stack_static(sk, c.bank, c.masks, c._rest32)
    shape, J, n = c.phases.shape, sk.num_joints, c.n
    snap = lambda: (np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan, np.float32))
    bufs = lambda: (Pose(*(np.full((n, J, k), np.nan, np.float32) for k in (3, 4, 3))),
                    np.full((n, J, 4, 4), np.nan, np.float32), np.full((n, J, 4, 4), np.nan, np.float32))
    sched = (c.phases, c.clip_ids, c.loops, c.bank.durations, c.w_from, c.w_to, c.w_clock, c.w_span, c.w_scale)
    ref_snap = snap()
    ok = K.snapshot(*sched, *ref_snap)
    assert ok == (bad is None)
    ref_pose, ref_world, ref_skin = bufs()
    if ok:
        F.stack_frame(st, c.clip_ids, ref_snap[1], ref_snap[2], c.mask_idx, c.modes, c.threshold, None,
                      ref_pose, ref_world, ref_skin)
    K_, head, masks, tables, parents, inv_bind = st
    thr = np.float32(max(float(c.threshold), 1e-6))
    for threads in (2, 3, 5):
        got_snap = snap()
        pose, world, skin = bufs()
        assert K.snapshot_frame_par(*sched, *got_snap, *head, masks, c.mask_idx, c.modes, *tables, thr, parents,
                                    inv_bind, F._NO_ROOT, False, *pose, world, skin, threads) == ok
        for x, y in zip(got_snap, ref_snap):
            assert np.array_equal(x, y, equal_nan=True)
        if ok:
            for x, y in zip((*pose, world, skin), (*ref_pose, ref_world, ref_skin)):
                assert np.array_equal(x, y)
    if bad is not None:
        prev = get_threads()
        set_threads(2)
        try:
            with pytest.raises(SkelanimError, match="out of range|NaN"):
                c.update(0.0)
        finally:
            set_threads(prev)
