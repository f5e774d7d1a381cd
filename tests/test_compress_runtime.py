"""The compressed-clip runtime: the CPU packed sampler and the GPU's GLSL decoder of the packed
streams, each against decoding every kept key of the stored chunk and interpolating
(``CompressedClip.sample_decoded``), at random times, clip ends, key times (steps included),
with non-uniform keys, every rotation packing, wide bit widths and more than one block of tracks."""
import numpy as np
import pytest

from conftest import gl_context
from skelanim import Clip
from skelanim.compress import CompressionSettings, compress_clip
from skelanim.compress.clip import CompressedClip


def _stored(cc):
    return CompressedClip.from_payload(cc.name, cc.to_chunk()[2])


def _retimed(c, seed, name):
    """The clip's keys at non-uniform times with steps (two keys at one time) every 7 keys."""
    gaps = np.random.default_rng(seed).uniform(0.3, 1.7, c.num_frames - 1) / c.fps
    gaps[3::7] = 0.0
    return Clip(name, c.fps, c.translations, c.rotations, c.scales, times=np.concatenate([[0.0], np.cumsum(gaps)]))


@pytest.fixture(scope="module")
def cases(builtin):
    """(label, stored compressed clip): every packing, with and without dropped keys, non-uniform
    keys with steps, and bit widths over 19 (the sampler's one-load-per-key limit)."""
    sk = builtin.skeleton
    out = []
    for i, (packing, thr) in enumerate([("drop_w", 0.0), ("smallest_three", 0.5), ("segment_largest", 0.0),
                                        ("segment_largest", 0.5)]):
        c = builtin.clips[i % len(builtin.clips)]
        cc, _ = compress_clip(sk, c, CompressionSettings(unit_cm=100.0, threshold_deg=thr, quat_packing=packing,
                                                         budget_includes_keys=thr == 0, refine=0))
        out.append((f"{c.name}-{packing}-t{thr}", _stored(cc)))
    nu = _retimed(builtin.clip("walk"), 3, "walk_steps")
    cc, _ = compress_clip(sk, nu, CompressionSettings(unit_cm=100.0, quat_packing="segment_largest", refine=0))
    out.append(("walk-nonuniform-steps", _stored(cc)))
    cc, _ = compress_clip(sk, builtin.clip("punch"), CompressionSettings(unit_cm=100.0, max_error_cm=1e-4,
                                                                         quat_packing="smallest_three", refine=0))
    assert cc.bits("r").max() > 19
    out.append(("punch-wide-bits", _stored(cc)))
    return out


def _times(c, seed, n=200):
    """Random times (some outside the clip), the ends, every source key time and the midpoints."""
    k = c.frame_times()
    return np.concatenate([np.random.default_rng(seed).uniform(-0.2, 1.2 * c.duration, n), [0.0, c.duration],
                           k, (k[1:] + k[:-1]) / 2])


def _agree(p, q, tol=1e-6):
    """Poses equal within tol (translations and scales relative to their size; q and -q alike)."""
    for a, b in ((p.translations, q.translations), (p.scales, q.scales)):
        assert np.all(np.abs(a - b) <= tol * (1 + np.abs(b))), np.abs(a - b).max()
    d = np.minimum(np.abs(p.rotations - q.rotations).max(-1), np.abs(p.rotations + q.rotations).max(-1))
    assert d.max() <= tol, d.max()


def test_packed_sampler_equals_the_decoder(cases):
    for label, c in cases:
        t = _times(c, len(label))
        for loop in (False, True):
            _agree(c.sample(t, loop), c.sample_decoded(t, loop))
        assert c._decoded is not None and c._tables is not None


def test_packed_sampler_steps_are_right_continuous(cases):
    """At a step (two kept keys at one time) the later key's pose, exactly as decoded."""
    c = dict(cases)["walk-nonuniform-steps"]
    kt = c.key_times()
    steps = np.nonzero(np.diff(kt) == 0)[0]
    assert len(steps) >= 3
    T, R, S = c.decode_keys()
    p = c.sample(kt[steps], loop=False)
    np.testing.assert_allclose(p.translations, T[steps + 1], atol=1e-6)
    d = np.minimum(np.abs(p.rotations - R[steps + 1]).max(-1), np.abs(p.rotations + R[steps + 1]).max(-1))
    assert d.max() <= 1e-6


