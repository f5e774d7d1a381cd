"""A layered Crowd against a per-character reference written here in plain NumPy (float64, loops
over characters, layers and joints; no skelanim sampling, blending or world code):

- each layer's clip-local time from its start phase, dt, the character's speed and the layer's
  time scale under its loop mode (repeat: modulo, once: clamped, ping-pong: mirrored);
- each clip sampled at that time from its key arrays (key search, lerp T / S, shortest-arc slerp
  R; two keys at one time are a step where the later key wins; clamped at the ends);
- the layers blended as documented (``blend_layers``): override layers in slot order, T / S
  lerped and R slerped by w / (total so far) with w = weight × mask; under the threshold the rest
  pose fills in; then additive layers (t += w·Δt, s *= 1 + w·(Δs − 1), r = r · slerp(1, Δr, w));
- world matrices by composing T · R · S down the hierarchy.

Hypothesis draws the mix: characters, base clips, up to three user layers each (clip, weight from
0 to 1 including values under the threshold, override / additive, a random or no mask, start
time, loop mode, time scale, fade-in, added before or after the first update), a cross-fade
(frozen or not) to another clip, and the times: exactly a clip's end or start, exactly a key (a step
too), between keys, anywhere; then updates of dt = 0 and a random dt. The GPU backend gets the
same check (fewer examples): it found that a layer time a float64 ulp before a step (2.6 s × 0.5
mod 1.1 s = 0.19999999999999996 s, the step at 0.2 s) took the later key on the GPU, whose float32
time rounded onto the step, and the earlier one on the CPU; the upload now keeps the CPU's side
(``skelanim.gpu.pipeline.shader_times``).
"""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import gl_context
from skelanim import Crowd
from skelanim.clip import Clip
from skelanim.math import qnormalize
from skelanim.playback.time_controller import LoopMode
from skelanim.synthetic import synthetic_skeleton, synthetic_clips

J = 7
SK = synthetic_skeleton(J=J, seed=5)


def _clips():
    rng = np.random.default_rng(11)
    out = list(synthetic_clips(SK, n_clips=2, frames=10, seed=4))           # uniform, 30 fps
    for name, times in (("uneven", [0, .05, .2, .2, .31, .5, .52, .8, 1.1]),       # a step at 0.2
                        ("step_end", [0, .13, .4, .4, .7, .7])):                      # steps, one at the end
        F = len(times)
        r = qnormalize(SK.rest_rotations[None] + rng.normal(0, .5, (F, J, 4))).astype(np.float32)
        t = (SK.rest_translations[None] + rng.normal(0, .1, (F, J, 3))).astype(np.float32)
        s = rng.uniform(.7, 1.3, (F, J, 3)).astype(np.float32)
        out.append(Clip(name, 30.0, t, r, s, times=np.array(times, float)))
    return out


CLIPS = _clips()
KEYS = [c.frame_times() for c in CLIPS]
DUR = [float(k[-1]) for k in KEYS]


# ------------------------------------------------------------------ the reference
def qmul(a, b):
    x1, y1, z1, w1 = a
    x2, y2, z2, w2 = b
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def slerp(a, b, f):
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    d = float(a @ b)
    if d < 0:
        b, d = -b, -d
    if d > 1 - 1e-12:
        q = a + (b - a) * f
    else:
        th = np.arccos(min(d, 1.0))
        q = (np.sin((1 - f) * th) * a + np.sin(f * th) * b) / np.sin(th)
    return q / np.linalg.norm(q)


def sample(ci, t, clips=None):
    """(T (J, 3), R (J, 4), S (J, 3)) of clip ci (of ``clips``, else CLIPS) at clip-local time t."""
    c = (CLIPS if clips is None else clips)[ci]
    kt = c.frame_times()
    F = len(kt)
    i = min(max(int(np.searchsorted(kt, t, side="right")) - 1, 0), F - 2)
    span = kt[i + 1] - kt[i]
    a = 1.0 if span <= 0 else min(max((t - kt[i]) / span, 0.0), 1.0)
    T = c.translations.astype(np.float64)
    R = c.rotations.astype(np.float64)
    S = c.scales.astype(np.float64)
    return (T[i] + (T[i + 1] - T[i]) * a, np.array([slerp(R[i, j], R[i + 1, j], a) for j in range(J)]),
            S[i] + (S[i + 1] - S[i]) * a)


def clip_time(phase, d, loop):
    if loop == 0:
        return phase % d
    if loop == 1:
        return min(max(phase, 0.0), d)
    m = phase % (2 * d)
    return m if m <= d else 2 * d - m


