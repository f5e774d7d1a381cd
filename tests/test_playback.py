import numpy as np
import pytest

from skelanim import Animator, Crowd, TimeController, LoopMode
from skelanim.errors import TimeError
from skelanim.math import qangle


def test_time_controller_wraps_forward_and_backward():
    c = TimeController(2.0)
    assert c.update(0.5) == pytest.approx(0.5)
    assert c.update(2.0) == pytest.approx(0.5)
    c.reverse()
    assert c.update(1.0) == pytest.approx(1.5)   # 0.5 - 1.0 wraps to 1.5


def test_pause_keeps_speed_and_time():
    c = TimeController(2.0, speed=2.0)
    c.update(0.25)
    c.pause()
    assert c.update(10) == pytest.approx(0.5) and c.speed == 2.0
    c.play()
    assert c.update(0.25) == pytest.approx(1.0)


def test_faster_slower():
    c = TimeController(10.0)
    c.faster()
    c.update(1.0)
    assert c.time == pytest.approx(1.5)
    c.slower(); c.slower()
    c.update(1.5)
    assert c.time == pytest.approx(1.5 + 1.0)


def test_ping_pong_and_once():
    c = TimeController(1.0, loop="ping_pong")
    assert c.update(1.25) == pytest.approx(0.75)
    assert c.update(1.0) == pytest.approx(0.25)
    o = TimeController(1.0, loop=LoopMode.ONCE)
    assert o.update(5) == pytest.approx(1.0) and o.finished
    o.reverse()
    assert o.update(0.25) == pytest.approx(0.75)   # reversing acts at once after the end


def test_rejects_nan_and_stays_usable():
    c = TimeController(1.0)
    c.update(0.2)
    for bad in (float("nan"), float("inf"), "x"):
        with pytest.raises(TimeError):
            c.update(bad)
    assert c.update(0.1) == pytest.approx(0.3)
    with pytest.raises(TimeError):
        c.set_speed(float("nan"))


def test_frozen_transition_keeps_a_fixed_while_b_advances(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    anim.update(0.3)
    t_a = anim.controller.time
    pose_a = builtin.clip("walk").sample([t_a])
    anim.crossfade_to("run", duration=0.5, frozen=True)
    f1 = anim.update(0.1)
    assert anim.fade is not None and anim.fade.from_controller.time == pytest.approx(t_a)
    assert anim.controller.time == pytest.approx(0.1)
    assert anim.fade.factor == pytest.approx(0.2)
    anim.update(0.1)
    assert anim.fade.from_controller.time == pytest.approx(t_a)       # A frozen
    # the blended pose is blend(frozen A, B at its time)
    from skelanim import blend2
    ref = blend2(pose_a, builtin.clip("run").sample([0.2]), 0.4)
    np.testing.assert_allclose(anim.evaluate().pose.translations, ref.translations, atol=1e-5)
    anim.update(0.4)
    assert anim.fade is None and anim.clip_name == "run"


def test_normal_crossfade_keeps_a_playing(builtin):
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    anim.update(0.3)
    anim.crossfade_to(duration=1.0, frozen=False)
    assert anim.clip_name == "run"
    anim.update(0.2)
    assert anim.fade.from_controller.time == pytest.approx(0.5)


def test_crowd_equals_single_updates(builtin):
    n = 7
    rng = np.random.default_rng(5)
    clips = rng.integers(0, 4, n)
    speeds = rng.uniform(0.5, 2, n)
    crowd = Crowd(builtin.skeleton, builtin.clips, n, clip=clips, speed=speeds)
    singles = []
    for i in range(n):
        a = Animator(builtin.skeleton, builtin.clips, clip=int(clips[i]))
        a.controller.set_speed(speeds[i])
        singles.append(a)
    steps = [0.1, 0.05, 0.2, 0.13, 0.3, 0.07, 0.4]
    for k, dt in enumerate(steps):
        if k == 2:
            crowd.crossfade_to([1, 3, 4], duration=0.5, frozen=True)
            for i in (1, 3, 4):
                singles[i].crossfade_to(duration=0.5, frozen=True)
        if k == 3:
            crowd.crossfade_to([0], clip=2, duration=0.4, frozen=False)
            singles[0].crossfade_to(2, duration=0.4, frozen=False)
        fc = crowd.update(dt)
        for i, a in enumerate(singles):
            fs = a.update(dt)
            np.testing.assert_allclose(fc.world[i], fs.world[0], atol=1e-5, err_msg=f"step {k} char {i}")
            np.testing.assert_allclose(fc.skinning[i], fs.skinning[0], atol=1e-5)
    assert crowd.clip.tolist() == [a.clip_index for a in singles]


def test_crowd_rejects_nan(builtin):
    crowd = Crowd(builtin.skeleton, builtin.clips, 3)
    with pytest.raises(TimeError):
        crowd.update(float("nan"))
    assert np.isfinite(crowd.update(0.1).world).all()
