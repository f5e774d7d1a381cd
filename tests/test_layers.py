"""The layer model: ozz BlendingJob semantics, masks, additive layers, NumPy and Numba agree."""
import numpy as np
import pytest
from hypothesis import given, strategies as st

from skelanim import Animator, Crowd, Pose, blend2
from skelanim.math import qmul, qconj, slerp, qnormalize, qangle
from skelanim.runtime import blend_layers, pose_to_world
from skelanim.runtime import masks
from skelanim.errors import DataError


def _rand_pose(rng, L, N, J):
    return Pose(rng.normal(size=(L, N, J, 3)).astype(np.float32),
                qnormalize(rng.normal(size=(L, N, J, 4))).astype(np.float32),
                rng.uniform(0.5, 2, (L, N, J, 3)).astype(np.float32))


def _rest(rng, J):
    return Pose(rng.normal(size=(J, 3)).astype(np.float32), qnormalize(rng.normal(size=(J, 4))).astype(np.float32),
                np.ones((J, 3), np.float32))


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_blend_layers_two_layers_is_blend2_and_zero_weight_is_rest(backend):
    rng = np.random.default_rng(0)
    L, N, J = 2, 6, 5
    lay = _rand_pose(rng, L, N, J)
    rest = _rest(rng, J)
    f = rng.uniform(0, 1, N)
    rows = np.tile(np.arange(N)[:, None], (1, L))
    w = np.stack([1 - f, f], 1)
    out = blend_layers(lay, rows, w, np.ones((1, J)), 0, 0, rest, backend=backend)
    ref = blend2(Pose(*(x[0] for x in lay)), Pose(*(x[1] for x in lay)), f, backend="numpy")
    np.testing.assert_allclose(out.translations, ref.translations, atol=1e-5)
    np.testing.assert_allclose(out.scales, ref.scales, atol=1e-5)
    assert qangle(out.rotations, ref.rotations).max() < 1e-3
    # total weight 0 on a joint -> the rest pose there (ozz)
    m = np.ones((2, J), np.float32)
    m[1, 2] = 0
    out = blend_layers(lay, rows, np.stack([np.zeros(N), np.ones(N)], 1), m, np.array([[0, 1]]), 0, rest,
                       backend=backend)
    np.testing.assert_allclose(out.translations[:, 2], np.broadcast_to(rest.translations[2], (N, 3)), atol=1e-6)
    np.testing.assert_allclose(out.translations[:, 3], lay.translations[1][:, 3], atol=1e-6)
    # under the threshold the rest pose takes the remainder: weight 0.05 of 0.1 -> halfway
    out = blend_layers(lay, rows, np.stack([np.zeros(N), np.full(N, 0.05)], 1), np.ones((1, J)), 0, 0, rest,
                       threshold=0.1, backend=backend)
    np.testing.assert_allclose(out.translations, 0.5 * (rest.translations + lay.translations[1]), atol=1e-5)


@given(st.integers(0, 10_000))
def test_blend_layers_numba_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    L, N, J = 3, 4, 6
    lay = _rand_pose(rng, L, N, J)
    rest = _rest(rng, J)
    rows = np.where(rng.random((N, L)) < 0.8, np.tile(np.arange(N)[:, None], (1, L)), -1)
    w = rng.uniform(0, 1.2, (N, L))
    m = rng.uniform(0, 1, (3, J)).astype(np.float32)
    mi = rng.integers(0, 3, (N, L))
    modes = rng.integers(0, 2, (N, L))
    a = blend_layers(lay, rows, w, m, mi, modes, rest, backend="auto")
    b = blend_layers(lay, rows, w, m, mi, modes, rest, backend="numpy")
    np.testing.assert_allclose(a.translations, b.translations, atol=2e-4)
    np.testing.assert_allclose(a.scales, b.scales, rtol=2e-4)
    assert qangle(a.rotations, b.rotations).max() < 2e-3


