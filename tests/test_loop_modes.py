"""Loop modes are spelled the same everywhere: the CLI's and bake's ``pingpong``, ``ping_pong``,
``ping-pong`` in any case, LoopMode members and their ints, in Crowd, Animator, add_layer, the
loop setters and TimeController."""
import numpy as np
import pytest

from skelanim import Animator, Crowd, LoopMode, TimeController
from skelanim.bake import loop_mode
from skelanim.errors import DataError


@pytest.mark.parametrize("spelling,mode", [
    ("pingpong", LoopMode.PING_PONG), ("ping_pong", LoopMode.PING_PONG), ("ping-pong", LoopMode.PING_PONG),
    ("PingPong", LoopMode.PING_PONG), ("PING_PONG", LoopMode.PING_PONG), ("Ping Pong", LoopMode.PING_PONG),
    ("repeat", LoopMode.REPEAT), ("Once", LoopMode.ONCE), (2, LoopMode.PING_PONG), (1, LoopMode.ONCE),
    (np.int64(0), LoopMode.REPEAT), (LoopMode.ONCE, LoopMode.ONCE), ("1", LoopMode.ONCE)])
def test_every_spelling(builtin, spelling, mode):
    assert LoopMode.parse(spelling) is mode
    assert Crowd(builtin.skeleton, builtin.clips, 2, loop=spelling).loop is mode
    anim = Animator(builtin.skeleton, builtin.clips, loop=spelling)
    assert anim.loop is mode and anim.controller.loop is mode
    assert TimeController(1.0, loop=spelling).loop is mode
    s = anim.add_layer("punch", loop=spelling)
    assert anim.layer(s).loop is mode


def test_the_cli_spellings_agree_with_python():
    for name in ("once", "repeat", "pingpong"):          # the CLI's --loop choices
        assert LoopMode.parse(name) is loop_mode(name)


@pytest.mark.parametrize("bad", ["bounce", 3, -1, True, 1.0, None])
def test_unknown_modes_are_refused_with_the_spellings(builtin, bad):
    with pytest.raises(DataError, match=r"unknown loop mode .*\(repeat, once, pingpong \(also ping_pong, ping-pong\), "
                                        r"or a LoopMode / its int 0, 1, 2\)"):
        Crowd(builtin.skeleton, builtin.clips, 2, loop=bad)


def test_pingpong_plays_back_and_forth(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 1, clip="walk", loop="pingpong")
    cr.update(1.25)
    assert cr.times[0] == pytest.approx(0.75)