def blend(layers, threshold):
    """layers: [(pose, weight, mask (J,), additive)] in slot order -> (T, R, S) (J, ...)."""
    rT, rR, rS = (x.astype(np.float64) for x in (SK.rest_translations, SK.rest_rotations, SK.rest_scales))
    T, R, S = rT.copy(), rR.copy(), rS.copy()
    for j in range(J):
        tot = 0.0
        for (lt, lr, ls), w, m, add in layers:
            wj = w * m[j]
            if add or wj <= 0:
                continue
            tot += wj
            f = wj / tot
            T[j] += (lt[j] - T[j]) * f
            S[j] += (ls[j] - S[j]) * f
            R[j] = slerp(R[j], lr[j], f)
        if tot < threshold:
            f = tot / threshold
            T[j] = rT[j] + (T[j] - rT[j]) * f
            S[j] = rS[j] + (S[j] - rS[j]) * f
            R[j] = slerp(rR[j], R[j], f)
        for (lt, lr, ls), w, m, add in layers:
            wj = w * m[j]
            if not add or wj <= 0:
                continue
            T[j] += lt[j] * wj
            S[j] *= 1 + (ls[j] - 1) * wj
            R[j] = qmul(R[j], slerp(np.array([0, 0, 0, 1.0]), lr[j], wj))
    return T, R, S


def world(T, R, S):
    out = np.zeros((J, 4, 4))
    for j in range(J):
        x, y, z, w = R[j] / np.linalg.norm(R[j])
        M = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        L = np.eye(4)
        L[:3, :3] = M * S[j][None, :]
        L[:3, 3] = T[j]
        p = SK.parents[j]
        out[j] = L if p < 0 else out[p] @ L
    return out