def test_packed_sampler_more_than_one_block_of_tracks():
    """67 joints: rotation tracks in three blocks of 32 (the vector loops' unit), the last padded."""
    from skelanim.bench import synthetic_skeleton, synthetic_clips
    sk = synthetic_skeleton()
    c = synthetic_clips(sk, n_clips=1, frames=40)[0]
    cc, _ = compress_clip(sk, c, CompressionSettings(unit_cm=100.0, quat_packing="segment_largest", refine=0))
    cc = _stored(cc)
    assert int((np.asarray(cc.data["r_const_mask"]) == 0).sum()) > 64
    _agree(cc.sample(_times(cc, 5), loop=False), cc.sample_decoded(_times(cc, 5), loop=False))


def test_cursor_is_reused_across_frames(cases):
    """A cursor per character, kept between calls: characters playing forward at their own speeds
    (and one playing backward) sample what the decoder gives, and the cursor holds the key interval."""
    c = dict(cases)["walk-nonuniform-steps"]
    n = 7
    speed = np.linspace(0.3, 1.7, n)
    speed[-1] = -1.0
    cursor = np.zeros(n, np.int64)
    kt = c.key_times()
    for f in range(90):
        t = (f / 60.0 * speed) % c.duration
        _agree(c.sample(t, loop=False, cursor=cursor), c.sample_decoded(t, loop=False))
        want = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
        assert np.array_equal(cursor, want)


def test_sample_into_caller_arrays(cases):
    from skelanim.runtime import Pose
    c = cases[0][1]
    t = _times(c, 1)
    out = Pose(*(np.full((len(t), c.num_joints, k), np.nan, np.float32) for k in (3, 4, 3)))
    got = c.sample(t, out=out)
    assert all(g is o for g, o in zip(got, out))
    _agree(out, c.sample_decoded(t))


# -- the GPU samples the packed streams (GLSL decoder), agreeing with the CPU's packed sampler

@pytest.fixture(scope="module")
def ctx():
    return gl_context()


def test_gpu_samples_packed_streams_like_the_cpu(ctx, cases, builtin):
    from skelanim.gpu.pipeline import GpuPipeline
    clips = [c for _, c in cases] + [builtin.clip("run")]        # a dense clip beside them
    p = GpuPipeline(builtin.skeleton, clips)
    assert p.packed.tolist() == [True] * len(cases) + [False]
    dense = GpuPipeline(builtin.skeleton, clips, packed=False)
    assert p.clip_nbytes() < 0.5 * dense.clip_nbytes()          # the memory win is kept on the GPU
    for ci, c in enumerate(clips):
        # float32 times (the GPU's state buffer holds float32), clamped to the clip
        t = np.minimum(_times(c, ci).astype(np.float32).astype(np.float64), np.float32(c.duration))
        t = np.maximum(t, 0.0)
        p.upload_state(np.full(len(t), ci), t)
        p.dispatch(orient=False)
        _agree(p.read_local(), c.sample(t, loop=False), tol=1e-6)
    p.release()
    dense.release()


def test_gpu_crowd_on_compressed_clips_equals_cpu(ctx, cases, builtin):
    """A crowd of compressed clips, cross-fading, on the GPU (packed streams) and the CPU (the
    clips' own streams, ``streams=True``)."""
    from skelanim import Crowd
    clips = [c for label, c in cases if "t0.5" not in label]
    n = 40
    rng = np.random.default_rng(2)
    kw = dict(clip=rng.integers(0, len(clips), n), time=rng.uniform(0, 1, n), speed=rng.uniform(0.5, 1.5, n))
    cpu = Crowd(builtin.skeleton, clips, n, streams=True, **kw)
    gpu = Crowd(builtin.skeleton, clips, n, backend="gpu", **kw)
    for k in range(4):
        if k == 1:
            for c in (cpu, gpu):
                c.crossfade_to(np.arange(n) % 2 == 0, duration=0.3, frozen=False)
        fc, fg = cpu.update(0.07), gpu.update(0.07)
        assert np.abs(fc.world - fg.world).max() < 1e-5 * builtin.skeleton.height()
    assert gpu._gpu.packed.all()


