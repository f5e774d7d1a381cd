import numpy as np
import pytest

from skelanim import Animator, Crowd, TimeController, LoopMode, blend2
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


class _RefCharacter:
    """Independent scalar model of one character (three.js r187 semantics, the design's frozen
    transition): per clip a phase advanced by dt * speed * direction while playing (ONCE clamps),
    a fade clock advanced by dt while playing (unclamped), factor = clip(clock / duration, 0, 1);
    the pose is blend2(A at its time, B at its time, factor) sampled from the clips themselves."""

    def __init__(self, clips, clip, speed):
        self.clips, self.clip, self.phase, self.speed, self.dir, self.playing = clips, clip, 0.0, speed, 1.0, True
        self.fade = None      # [from_clip, from_phase, clock, duration, frozen]

    def crossfade(self, clip, duration, frozen):
        if duration <= 0:
            self.fade = None
        else:
            self.fade = [self.clip, self.phase, 0.0, duration, frozen]
        self.clip, self.phase = clip, 0.0

    def update(self, dt):
        rate = self.speed * self.dir if self.playing else 0.0
        self.phase += dt * rate
        if self.fade is not None:
            if not self.fade[4]:
                self.fade[1] += dt * rate
            if self.playing:
                self.fade[2] += dt
            if self.fade[2] / self.fade[3] >= 1:
                self.fade = None

    def pose(self):
        c = self.clips[self.clip]
        b = c.sample([self.phase % c.duration])
        if self.fade is None:
            return b
        a_clip = self.clips[self.fade[0]]
        a = a_clip.sample([self.fade[1] % a_clip.duration])
        return blend2(a, b, np.clip(self.fade[2] / self.fade[3], 0, 1), backend="numpy")


def test_crowd_equals_single_updates(builtin):
    """Crowd, Animator and an independent scalar model agree step by step, through frozen and
    ordinary fades with pause, reverse, speed changes and negative dt in the middle of fades."""
    from skelanim import pose_to_world
    n = 7
    rng = np.random.default_rng(5)
    clips = rng.integers(0, 4, n)
    speeds = rng.uniform(0.5, 2, n)
    crowd = Crowd(builtin.skeleton, builtin.clips, n, clip=clips, speed=speeds)
    singles, refs = [], []
    for i in range(n):
        a = Animator(builtin.skeleton, builtin.clips, clip=int(clips[i]))
        a.controller.set_speed(speeds[i])
        singles.append(a)
        refs.append(_RefCharacter(builtin.clips, int(clips[i]), speeds[i]))
    steps = [0.1, 0.05, 0.2, 0.13, -0.08, 0.07, 0.4, 0.1, -0.3, 0.2, 0.25, 0.3]
    for k, dt in enumerate(steps):
        if k == 2:
            crowd.crossfade_to([1, 3, 4], duration=0.5, frozen=True)
            for i in (1, 3, 4):
                singles[i].crossfade_to(duration=0.5, frozen=True)
                refs[i].crossfade((refs[i].clip + 1) % 4, 0.5, True)
        if k == 3:
            crowd.crossfade_to([0, 5], clip=2, duration=0.4, frozen=False)
            for i in (0, 5):
                singles[i].crossfade_to(2, duration=0.4, frozen=False)
                refs[i].crossfade(2, 0.4, False)
        if k == 4:                                   # mid-fade: pause 1 and 0, reverse 3 and 5
            crowd.playing[[0, 1]] = False
            crowd.direction[[3, 5]] *= -1
            for i in (0, 1):
                singles[i].controller.pause()
                refs[i].playing = False
            for i in (3, 5):
                singles[i].controller.reverse()
                refs[i].dir *= -1
        if k == 6:                                   # resume, speed changes mid-fade
            crowd.playing[[0, 1]] = True
            crowd.speed[[4, 5]] *= 1.5
            for i in (0, 1):
                singles[i].controller.play()
                refs[i].playing = True
            for i in (4, 5):
                singles[i].controller.faster(1.5)
                refs[i].speed *= 1.5
        if k == 7:
            crowd.crossfade_to([2, 6], duration=1.0, frozen=False)
            for i in (2, 6):
                singles[i].crossfade_to(duration=1.0, frozen=False)
                refs[i].crossfade((refs[i].clip + 1) % 4, 1.0, False)
        fc = crowd.update(dt)
        for i, (a, ref) in enumerate(zip(singles, refs)):
            fs = a.update(dt)
            ref.update(dt)
            want = pose_to_world(builtin.skeleton, ref.pose())
            np.testing.assert_allclose(fc.world[i], want[0], atol=1e-4, err_msg=f"step {k} char {i} (reference)")
            np.testing.assert_allclose(fc.world[i], fs.world[0], atol=1e-5, err_msg=f"step {k} char {i}")
            np.testing.assert_allclose(fc.skinning[i], fs.skinning[0], atol=1e-5)
            assert (a.fade is not None) == (ref.fade is not None) == bool(crowd.fading[i]), (k, i)
    assert crowd.clip.tolist() == [a.clip_index for a in singles] == [r.clip for r in refs]