def test_masks_from_names(builtin):
    sk = builtin.skeleton
    up = masks.subtree(sk, "spine1")
    names = [n for n, v in zip(sk.names, up) if v > 0]
    assert "head" in names and "hand_r" in names and "thigh_l" not in names and "hips" not in names
    assert set(np.array(sk.names)[masks.matching(sk, "*_l") > 0]) == {n for n in sk.names if n.endswith("_l")}
    w = masks.from_weights(sk, {"spine1": 0.25, "spine2": 0.5})
    assert w[sk.index("spine2")] == 0.5 and w.sum() == pytest.approx(0.75)
    np.testing.assert_array_equal(masks.union(up, masks.invert(up)), np.ones(sk.num_joints))
    with pytest.raises(DataError):
        masks.subtree(sk, "tail")
    with pytest.raises(DataError):
        masks.matching(sk, "wing*")


def test_masked_override_layer_upper_body(builtin):
    """A punch layer masked to the spine subtree over a walk: masked joints equal the punch clip
    sampled on its own, the rest equal the walk; partial mask weights blend per joint."""
    sk = builtin.skeleton
    up = masks.subtree(sk, "spine1")
    anim = Animator(sk, builtin.clips, clip="walk")
    base_mask = anim.stack.add_mask(masks.invert(up))
    anim.stack.mask_idx[0, 0] = base_mask
    anim.add_layer("punch", mask=up)
    anim.update(0.37)
    pose = anim.evaluate().pose
    walk = builtin.clip("walk").sample([0.37])
    punch = builtin.clip("punch").sample([0.37])
    sel = up > 0
    np.testing.assert_allclose(pose.translations[0, sel], punch.translations[0, sel], atol=1e-6)
    np.testing.assert_allclose(pose.translations[0, ~sel], walk.translations[0, ~sel], atol=1e-6)
    assert qangle(pose.rotations[0, sel], punch.rotations[0, sel]).max() < 1e-3
    assert qangle(pose.rotations[0, ~sel], walk.rotations[0, ~sel]).max() < 1e-3


def test_layer_weight_schedule_and_release(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    slot = anim.add_layer("idle", weight=1.0, fade_in=0.5)
    anim.update(0.25)
    assert anim.stack.weights[0, slot] == pytest.approx(0.5)
    walk = builtin.clip("walk").sample([0.25])
    idle = builtin.clip("idle").sample([0.25])
    ref = blend2(walk, idle, 1 / 3)                     # weights 1 and 0.5 -> 0.5 / 1.5 of idle
    np.testing.assert_allclose(anim.evaluate().pose.translations, ref.translations, atol=1e-5)
    anim.remove_layer(slot, fade_out=0.5)
    anim.update(0.25)
    assert anim.stack.weights[0, slot] == pytest.approx(0.25)
    anim.update(0.3)
    assert anim.stack.clip_ids[0, slot] == -1          # released at weight 0
    np.testing.assert_allclose(anim.evaluate().pose.translations, builtin.clip("walk").sample([0.8]).translations,
                               atol=1e-6)


def test_additive_of_b_over_a_reference_gives_back_b(builtin):
    """make_additive(B, reference = A's pose at a key) applied at weight 1 in an additive layer over
    A held at that key gives back B (sampled on its own) at random times, between keys too."""
    from skelanim.runtime.additive import make_additive, reference_pose
    sk = builtin.skeleton
    A, B = builtin.clip("idle"), builtin.clip("punch")
    ref = reference_pose(clip=A, frame=13)
    add = make_additive(B, ref)
    # A held at key 13: a ONCE layer of a one-key clip made from that key
    from skelanim import Clip
    held = Clip("held", 30.0, ref.translations[None], ref.rotations[None], ref.scales[None])
    anim = Animator(sk, [held, add, B])
    anim.add_layer(add.name, mode="additive")
    rng = np.random.default_rng(1)
    t = 0.0
    for dt in rng.uniform(0.01, 0.3, 12):
        t += dt
        f = anim.update(dt)
        want = B.sample([t % B.duration])
        np.testing.assert_allclose(f.pose.translations, want.translations, atol=1e-5)
        assert qangle(f.pose.rotations, want.rotations).max() < 1e-3
        np.testing.assert_allclose(f.pose.scales, want.scales, atol=1e-5)


def test_additive_weight_and_kernel_match_the_formula(builtin):
    """Half an additive lean on a walk: t + w·Δt, r · slerp(1, Δr, w), s · (1 + w(Δs − 1)) by the
    NumPy reference (apply_additive) on the clips' own samples; weight 0 is the walk itself."""
    from skelanim.runtime.additive import make_additive, apply_additive
    from skelanim.builtin import lean_clip
    sk = builtin.skeleton
    lean = make_additive(lean_clip(sk), reference=None)
    walk = builtin.clip("walk")
    anim = Animator(sk, [walk, lean])
    slot = anim.add_layer(lean.name, mode="additive", weight=0.5)
    f = anim.update(0.43)
    want = apply_additive(walk.sample([0.43]), lean.sample([0.43]), 0.5)
    np.testing.assert_allclose(f.pose.translations, want.translations, atol=1e-5)
    assert qangle(f.pose.rotations, want.rotations).max() < 1e-3
    assert qangle(f.pose.rotations, walk.sample([0.43]).rotations).max() > 0.05    # it does lean
    anim.set_weight(slot, 0.0)
    f = anim.update(0.0)
    assert qangle(f.pose.rotations, walk.sample([0.43]).rotations).max() < 1e-3


def test_docs_playback_example_runs():
    import re
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "docs" / "playback.md").read_text()
    ns = {}
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "make_additive" in b)
    exec(compile(block, "playback.md", "exec"), ns)
    assert ns["frame"].world.shape == (1, 22, 4, 4) and ns["anim"].stack.modes[0, ns["sway"]] == 1