@pytest.mark.parametrize("bank", ["all-packed", "mixed"])
def test_gpu_layer_stack_on_compressed_clips_equals_cpu(ctx, cases, builtin, bank):
    """User layers over compressed clips on the GPU (layers.comp samples packed clips from their
    streams, dense ones from the dense buffers past them) against the CPU, on the clips' streams
    and on their decoded frames: an override at weight 0.5, a masked upper-body override, an
    additive layer (compressed and raw), bases raw and compressed; steps of random length, so the
    times fall between keys, and a cross-fade. "all-packed" is the report's bank (every clip
    compressed: no dense frames at all); before the fix every character's world was NaN there."""
    from skelanim import Crowd
    from skelanim.builtin import lean_clip
    from skelanim.runtime import masks
    from skelanim.runtime.additive import make_additive
    sk = builtin.skeleton
    lean = make_additive(lean_clip(sk), name="lean")
    lean_z = _stored(compress_clip(sk, lean, CompressionSettings(unit_cm=100.0, refine=0))[0])
    packed = [c for _, c in cases]
    if bank == "all-packed":
        clips = packed + [lean_z]
        bases, over, add = np.arange(len(packed)), [1, len(packed) - 1], [len(clips) - 1]
    else:                         # raw and compressed bases, layer clips and additive clips
        raw = [builtin.clip("run"), builtin.clip("punch")]
        clips = packed + raw + [lean_z, lean]
        P = len(packed)
        bases, over, add = np.arange(P + 2), [P + 1, 1, P], [P + 2, P + 3]
    n = 36
    rng = np.random.default_rng(5)
    kw = dict(clip=rng.choice(bases, n), time=rng.uniform(0, 1, n), speed=rng.uniform(0.5, 1.5, n))
    crowds = [Crowd(sk, clips, n, streams=True, **kw), Crowd(sk, clips, n, **kw),
              Crowd(sk, clips, n, backend="gpu", **kw)]
    upper = masks.subtree(sk, "spine1")
    r = np.arange(n)
    for c in crowds:
        c.add_layer(int(over[0]), which=r % 3 == 0, weight=0.5, time=0.2)
        c.add_layer(int(over[1]), which=r % 3 == 1, mask=upper, weight=1.0, fade_in=0.2)
        c.add_layer(int(over[-1]), which=r % 4 == 2, weight=0.3, time=0.45)
        for i, a in enumerate(add):
            c.add_layer(int(a), which=r % len(add) == i, mode="additive", weight=0.7, time=0.1 * i)
    h = sk.height()
    for k, dt in enumerate(rng.uniform(0.01, 0.13, 6)):
        if k == 3:
            for c in crowds:
                c.crossfade_to(r % 5 == 0, int(bases[-1]), duration=0.3, frozen=False)
        cs, cd, g = (c.update(float(dt)) for c in crowds)
        assert np.isfinite(g.world).all()
        assert np.abs(cs.world - g.world).max() < 1e-5 * h
        assert np.abs(cd.world - g.world).max() < 1e-5 * h
        np.testing.assert_allclose(g.pose.translations, cs.pose.translations, atol=1e-5 * h)
    assert crowds[2]._gpu.layered and crowds[2]._gpu.packed.sum() == len(packed) + 1


def test_sample_rows_and_bad_input(cases):
    """Two clips filling one pose buffer by rows (the crowd's several-clips case); NaN times, rows
    out of range and an out of the wrong size are refused before anything is written."""
    from skelanim.errors import CompressionError
    from skelanim.runtime import Pose
    (_, a), (_, b) = cases[0], cases[4]
    ta, tb = _times(a, 3, 50), _times(b, 4, 50)
    n = len(ta) + len(tb)
    rows = np.random.default_rng(0).permutation(n)
    ra, rb = np.ascontiguousarray(rows[:len(ta)]), np.ascontiguousarray(rows[len(ta):])
    out = Pose(*(np.full((n, a.num_joints, k), np.nan, np.float32) for k in (3, 4, 3)))
    a.sample(ta, loop=True, out=out, rows=ra)
    b.sample(tb, loop=False, out=out, rows=rb)
    _agree(Pose(*(x[ra] for x in out)), a.sample_decoded(ta, True))
    _agree(Pose(*(x[rb] for x in out)), b.sample_decoded(tb, False))
    keep = [x.copy() for x in out]
    for bad, kw in ((np.array([0.1, np.nan]), {}), (np.array([0.1, -np.inf]), {}),
                    (np.array([0.1, 0.2]), {"rows": np.array([0, n])}),
                    (np.array([0.1, 0.2]), {"rows": np.array([-1, 0])}),
                    (np.zeros(n + 1), {})):
        with pytest.raises(CompressionError):
            a.sample(bad, out=out, **kw)
    assert all(np.array_equal(k, x, equal_nan=True) for k, x in zip(keep, out))