def test_time_controller_negative_speed_finishes_once():
    """Defect: speed -1 on a ONCE clip at 0 is at its end (three.js LoopOnce clamps and finishes)."""
    c = TimeController(1.0, loop="once")
    c.set_speed(-1)
    assert c.update(0.25) == 0.0 and c.finished
    r = TimeController(1.0, loop="once")
    r.reverse()
    assert r.update(0.25) == 0.0 and r.finished
    f = TimeController(1.0, loop="once")
    assert f.update(0.25) == pytest.approx(0.25) and not f.finished


def test_animator_pause_and_reverse_act_on_the_clip_faded_from(builtin):
    """Defect: during an ordinary cross-fade, pause() / reverse() on the controller left A running
    forward (0.95 / 0.75); the character's controls act on both clips (0.45 / 0.15, as three.js)."""
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    anim.update(0.25)
    anim.crossfade_to("idle", duration=2.0, frozen=False)
    anim.update(0.2)
    assert anim.fade.from_controller.time == pytest.approx(0.45)
    anim.controller.pause()
    anim.update(0.5)
    assert anim.fade.from_controller.time == pytest.approx(0.45)
    assert anim.fade.factor == pytest.approx(0.1)          # the fade clock stops while paused
    anim.controller.play()
    anim.controller.reverse()
    anim.update(0.3)
    assert anim.fade.from_controller.time == pytest.approx(0.15)
    assert anim.controller.time == pytest.approx(1.9)      # idle (2 s) reversed from 0.2: 0.2 - 0.3 wraps


def test_negative_dt_mid_fade_rewinds_the_fade_clock(builtin):
    """Defect: Animator clamped its fade clock at 0 (0.5 after update(-1); update(0.5)); the clock
    is unclamped like three.js's mixer time, so the fade is back at its start (0), as in Crowd."""
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    crowd = Crowd(builtin.skeleton, builtin.clips, 1, clip=1)
    anim.crossfade_to("run", duration=1.0, frozen=True)
    crowd.crossfade_to([0], clip=2, duration=1.0, frozen=True)
    for dt in (-1.0, 0.5):
        anim.update(dt)
        crowd.update(dt)
    assert anim.fade.factor == pytest.approx(0.0) and crowd.blend_factor[0] == pytest.approx(0.0)
    anim.update(1.0)
    crowd.update(1.0)
    assert anim.fade.factor == pytest.approx(0.5) and crowd.blend_factor[0] == pytest.approx(0.5)


def test_crowd_rejects_nan(builtin):
    crowd = Crowd(builtin.skeleton, builtin.clips, 3)
    with pytest.raises(TimeError):
        crowd.update(float("nan"))
    assert np.isfinite(crowd.update(0.1).world).all()


@pytest.mark.parametrize("frozen", [True, False])
def test_a_fade_over_a_running_fade_goes_on_from_the_pose_on_screen(builtin, frozen):
    """Interrupting walk -> run halfway with a fade to punch: update(0) right after the new fade
    gives the pose of update(0) right before it (the running fade used to jump to its target: a
    0.17-0.24 m pop in one frame); the weights keep summing to 1, and once the new fade is done
    only punch is on."""
    a = Animator(builtin.skeleton, builtin.clips, clip="walk")
    a.update(0.3)
    a.crossfade_to("run", duration=0.5, frozen=frozen)
    a.update(0.25)
    before = a.update(0.0).world[0].copy()
    a.crossfade_to("punch", duration=0.5, frozen=frozen)
    after = a.update(0.0).world[0]
    assert np.abs(after - before).max() < 1e-5
    w = a.stack.weights[0]
    assert w.sum() == pytest.approx(1.0) and (w > 0).sum() == 2         # walk, run on; punch at 0
    for _ in range(11):                                                # 0.55 s: done
        a.update(0.05)
        assert a.stack.weights[0].sum() == pytest.approx(1.0)
    assert a.clip_name == "punch" and a.fade is None
    assert ((a.stack.clip_ids[0] >= 0) & (a.stack.role[0] != 0)).sum() == 1
