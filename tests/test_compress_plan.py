"""The encoder's plan and key sets against their NumPy references: the Numba Xiao scan, the lever
arms, the range and stream kernels, the size model, one track's widths and the dropped keyframes'
gate (the search itself: ``test_compress_search``)."""
import numpy as np
import pytest

from compress_clips import wobbly as _wobbly
from skelanim.compress import CompressionSettings, measure_error
from skelanim.compress import codec
from skelanim.compress.codec import _Analysis, xiao_keys, xiao_keys_reference


def test_size_model_is_the_chunk_size(builtin):
    """``_Plan.nbytes`` (no encoding) is ``len`` of the CLPZ payload, with key times and morphs too."""
    for kw in ({}, {"times": True, "morphs": True}):
        c = _wobbly(builtin, **kw)
        st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
        an = _Analysis(builtin.skeleton, c, st)
        plan = codec._Plan(builtin.skeleton, c, np.arange(c.num_frames), st, an, "segment_largest")
        for scale in (1e-3, 0.3, 1.0, 7.0, 1e3):
            s = np.full(plan.G, scale)
            w = {k: plan.widths(k, s) for k in plan.tracks}
            assert plan.nbytes(w) == plan.encode(s).nbytes()


@pytest.mark.parametrize("thr", [0.3, 2.0, 8.0])
def test_xiao_scan_equals_the_numpy_reference(builtin, thr):
    for clip in (builtin.clip("walk"), _wobbly(builtin, times=True), _wobbly(builtin, seed=5)):
        np.testing.assert_array_equal(xiao_keys(builtin.skeleton, clip, thr),
                                      xiao_keys_reference(builtin.skeleton, clip, thr))


@pytest.mark.parametrize("F,threads", [(23, 1), (700, 1), (700, 2)])
def test_lever_arms_are_the_farthest_distance_to_every_descendant(builtin, F, threads):
    """_Analysis.reach (the Numba kernel; over ranges of frames in parallel on a long clip with two
    threads) against a plain loop over every (joint, ancestor) pair and frame: the farthest the
    joint's origin gets from the ancestor's, plus the shell; bit for bit, as the NumPy norm rounds
    (the widths, so the bytes, are read from these)."""
    from skelanim.compress import _reach
    from skelanim.threads import get_threads, set_threads
    sk = builtin.skeleton
    c = _wobbly(builtin, F=F, seed=3)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    before = get_threads()
    calls = []
    par = _reach.max_reach_par
    try:
        set_threads(threads)
        _reach.max_reach_par = lambda *a: calls.append(a[-1]) or par(*a)
        an = _Analysis(sk, c, st)
    finally:
        _reach.max_reach_par = par
        set_threads(before)
    assert calls == ([2] if threads == 2 else [])
    pos = an.raw_world[..., :3, 3].astype(np.float64)    # float32 worlds, differences in float64
    shell = st.shell_cm / st.unit_cm
    want = np.full(sk.num_joints, shell)
    for j in range(sk.num_joints):
        k = j
        while k >= 0:
            want[k] = max(want[k], np.linalg.norm(pos[:, j] - pos[:, k], axis=-1).max() + shell)
            k = sk.parents[k]
    assert np.array_equal(an.reach, want)
    assert (an.reach[sk.parents[sk.parents >= 0]] > shell).all()      # every parent reaches a child


def test_xiao_bone_cache_gives_the_same_keys(builtin):
    """The real bone vectors kept across thresholds (``cache``, as one search does) give each
    threshold the keys of the NumPy reference scan."""
    c = _wobbly(builtin, F=60, seed=1)
    cache = {}
    for thr in (0.05, 0.5, 2.0):
        assert np.array_equal(xiao_keys(builtin.skeleton, c, thr, cache), xiao_keys_reference(builtin.skeleton, c, thr))
    assert "real" in cache


