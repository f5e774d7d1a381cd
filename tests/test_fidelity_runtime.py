"""Runtime fidelity: explicit (non-uniform, stepped) key times and morph targets, against references
written here from the definitions (last key at or before t, right-continuous at a step; lerp / slerp
between keys; p + Σ w·Δp before skinning)."""
import numpy as np
import pytest

from skelanim.clip import Clip, ClipBank
from skelanim.math import qnormalize


def ref_slerp(a, b, t):
    """Textbook slerp (trigonometric), shortest arc, float64."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.sum(a * b, -1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    s = np.sin(th)
    small = s < 1e-6
    wa = np.where(small, 1 - t, np.sin((1 - t) * th) / np.where(small, 1, s))
    wb = np.where(small, t, np.sin(t * th) / np.where(small, 1, s))
    q = wa * a + wb * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def ref_key(times, t, loop):
    """(i0, i1, alpha) by the definition, one time at a time (a reference: loops are fine here)."""
    d = times[-1]
    if loop:
        t = t % d if d > 0 else 0.0
    else:
        t = min(max(t, 0.0), d)
    F = len(times)
    i = max(i for i in range(F) if times[i] <= t)          # last key at or before t
    if i == F - 1:
        return F - 1, F - 1, 0.0
    return i, i + 1, (t - times[i]) / (times[i + 1] - times[i])


def ref_sample(clip, t, loop):
    i0, i1, a = ref_key(clip.times if clip.times is not None else clip.frame_times(), t, loop)
    T = clip.translations.astype(np.float64)
    S = clip.scales.astype(np.float64)
    R = clip.rotations.astype(np.float64)
    return (T[i0] + (T[i1] - T[i0]) * a, ref_slerp(R[i0], R[i1], a), S[i0] + (S[i1] - S[i0]) * a)


def stepped_clip(F=23, J=5, seed=0, W=0, name="nu"):
    """A clip with irregular key times, two steps (duplicate times) inside and one at the end."""
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.01, 0.3, F - 1)
    if F > 12:
        gaps[[3, 11, F - 2]] = 0.0                # steps: keys 3/4, 11/12 and the last two share a time
    times = np.concatenate([[0.0], np.cumsum(gaps)])
    T = rng.normal(0, 1, (F, J, 3))
    R = qnormalize(rng.normal(0, 1, (F, J, 4)))
    S = rng.uniform(0.5, 1.5, (F, J, 3))
    w = rng.uniform(0, 1, (F, W)) if W else None
    return Clip(name, 24.0, T, R, S, times=times, morph_weights=w)


def probe_times(clip, n=300, seed=1):
    """Random times (beyond both ends too), every key, every midpoint, and the clip ends."""
    k = clip.frame_times()
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-0.5, 2.5 * clip.duration, n), k, (k[1:] + k[:-1]) / 2,
                           [0.0, clip.duration, -clip.duration, 2 * clip.duration]])


@pytest.mark.parametrize("loop", [True, False])
def test_key_search_matches_the_definition(loop):
    c = stepped_clip()
    u = Clip("u", 30.0, c.translations[:9], c.rotations[:9], c.scales[:9])
    bank = ClipBank([u, c, stepped_clip(F=2, seed=3, name="two")])
    for ci, clip in enumerate(bank.clips):
        t = probe_times(clip)
        f0, f1, a = bank.frame_coords(np.full(len(t), ci), t, loop)
        base = bank.offsets[ci]
        kt = clip.frame_times()
        for x, g0, g1, ga in zip(t, f0, f1, a):
            r0, r1, ra = ref_key(kt, x, loop)
            v0 = clip.translations[r0] + (clip.translations[r1] - clip.translations[r0]) * ra
            w0 = clip.translations[g0 - base] + (clip.translations[g1 - base] - clip.translations[g0 - base]) * ga
            assert np.allclose(v0, w0, atol=1e-5), (clip.name, x)


def test_step_is_right_continuous_and_ends():
    c = stepped_clip()
    k = c.times
    T = c.sample(np.array([k[3], k[4], k[3] - 1e-9, k[-1]]), loop=False).translations
    assert np.allclose(T[0], c.translations[4]) and np.allclose(T[1], c.translations[4])   # later key at the step
    left = c.translations[2] + (c.translations[3] - c.translations[2]) * ((k[3] - 1e-9 - k[2]) / (k[3] - k[2]))
    assert np.allclose(T[2], left, atol=1e-5)                                             # just before: from key 3
    assert np.allclose(T[3], c.translations[-1])                                          # clamp: the last key
    L = c.sample(np.array([k[-1], 0.0]), loop=True).translations
    assert np.allclose(L[0], c.translations[0]) and np.allclose(L[1], c.translations[0])  # loop: wraps to key 0


@pytest.mark.parametrize("loop", [True, False])
def test_sampling_non_uniform_matches_reference(loop):
    c = stepped_clip(J=7)
    t = probe_times(c)
    p = c.sample(t, loop=loop)
    ref = [ref_sample(c, x, loop) for x in t]
    for k, got in enumerate(p):
        want = np.stack([r[k] for r in ref])
        if k == 1:
            got = got * np.sign(np.sum(got * want, -1, keepdims=True))
        assert np.abs(got - want).max() < 2e-5


def test_numba_key_search_equals_numpy_twin():
    bank = ClipBank([stepped_clip(seed=s, name=f"c{s}") for s in range(3)]
                    + [Clip("u", 30.0, *(np.ones((4, 5, d)) for d in (3, 4, 3)))])
    rng = np.random.default_rng(5)
    ids = rng.integers(0, 4, 2000)
    from skelanim.clip import wrap_time
    t = rng.uniform(-1, 10, 2000)
    for loop in (True, False):
        got = bank.frame_coords(ids, t, loop)
        want = bank._frame_coords_numpy(ids, wrap_time(t, bank.durations[ids], loop))
        for g, w in zip(got, want):
            assert np.array_equal(g, w)
