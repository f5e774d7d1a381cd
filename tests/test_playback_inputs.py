"""Bad playback inputs are refused at the call that receives them, with a skelanim error naming the
argument (or the array and the characters), and the stack stays usable: non-finite layer times,
the per-character controls (``speed`` / ``direction`` / ``playing``) written in place or assigned
whole, layer slots and blend-space ids that do not exist (docs/playback.md)."""
import math

import numpy as np
import pytest

from skelanim import Animator, Crowd
from skelanim.errors import DataError, TimeError, SkelanimError
from skelanim.playback.blend_space import BlendSpace

NONFINITE = [math.nan, math.inf, -math.inf]


def _state(stack):
    return tuple(getattr(stack, k).copy() for k in ("clip_ids", "phases", "time_scale", "w_from", "w_to", "w_span"))


def _same(a, b):
    return all(x.shape == y.shape and np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))


@pytest.mark.parametrize("bad", NONFINITE)
@pytest.mark.parametrize("arg", ["time", "time_scale", "fade_in"])
def test_add_layer_refuses_non_finite_times_up_front(builtin, arg, bad):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    before = _state(cr)
    with pytest.raises(TimeError, match=rf"add_layer {arg} must be finite, got (nan|inf|-inf)"):
        cr.add_layer("punch", **{arg: bad})
    assert _same(_state(cr), before)            # no slot taken
    frame = cr.update(0.1)                       # and the crowd plays on
    assert np.isfinite(frame.world).all()
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    with pytest.raises(TimeError, match=rf"add_layer {arg}"):
        anim.add_layer("punch", **{arg: bad})
    anim.update(0.1)