def test_plan_range_kernels_are_the_numpy_expressions():
    """The plan's Numba tables (``compress._ranges``) equal the NumPy expressions they replace, bit
    for bit, signs of zero included (a zero minimum is stored in the chunk): ties of 0.0 and -0.0,
    rotation keys flipped to a non-negative rebuilt component, segments of 16 keys and a short last."""
    from skelanim.compress import _ranges
    rng = np.random.default_rng(7)
    K, J = 53, 9
    seg = np.unique(np.concatenate([np.arange(0, K, 16), [K]])).astype(np.int64)
    for dt in (np.float32, np.float64):
        X = rng.choice(np.array([0.0, -0.0, 0.25, -0.5, 1.0], dt), size=(K, J, 3)).astype(dt)
        X[:, :4] = rng.choice(np.array([0.0, -0.0, 0.25], dt), size=(K, 4, 3))   # zero minima, mixed signs
        lo, hi = np.empty((J, 3)), np.empty((J, 3))
        _ranges.clip_range(X, lo, hi)
        for got, want in ((lo, X.min(0)), (hi, X.max(0))):
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
        safe = np.where(hi - lo > 0, hi - lo, 1.0)
        smin, smax = np.empty((len(seg) - 1, J, 3)), np.empty((len(seg) - 1, J, 3))
        _ranges.segment_range(X, lo, safe, seg, smin, smax)
        u = (X - lo) / safe
        for got, want in ((smin, np.minimum.reduceat(u, seg[:-1], axis=0)), (smax, np.maximum.reduceat(u, seg[:-1], axis=0))):
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
        m = np.empty(J, np.bool_)
        v = X.astype(np.float64)
        v[:, 3] = 0.5 + 1e-7 * rng.random((K, 3))
        _ranges.constant_within(v, 1e-6, m)
        np.testing.assert_array_equal(m, np.all(np.abs(v - v[:1]) <= 1e-6, axis=(0, 2)))
        assert m[3] and not m.all()
        v32 = v.astype(np.float32)                 # widened in the kernel: the float64 copy's answer
        m32 = np.empty(J, np.bool_)
        _ranges.constant_within(v32, 1e-6, m32)
        np.testing.assert_array_equal(m32, np.all(np.abs(v32.astype(np.float64) - v32[:1]) <= 1e-6, axis=(0, 2)))
    Q = rng.normal(size=(K, J, 4)).astype(np.float32)
    Q /= np.linalg.norm(Q, axis=-1, keepdims=True)
    Q[:, 1] = Q[0, 1] * np.where(rng.random(K) < 0.5, -1, 1)[:, None]      # constant up to sign
    Q[:, 2] = Q[0, 2] + rng.normal(0, 1e-4, (K, 4)).astype(np.float32)     # nearly
    q64 = Q.astype(np.float64)
    dots = np.abs(np.sum(q64 * q64[:1], -1))
    for thr in (1 - 0.5e-12 - 1e-12, 1 - 1e-8, float(np.median(dots))):
        got = np.empty(J, np.bool_)
        _ranges.rotation_constant(Q, thr, got)
        np.testing.assert_array_equal(got, np.all(dots >= thr, axis=0))
    assert got[1] and not got.all()
    R = rng.normal(size=(K, J, 4)).astype(np.float32)
    R[0, 2] = [0.0, -0.0, 0.6, -0.8]                               # zero rebuilt components
    R[1, 2] = [-0.0, 0.6, 0.0, -0.8]
    R[2, 2] = [0.0, -0.0, 0.6, -0.8]                               # flipped, with signed zeros
    L = np.argmax(np.abs(R), -1).astype(np.int64)
    L[:3, 2] = [0, 0, 3]
    anim = np.array([0, 2, 5, 8], np.int64)
    Xr, kL = np.empty((K, 4, 3), np.float32), np.empty((K, 4), np.float32)
    _ranges.rotation_values(R, L, anim, Xr, kL)
    s = np.sign(np.take_along_axis(R, L[..., None], -1))
    Rf = R * np.where(s == 0, 1, s)
    want_X = np.take_along_axis(Rf, _ranges.OTHERS[L], -1)[:, anim]
    want_k = np.take_along_axis(Rf[:, anim], L[:, anim][..., None], -1)[..., 0]
    for got, want in ((Xr, want_X), (kL, want_k)):
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
    lo = np.empty((len(seg) - 1, 4), np.float32)
    _ranges.segment_min(kL, seg, lo)
    np.testing.assert_array_equal(lo, np.minimum.reduceat(kL, seg[:-1], axis=0))


@pytest.mark.parametrize("dt", [np.float32, np.float64])
def test_stream_values_kernel_is_the_numpy_expression(dt):
    """The encoder's stream values (``_ranges.stream_values``) against the NumPy expressions it
    replaced (the values in ``clip.block_layout`` order, quantized with NumPy's rounding, half to
    even): widths 0..24, zero extents, values on the rounding ties, a short last segment."""
    from skelanim.compress import _ranges
    from skelanim.compress.clip import block_layout
    rng = np.random.default_rng(11)
    K, na = 45, 5
    seg = np.unique(np.concatenate([np.arange(0, K, 16), [K]])).astype(np.int64)
    G = len(seg) - 1
    X = rng.random((K, na, 3)).astype(dt)
    lo3 = rng.random((G, na, 3)) * 0.1
    ext3 = rng.random((G, na, 3)) + 0.5
    ext3[0, 1] = 0.0                                    # a zero extent: divided by 1
    bits = rng.integers(0, 25, (G, na)).astype(np.int64)
    bits[1, 2], bits[2, 0] = 0, 24
    X[:, 3] = (lo3[0, 3] + ext3[0, 3] * (np.arange(K)[:, None] + 0.5) / 7).astype(dt)   # ties at 3 bits
    bits[0, 3] = 3
    k, a, c, block = block_layout(seg, na)
    g = block // na
    e = ext3[g, a, c]
    widths = bits.ravel()[block]
    levels = (1 << widths) - 1
    want = np.where(widths > 0, np.round((X[k, a, c] - lo3[g, a, c]) / np.where(e > 0, e, 1) * levels), 0)
    want = np.clip(want, 0, levels).astype(np.int64)
    q, w = np.empty(X.size, np.int64), np.empty(X.size, np.int64)
    _ranges.stream_values(X, lo3, ext3, seg, bits, q, w)
    np.testing.assert_array_equal(w, widths)
    np.testing.assert_array_equal(q, want)