def _decoded_clip(c):
    """A dense clip of the decoder's keys (every key kept: one per frame, steps included)."""
    assert len(c.keys) == c.num_frames
    return Clip(c.name, c.fps, *c.decode_keys(), times=c.times)


def test_crowd_plays_compressed_clips_from_their_streams(cases, builtin):
    """A crowd with ``streams=True`` of compressed and dense clips, several clips per layer slot,
    cross-fading: sampled from the packed streams (the bank never builds its decoded frames, no
    clip decodes) and equal to a crowd of the decoder's reference frames; by default a crowd
    decodes the frames once instead (for the fused frame kernel, faster)."""
    from skelanim import Crowd
    every = [c for label, c in cases if "t0.5" not in label]        # every key kept
    clips = [_stored(c) for c in every]
    dense = builtin.clip("run")
    n = 30
    rng = np.random.default_rng(5)
    kw = dict(clip=rng.integers(0, len(clips) + 1, n), time=rng.uniform(0, 1, n), speed=rng.uniform(0.5, 1.5, n))
    crowd = Crowd(builtin.skeleton, clips + [dense], n, streams=True, **kw)
    ref = Crowd(builtin.skeleton, [_decoded_clip(c) for c in every] + [dense], n, **kw)
    assert crowd.streams and not ref.bank.compressed.any()
    for k in range(5):
        if k == 2:
            for c in (crowd, ref):
                c.crossfade_to(np.arange(n) % 3, duration=0.3, frozen=False)
        fc, fr = crowd.update(0.07), ref.update(0.07)
        assert np.abs(fc.world - fr.world).max() < 1e-5 * builtin.skeleton.height()
    assert crowd.bank._dense is None and all(c._decoded is None for c in clips)
    other = Crowd(builtin.skeleton, clips, 4)
    assert not other.streams
    other.update(0.1)
    assert other.bank._dense is not None


def test_animator_and_gpu_keep_compressed_clips_packed(ctx, cases, builtin):
    """Neither the single-character Animator nor the GPU pipeline builds the bank's decoded frames."""
    from skelanim.gpu.pipeline import GpuPipeline
    from skelanim.playback import Animator
    clips = [_stored(c) for _, c in cases]
    a = Animator(builtin.skeleton, clips)
    for _ in range(3):
        a.update(0.1)
    p = GpuPipeline(builtin.skeleton, clips)
    p.upload_state(np.zeros(4, np.int64), np.linspace(0, 0.5, 4))
    p.dispatch(orient=False)
    _agree(p.read_local(), clips[0].sample(np.linspace(0, 0.5, 4).astype(np.float32).astype(np.float64), loop=False))
    p.release()
    assert a.stack.bank._dense is None and p.bank._dense is None and all(c._decoded is None for c in clips)


def test_packed_sampler_threads_give_the_same_poses(cases):
    """Over several threads (blocks of characters, each the one-thread code) the poses are bit
    for bit those of one thread, with and without rows; a bad time is refused before any write."""
    from skelanim.errors import CompressionError
    from skelanim.runtime import Pose
    from skelanim.threads import get_threads, set_threads
    c = cases[3][1]
    n = 600
    t = np.random.default_rng(9).uniform(-1, 2 * c.duration, n)
    rows = np.random.default_rng(8).permutation(n)
    prev = get_threads()
    got = []
    try:
        for k in (1, 2):
            set_threads(k)
            a = Pose(*(np.full((n, c.num_joints, m), np.nan, np.float32) for m in (3, 4, 3)))
            b = Pose(*(np.full((n, c.num_joints, m), np.nan, np.float32) for m in (3, 4, 3)))
            c.sample(t, out=a, cursor=np.zeros(n, np.int64))
            c.sample(t, out=b, cursor=np.zeros(n, np.int64), rows=rows)
            got.append((a, b))
            bad = t.copy()
            bad[-1] = np.nan
            keep = [x.copy() for x in a]
            with pytest.raises(CompressionError):
                c.sample(bad, out=a)
            assert all(np.array_equal(x, y) for x, y in zip(keep, a))
    finally:
        set_threads(prev)
    (a1, b1), (a2, b2) = got
    for x1, y1, x2, y2 in zip(a1, b1, a2, b2):
        assert np.array_equal(x1, x2) and np.array_equal(y1, y2) and np.array_equal(x1, y1[rows])
    _agree(a1, c.sample_decoded(t))