def test_add_layer_per_character_times_and_other_checks(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    with pytest.raises(TimeError, match="add_layer time must be finite, got nan .one of 3 values"):
        cr.add_layer("punch", time=[0.0, np.nan, 0.1])
    with pytest.raises(DataError, match=r"add_layer time_scale: one value or one per character chosen \(3\)"):
        cr.add_layer("punch", time_scale=[1.0, 2.0])
    with pytest.raises(TimeError, match="add_layer fade_in must be >= 0"):
        cr.add_layer("punch", fade_in=-1)
    with pytest.raises(TimeError, match="must be a number"):
        cr.add_layer("punch", time="soon")
    before = _state(cr)
    with pytest.raises(DataError, match="unknown loop mode"):      # refused before a slot is taken, too
        cr.add_layer("punch", loop="bounce")
    assert _same(_state(cr), before)
    s = cr.add_layer("punch", time=[0.0, 0.5, 0.25], time_scale=[1.0, 2.0, 0.5], fade_in=[0.0, 0.2, 0.4])
    assert np.allclose(cr.phases[np.arange(3), s], [0.0, 0.5, 0.25])
    assert np.allclose(cr.time_scale[np.arange(3), s], [1.0, 2.0, 0.5])
    assert np.allclose(cr.weights[np.arange(3), s], [1.0, 0.0, 0.0])
    cr.update(0.1)


@pytest.mark.parametrize("bad", NONFINITE)
def test_speed_written_in_place_is_named_at_update_and_nothing_advances(builtin, bad):
    cr = Crowd(builtin.skeleton, builtin.clips, 4)
    cr.update(0.1)
    phases = cr.phases.copy()
    cr.speed[[1, 3]] = bad
    with pytest.raises(TimeError, match=r"Crowd\.speed must be finite: (nan|inf|-inf) for characters 1, 3"):
        cr.update(0.1)
    assert np.array_equal(cr.phases, phases)     # the state is as it was
    cr.speed[[1, 3]] = 2.0                       # fixed: plays on
    f = cr.update(0.1)
    assert np.isfinite(f.world).all()
    assert np.allclose(cr.phases[:, 0], phases[:, 0] + 0.1 * np.array([1, 2, 1, 2]))


def test_direction_written_in_place_is_checked(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    cr.direction[2] = np.nan
    with pytest.raises(DataError, match=r"Crowd\.direction is \+1 or -1 per character: nan for characters 2"):
        cr.update(0.1)
    cr.direction[2] = 0.5
    with pytest.raises(DataError, match="0.5 for characters 2"):
        cr.update(0.1)
    cr.direction[2] = -1                         # the documented values work, in place
    cr.direction *= -1
    cr.update(0.1)
    assert np.allclose(cr.phases[:, 0], [-0.1, -0.1, 0.1])


def test_whole_assignments_are_checked_at_once_and_broadcast(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    with pytest.raises(DataError, match=r"Crowd\.speed: one value for every character or one per character \(3\), got 2 values"):
        cr.speed = np.array([1, 1])
    with pytest.raises(TimeError, match=r"Crowd\.speed must be finite, got nan"):
        cr.speed = [1.0, np.nan, 1.0]
    with pytest.raises(DataError, match=r"Crowd\.direction: \+1 or -1 per character, got 2.0 \(characters 1\)"):
        cr.direction = [1, 2, 1]
    with pytest.raises(DataError, match=r"Crowd\.playing: one value for every character or one per character \(3\)"):
        cr.playing = [True, False]
    with pytest.raises(DataError, match=r"Crowd\.playing: True / False"):
        cr.playing = [0.5, 1, 1]
    cr.speed = 2                                 # one for all
    cr.playing = [1, 0, 1]                       # ints 0 / 1 are booleans
    cr.direction = -1
    assert cr.speed.dtype == np.float64 and cr.speed.shape == (3,) and cr.playing.dtype == bool
    mine = np.array([1.0, 1.0, 1.0])
    cr.speed = mine
    mine[0] = np.nan                              # the crowd keeps a copy
    cr.update(0.5)
    assert np.allclose(cr.phases[:, 0], [-0.5, 0.0, -0.5])


def test_animator_controls_still_validated(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    with pytest.raises(TimeError):
        anim.controller.set_speed(np.nan)
    with pytest.raises(TimeError):
        anim.controller.direction = np.nan
    anim.controller.reverse()
    anim.controller.pause()
    anim.controller.play()
    anim.update(0.1)
    assert anim.controller.time == pytest.approx(0.9)


def test_phase_written_in_place_names_the_layer(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    s = int(cr.add_layer("punch", weight=0.5)[0])
    cr.time_scale[1, s] = np.nan                 # a public (N, L) array written by hand
    with pytest.raises(DataError, match=rf"layer {s} of characters 1 has a time that is not finite .*time_scale"):
        cr.update(0.1)


@pytest.mark.parametrize("call", ["set_weight", "remove_layer"])
def test_missing_layer_slot_is_a_data_error_naming_it(builtin, call):
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    with pytest.raises(DataError, match=rf"{call}: no layer 9: the stack has 2 layer slots \(0..1\), holding layers 0"):
        getattr(cr, call)(9, *([0.5] if call == "set_weight" else []))
    with pytest.raises(DataError, match=rf"{call}: no layer -1"):
        getattr(cr, call)(-1, *([0.5] if call == "set_weight" else []))
    anim = Animator(builtin.skeleton, builtin.clips)
    s = anim.add_layer("punch")
    with pytest.raises(DataError, match=rf"{call}: no layer 9: the stack has 2 layer slots \(0..1\), holding layers 0, 1"):
        getattr(anim, call)(9, *([0.5] if call == "set_weight" else []))
    with pytest.raises(SkelanimError):
        getattr(anim, call)("top", *([0.5] if call == "set_weight" else []))
    getattr(anim, call)(s, *([0.5] if call == "set_weight" else []))


def test_set_weight_on_a_removed_layer_and_remove_base(builtin):
    anim = Animator(builtin.skeleton, builtin.clips)
    s = anim.add_layer("punch")
    anim.remove_layer(s)
    anim.remove_layer(s)                         # removing a free slot: nothing to do
    with pytest.raises(DataError, match=f"set_weight: layer {s} holds no layer"):
        anim.set_weight(s, 0.5)
    with pytest.raises(DataError, match="the base layer is replaced with crossfade_to"):
        anim.remove_layer(0)
    with pytest.raises(DataError, match="no layer 7"):
        anim.layer(7)
    with pytest.raises(TimeError, match="remove_layer fade_out must be finite"):
        anim.remove_layer(s, fade_out=np.nan)
    with pytest.raises(TimeError, match="set_weight duration must be finite"):
        anim.set_weight(0, 0.5, duration=np.inf)
    # a crowd where only some characters have the layer: those are set, the others left alone
    cr = Crowd(builtin.skeleton, builtin.clips, 3)
    sl = int(cr.add_layer("punch", which=[1], weight=1.0)[0])
    cr.set_weight(sl, 0.25)
    assert np.allclose(cr.weights[:, sl], [0.0, 0.25, 0.0])
    assert (cr.clip_ids[[0, 2], sl] == -1).all()


def test_blend_space_ids_and_phase(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    space = BlendSpace(["walk", "run"], [1.0, 3.0])
    with pytest.raises(DataError, match="set_blend_param: no blend space 0: the stack has 0"):
        anim.set_blend_param(0, 2.0)
    with pytest.raises(TimeError, match="add_blend_space phase must be finite"):
        anim.stack.add_blend_space(space, 2.0, phase=np.nan)
    with pytest.raises(DataError, match="no clip index 9|clip index 9 out of range"):
        anim.add_blend_space(BlendSpace([1, 9], [1.0, 3.0]), 2.0)
    assert anim.stack._groups == [] and (anim.stack.clip_ids[0, 1:] == -1).all()
    g = anim.add_blend_space(space, 2.0)
    with pytest.raises(DataError, match="no blend space 3: the stack has 1 .0..0."):
        anim.set_blend_param(3, 2.0)
    anim.set_blend_param(g, 2.5)
    anim.update(0.1)


def test_time_controller_speed_attribute_is_checked():
    from skelanim import TimeController
    c = TimeController(1.0)
    with pytest.raises(TimeError, match="speed must be finite, got nan"):
        c.speed = math.nan                      # was taken, and every update gave NaN times
    assert c.update(0.25) == pytest.approx(0.25)


def test_time_controller_direction_attribute_is_checked():
    from skelanim import TimeController
    c = TimeController(1.0, time=0.5)
    with pytest.raises(TimeError, match="direction must be finite, got nan"):
        c.direction = math.nan                  # was taken: rate NaN, and every later time NaN
    with pytest.raises(TimeError, match="direction must be a number"):
        c.direction = "back"
    c.direction = -2                             # by its sign, as the animator's layer controls take it
    assert c.direction == -1
    assert c.update(0.25) == pytest.approx(0.25)
    c.reverse()
    assert c.direction == 1 and c.update(0.25) == pytest.approx(0.5)


def test_fade_clip_is_minus_one_where_no_character_fades(builtin):
    c = Crowd(builtin.skeleton, builtin.clips, 3, clip=1)
    assert c.fade_clip.tolist() == [-1, -1, -1]             # 0 is the idle clip: it said 0
    c.crossfade_to([1], clip=2, duration=0.5)
    assert c.fade_clip.tolist() == [-1, 1, -1]