@pytest.mark.parametrize("times", [False, True])
def test_dropped_keyframes_gate_measures_a_sample_as_the_full_measurement(builtin, times):
    """The threshold gate (the kept keys alone over half the budget) first measures every 8th
    dropped frame: those per-frame errors are the full measurement's at the same frames, bit for
    bit, so a sample over the limit means the full clip is over it too."""
    c = _wobbly(builtin, F=200, times=times, seed=4)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    keys = xiao_keys(builtin.skeleton, c, 8.0)
    assert 4 < len(keys) < c.num_frames - 40
    keyed = codec.keyed_clip(c, keys)
    an = _Analysis(builtin.skeleton, c, st)
    full = measure_error(builtin.skeleton, c, keyed, st.unit_cm, st.shell_cm, an.raw_world)
    e, every = codec._keys_alone_error(builtin.skeleton, c, keyed, keys, st, an.raw_world, 0.0)
    dropped = np.setdiff1d(np.arange(c.num_frames), keys)[::8]
    assert not every and 0 < e["max_cm"] <= full["max_cm"]
    np.testing.assert_array_equal(e["per_frame"], full["per_frame"][dropped])
    e, every = codec._keys_alone_error(builtin.skeleton, c, keyed, keys, st, an.raw_world, np.inf)
    assert every and e["max_cm"] == full["max_cm"]


def test_one_tracks_widths_are_its_column(builtin):
    """Column a of the widths with adjustments is the unadjusted column plus its adjustment,
    clipped (how the refinement's single-track trials take a track's widths)."""
    from skelanim.compress.bits import MAX_BITS
    c = _wobbly(builtin)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    plan = codec._Plan(builtin.skeleton, c, np.arange(c.num_frames), st, an, "segment_largest")
    rng = np.random.default_rng(3)
    for scale in (2.0 ** rng.uniform(-4, 6, plan.G), np.full(plan.G, 1e3)):
        adj = {k: rng.integers(-3, 2, (plan.G, plan.tracks[k]["na"])) for k in plan.tracks}
        for kind in plan.tracks:
            for a in range(plan.tracks[kind]["na"]):
                col = plan.widths(kind, scale)[:, a]
                for ad in (None, adj):
                    step = 0 if ad is None else ad[kind][:, a]
                    np.testing.assert_array_equal(np.clip(col + step, 0, MAX_BITS), plan.widths(kind, scale, ad)[:, a])


def test_every_kinds_widths_at_once_are_each_kinds_widths(builtin):
    """``_Plan.widths_all`` (the kinds' columns side by side, one pass) gives the integers
    ``_Plan.widths`` gives kind by kind, at random per-segment scales with and without bit
    adjustments, for every packing; a plan without tracks has no widths."""
    from skelanim.compress.plan import _Plan
    c = _wobbly(builtin, F=200, seed=7)
    st = CompressionSettings(max_error_cm=0.01, unit_cm=100.0)
    an = _Analysis(builtin.skeleton, c, st)
    keys = np.arange(c.num_frames)
    rng = np.random.default_rng(3)
    for packing in ("drop_w", "segment_largest", "smallest_three"):
        plan = _Plan(builtin.skeleton, c, keys, st, an, packing)
        assert len(plan.tracks) >= 2
        for t in range(50):
            scale = 2.0 ** rng.uniform(-20, 12, plan.G)
            adj = None if t % 2 else {k: rng.integers(-3, 4, plan.tracks[k]["sens"].shape) for k in plan.tracks}
            both = plan.widths_all(scale, adj)
            assert list(both) == list(plan.tracks)
            for k in plan.tracks:
                assert both[k].flags.c_contiguous and np.array_equal(both[k], plan.widths(k, scale, adj))
    plan.tracks = {}
    assert plan.widths_all(np.ones(plan.G)) == {}