def angle(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return 2 * np.arccos(np.clip(np.abs((a * b).sum(-1)), 0, 1))


# ------------------------------------------------------------------ what hypothesis draws
def a_time(ci):
    """A clip-local start time of clip ci: its end / start exactly, a key exactly, between keys, a
    phase beyond the clip (loops), or anywhere."""
    kt, d = KEYS[ci], DUR[ci]
    return st.one_of(st.sampled_from([0.0, d, -d, 2 * d]),
                     st.sampled_from(list(kt)),
                     st.tuples(st.integers(0, len(kt) - 2), st.floats(0.01, 0.99)).map(
                         lambda p: float(kt[p[0]] + (kt[p[0] + 1] - kt[p[0]]) * p[1])),
                     st.floats(-2.5 * d, 2.5 * d))


layer = st.integers(0, len(CLIPS) - 1).flatmap(lambda ci: st.fixed_dictionaries({
    "clip": st.just(ci), "time": a_time(ci),
    "weight": st.one_of(st.sampled_from([0.0, 1.0, 0.05, 0.5]), st.floats(0.0, 1.0)),
    "additive": st.booleans(), "mask": st.one_of(st.none(), st.integers(0, 2 ** 31 - 1)),
    "loop": st.integers(0, 2), "scale": st.sampled_from([1.0, 0.5, 1.7, -1.0]),
    "fade_in": st.sampled_from([0.0, 0.0, 0.3, 2.0]), "late": st.booleans()}))
character = st.integers(0, len(CLIPS) - 1).flatmap(lambda ci: st.fixed_dictionaries({
    "clip": st.just(ci), "time": a_time(ci), "speed": st.sampled_from([1.0, 0.0, -1.0, 1.3]),
    "loop": st.integers(0, 2), "layers": st.lists(layer, max_size=3),
    "fade": st.one_of(st.none(), st.tuples(st.integers(0, len(CLIPS) - 1), st.sampled_from([0.25, 1.0]),
                                           st.booleans()))}))


def run_and_compare(chars, dt, threshold, crowd_clips=None, ref_clips=None, **crowd_kw):
    """Build the crowd, update it by 0, start the cross-fades and add the ``late`` layers, update by
    ``dt``, and compare every character with the reference after each update. ``crowd_clips``: the
    clips the crowd plays (CLIPS); ``ref_clips``: the dense clips the reference samples (CLIPS)."""
    n = len(chars)
    crowd = Crowd(SK, CLIPS if crowd_clips is None else crowd_clips, n, clip=np.array([c["clip"] for c in chars]), time=np.array([c["time"] for c in chars]),
                  speed=np.array([c["speed"] for c in chars]), threshold=threshold, **crowd_kw)
    crowd.loops[np.arange(n), crowd.primary] = [c["loop"] for c in chars]
    # per character {slot: layer}; a layer's weight goes w_from -> w_to over span s of its fade clock
    plan = [{int(crowd.primary[i]): dict(clip=c["clip"], phase=c["time"], scale=1.0, loop=c["loop"], w_from=1.0,
                                          w_to=1.0, span=0.0, clock=0.0, mask=np.ones(J), additive=False, frozen=False)}
            for i, c in enumerate(chars)]

    def add(late):
        for i, c in enumerate(chars):
            for ly in c["layers"]:
                if ly["late"] != late:
                    continue
                m = None if ly["mask"] is None else np.random.default_rng(ly["mask"]).uniform(0, 1, J) * \
                    (np.random.default_rng(ly["mask"] + 1).uniform(size=J) < 0.7)
                mid = None if m is None else crowd.add_mask(m)
                slot = int(crowd.add_layer(ly["clip"], which=[i], weight=ly["weight"], fade_in=ly["fade_in"],
                                           mode="additive" if ly["additive"] else "override", mask=mid,
                                           time=ly["time"], time_scale=ly["scale"], loop=LoopMode(ly["loop"]))[0])
                assert slot not in plan[i]
                plan[i][slot] = dict(clip=ly["clip"], phase=ly["time"], scale=ly["scale"], loop=ly["loop"],
                                     w_from=0.0 if ly["fade_in"] > 0 else ly["weight"], w_to=ly["weight"],
                                     span=ly["fade_in"], clock=0.0, frozen=False, additive=ly["additive"],
                                     mask=np.ones(J) if m is None else m.astype(np.float32).astype(np.float64))

    def crossfade():
        for i, c in enumerate(chars):
            if c["fade"] is None:
                continue
            clip, span, frozen = c["fade"]
            old = int(crowd.primary[i])
            crowd.crossfade_to([i], clip=clip, duration=span, frozen=frozen)
            new = int(crowd.primary[i])
            assert new not in plan[i]
            plan[i][old].update(w_from=1.0, w_to=0.0, span=span, clock=0.0, frozen=frozen, release=True)
            plan[i][new] = dict(clip=clip, phase=0.0, scale=1.0, loop=plan[i][old]["loop"], w_from=0.0, w_to=1.0,
                                span=span, clock=0.0, mask=np.ones(J), additive=False, frozen=False)

    add(False)
    for k, step in enumerate((0.0, dt)):
        if k == 1:
            crossfade()
            add(True)
        frame = crowd.update(step)
        times, weights = crowd.layer_times(), crowd.weights
        for i, c in enumerate(chars):
            layers = []
            for slot in sorted(plan[i]):                               # slot order
                ly = plan[i][slot]
                d = DUR[ly["clip"]]
                if not ly["frozen"]:
                    ly["phase"] += step * c["speed"] * ly["scale"]
                if ly["loop"] == 1:                                    # ONCE clamps the phase itself
                    ly["phase"] = min(max(ly["phase"], 0.0), d)
                ly["clock"] += step                                    # the fade clock runs while playing
                u = min(ly["clock"] / ly["span"], 1.0) if ly["span"] > 0 else 1.0
                w = ly["w_from"] + (ly["w_to"] - ly["w_from"]) * u
                if ly.get("release") and u >= 1.0:                     # faded out: the slot is free
                    assert crowd.clip_ids[i, slot] == -1 and weights[i, slot] == 0, (i, slot)
                    del plan[i][slot]
                    continue
                p = ly["phase"]
                t = clip_time(p, d, ly["loop"])
                got = float(times[i, slot])
                # the schedule's time, to float rounding (a wrap can land on either side of the seam)
                close = abs(got - t) <= 1e-9 * max(1.0, abs(p)) or (
                    ly["loop"] != 1 and abs(abs(got - t) - d) <= 1e-9 * max(1.0, abs(p)))
                assert close, (i, slot, got, t)
                assert crowd.clip_ids[i, slot] == ly["clip"], (i, slot)
                assert weights[i, slot] == pytest.approx(w, abs=1e-9), (i, slot)
                layers.append((sample(ly["clip"], got, ref_clips), w, ly["mask"], ly["additive"]))
            T, R, S = blend(layers, threshold)
            where = f"character {i}, dt {step}, slots {sorted(plan[i])}, times {times[i]}, weights {weights[i]}"
            np.testing.assert_allclose(frame.pose.translations[i], T, atol=2e-5, err_msg=where)
            np.testing.assert_allclose(frame.pose.scales[i], S, atol=2e-5, err_msg=where)
            assert angle(frame.pose.rotations[i].astype(np.float64), R).max() < 2e-4, where
            np.testing.assert_allclose(frame.world[i].astype(np.float64), world(T, R, S), atol=1e-4, err_msg=where)
    return crowd


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chars=st.lists(character, min_size=1, max_size=5), dt=st.floats(0.0, 0.9), threshold=st.sampled_from([0.1, 0.3]))
def test_layered_crowd_matches_a_per_character_reference(chars, dt, threshold):
    run_and_compare(chars, dt, threshold)


