"""Layer weights are in [0, 1] (Animator / LayerStack docstrings): every way of giving a layer a
weight (Animator.add_layer / set_weight / add_blend_space, Crowd.add_layer / set_weight /
add_blend_space) refuses a value outside it, NaN and inf with a DataError naming the value, and
leaves the stack as it was (no slot taken, no group added, the old weight kept)."""
import math

import numpy as np
import pytest

from skelanim import Animator, Crowd
from skelanim.errors import DataError, SkelanimError
from skelanim.playback.blend_space import BlendSpace

BAD = [2.0, 1.0000001, -0.5, -1e-9, math.nan, math.inf, -math.inf]


def _state(stack):
    return (stack.clip_ids.copy(), stack.w_from.copy(), stack.w_to.copy(), len(stack._groups))


def _same(a, b):
    return all(np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) else x == y for x, y in zip(a, b))


@pytest.mark.parametrize("w", BAD)
def test_animator_refuses_weights_outside_0_1(builtin, w):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    slot = anim.add_layer("idle", weight=0.5)
    before = _state(anim.stack)
    with pytest.raises(DataError, match=r"layer weight .*(2\.0|1\.0000001|-0\.5|-1e-09|nan|inf).* \[0, 1\]") as e:
        anim.add_layer("punch", weight=w)
    assert isinstance(e.value, SkelanimError)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        anim.add_layer("punch", weight=w, fade_in=0.3)          # the fade's target is checked too
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        anim.set_weight(slot, w)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        anim.set_weight(slot, w, duration=0.5)
    space = BlendSpace(["walk", "run"], [1.0, 3.0])
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        anim.add_blend_space(space, 2.0, weight=w)
    assert _same(_state(anim.stack), before)
    assert anim.stack.weights[0, slot] == pytest.approx(0.5)


def test_the_message_names_the_value(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    with pytest.raises(DataError) as e:
        anim.add_layer("idle", weight=2)
    assert "2.0" in str(e.value) and "[0, 1]" in str(e.value)
    with pytest.raises(DataError, match="'heavy' is not a number"):
        anim.add_layer("idle", weight="heavy")


def test_weights_0_and_1_and_between_are_accepted(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    for w in (0.0, 1.0, 0.25, np.float32(1.0)):
        s = anim.add_layer("idle", weight=w)
        anim.set_weight(s, w, duration=0.1)
        anim.remove_layer(s)
    anim.update(0.1)
    assert np.isfinite(anim.evaluate().pose.translations).all()


@pytest.mark.parametrize("w", [2.0, math.nan, -0.1])
def test_crowd_refuses_weights_outside_0_1(builtin, w):
    crowd = Crowd(builtin.skeleton, builtin.clips, 4, clip="walk")
    slots = crowd.add_layer("idle", weight=0.5)
    before = _state(crowd)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        crowd.add_layer("punch", weight=w)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        crowd.add_layer("punch", weight=np.array([0.2, 0.3, w, 0.4]))     # one bad value of four
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        crowd.set_weight(slots, w, which=[1, 2])
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        crowd.set_weight(slots[0], np.array([0.1, w]), which=[0, 3], duration=0.2)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        crowd.add_blend_space(BlendSpace(["walk", "run"], [1.0, 3.0]), 2.0, weight=w)
    assert _same(_state(crowd), before)
    np.testing.assert_allclose(crowd.weights[:, slots[0]], 0.5)


@pytest.mark.parametrize("w", [2.0, math.nan, -0.25])
def test_ik_job_weights_are_in_0_1_too(builtin, w):
    """An IK job's weight blends its correction in (slerp(1, c, weight)): outside [0, 1] it would
    extrapolate the rotation, NaN would reach every pose."""
    crowd = Crowd(builtin.skeleton, builtin.clips, 3, clip="walk")
    with pytest.raises(DataError, match=r"IK weight .* \[0, 1\]"):
        crowd.ik.add_two_bone("thigh_l", "shin_l", "foot_l", weight=w)
    with pytest.raises(DataError, match=r"IK weight .* \[0, 1\]"):
        crowd.ik.add_aim(["spine2", "neck", "head"], weight=np.array([0.5, w, 1.0]))
    assert crowd.ik.jobs == []
    job = crowd.ik.add_two_bone("thigh_l", "shin_l", "foot_l", weight=0.5)
    with pytest.raises(DataError, match=r"IK weight .* \[0, 1\]"):
        crowd.ik.set(job, weight=w)
    np.testing.assert_array_equal(crowd.ik.jobs[job]["weight"], 0.5)