def test_blend_space_weights_1d_and_2d():
    from skelanim.playback import BlendSpace
    b = BlendSpace(["a", "b", "c"], [0.0, 1.0, 3.0])
    np.testing.assert_allclose(b.weights([-1, 0, 0.25, 1, 2, 5]),
                               [[1, 0, 0], [1, 0, 0], [0.75, 0.25, 0], [0, 1, 0], [0, 0.5, 0.5], [0, 0, 1]])
    sq = BlendSpace(["f", "b", "l", "r"], [[0, 1], [0, -1], [-1, 0], [1, 0]])
    w = sq.weights([[0, 1], [1, 0], [0, 0], [0.5, 0.5]])
    np.testing.assert_allclose(w[0], [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(w[1], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(w[2], [0.25] * 4)                 # the centre: all four alike
    assert w[3, 0] == pytest.approx(w[3, 3]) and w[3, 1] == pytest.approx(w[3, 2]) and w[3, 0] > w[3, 1]
    np.testing.assert_allclose(w.sum(1), 1)


def test_walk_run_blend_is_phase_synchronized(builtin):
    """The built-in walk (1 s) and run (0.67 s) at 0.5: one 0.83 s cycle, both clips at the same
    normalized time (the pose is blend2 of walk(φ·1 s) and run(φ·0.67 s) by 0.5 from the clips
    themselves), so the left thigh swings forward exactly once per cycle (no double step)."""
    from skelanim.playback import BlendSpace
    sk = builtin.skeleton
    walk, run = builtin.clip("walk"), builtin.clip("run")
    anim = Animator(sk, builtin.clips, clip="walk")
    anim.set_weight(0, 0.0)
    g = anim.add_blend_space(BlendSpace(["walk", "run"], [1.0, 2.0]), 1.5)
    cycle = 0.5 * walk.duration + 0.5 * run.duration
    dt, t = 1 / 90, 0.0
    j = sk.index("thigh_l")
    swing = []
    for k in range(int(round(3 * cycle / dt))):
        f = anim.update(dt)
        t += dt
        phi = t / cycle
        ref = blend2(walk.sample([phi * walk.duration], loop=True), run.sample([phi * run.duration], loop=True), 0.5)
        if k % 9 == 0:
            np.testing.assert_allclose(f.pose.translations, ref.translations, atol=1e-5)
            assert qangle(f.pose.rotations, ref.rotations).max() < 1e-3
        q = f.pose.rotations[0, j]
        swing.append(2 * np.arctan2(q[0], q[3]))
    assert anim.stack.blend_phase(g)[0] == pytest.approx(3.0, abs=1e-6)
    s = np.array(swing)
    peaks = int(((s[1:-1] > s[:-2]) & (s[1:-1] >= s[2:])).sum())
    assert peaks == 3