def _packed():
    """CLIPS compressed (0.05 cm at 1 unit = 1 cm; the steps and uneven key times kept) and the dense
    clips their keys decode to, which the reference then samples."""
    from skelanim.compress import CompressionSettings, compress_clip
    packed = [compress_clip(SK, c, CompressionSettings(max_error_cm=0.05, unit_cm=1.0))[0] for c in CLIPS]
    return packed, [p.to_dense() for p in packed]


PACKED, DECODED = _packed()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chars=st.lists(character, min_size=1, max_size=5), dt=st.floats(0.0, 0.9), threshold=st.sampled_from([0.1, 0.3]))
def test_layered_crowd_on_packed_streams_matches_the_reference(chars, dt, threshold):
    """The same with compressed clips sampled from their packed streams (``streams=True``: a key
    cursor per layer slot) against the reference on their decoded keys."""
    assert all(np.array_equal(p.frame_times(), c.frame_times()) for p, c in zip(PACKED, CLIPS))
    crowd = run_and_compare(chars, dt, threshold, crowd_clips=PACKED, ref_clips=DECODED, streams=True)
    assert crowd.streams and crowd.bank.compressed.all()


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chars=st.lists(character, min_size=1, max_size=5), dt=st.floats(0.0, 0.9), threshold=st.sampled_from([0.1, 0.3]))
def test_layered_gpu_crowd_matches_the_reference(chars, dt, threshold):
    gl_context()
    run_and_compare(chars, dt, threshold, backend="gpu")


@pytest.mark.parametrize("crossfade", [False, True])
def test_gpu_reads_a_time_just_before_a_step_as_the_cpu_does(crossfade):
    """A float64 ulp before a step (uneven's at 0.2 s, step_end's at its end, 0.7 s) is before it: the
    earlier key's side, on the layer-stack shader and on the two-clip shaders (a cross-fade)."""
    gl_context()
    ids = [2, 3]
    times = [np.nextafter(0.2, 0.0), np.nextafter(0.7, 0.0)]
    for ci, t in zip(ids, times):           # the two sides of each step differ: the test can fail
        assert np.abs(sample(ci, t)[0] - sample(ci, np.nextafter(t, 1.0))[0]).max() > 0.05
    for backend in ("cpu", "gpu"):
        crowd = Crowd(SK, CLIPS, 2, clip=np.array(ids), time=np.array(times), speed=0.0, backend=backend)
        if crossfade:
            crowd.crossfade_to([0, 1], clip=0, duration=1.0)     # at factor 0: the clips faded from
        frame = crowd.update(0.0)
        for i, (ci, t) in enumerate(zip(ids, times)):
            T, R, S = sample(ci, t)
            np.testing.assert_allclose(frame.pose.translations[i], T, atol=2e-5, err_msg=f"{backend} {i}")
            assert angle(frame.pose.rotations[i].astype(np.float64), R).max() < 2e-4, (backend, i)
            np.testing.assert_allclose(frame.world[i].astype(np.float64), world(T, R, S), atol=1e-4)


def test_a_fade_over_a_running_fade_on_the_gpu_equals_the_cpu():
    """Three base layers on (a fade started over a running one): the GPU takes the layer-stack
    shader, and its poses equal the CPU's, which continue from the pose on screen."""
    gl_context()
    frames = {}
    for backend in ("cpu", "gpu"):
        crowd = Crowd(SK, CLIPS, 3, clip=np.array([0, 1, 2]), time=np.array([0.1, 0.2, 0.3]), backend=backend)
        crowd.update(0.05)
        crowd.crossfade_to(None, clip=1, duration=0.4, frozen=True)
        crowd.update(0.2)
        before = crowd.update(0.0).world.copy()
        crowd.crossfade_to(None, clip=3, duration=0.4, frozen=False)
        assert crowd.crossfade_state() is None           # not the two-clip view
        after = crowd.update(0.0).world.copy()
        np.testing.assert_allclose(after, before, atol=1e-5)
        frames[backend] = [after] + [crowd.update(0.07).world.copy() for _ in range(4)]
    for c, g in zip(frames["cpu"], frames["gpu"]):
        np.testing.assert_allclose(g, c, atol=2e-4)
