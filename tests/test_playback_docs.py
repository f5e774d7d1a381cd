"""What docs/playback.md says about controlling playback from Python holds: its examples run, a
Crowd's frames share its buffers (an Animator's do not), the orient defaults differ as documented,
and a Crowd says what it is."""
import re
from pathlib import Path

import numpy as np
import pytest

from skelanim import Animator, Crowd

DOC = Path(__file__).resolve().parents[1] / "docs" / "playback.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)


@pytest.mark.parametrize("k", range(len(_blocks())))
def test_every_example_runs(k):
    exec(compile(_blocks()[k], f"playback.md block {k}", "exec"), {})


def test_the_controls_example_is_there_and_does_what_it_says():
    block = next(b for b in _blocks() if "crowd.playing[:10] = False" in b)
    ns = {}
    exec(compile(block, "playback.md", "exec"), ns)
    crowd, kept = ns["crowd"], ns["kept"]
    assert not crowd.playing[:10].any() and (crowd.direction[10:20] == -1).all()
    t = crowd.times
    assert np.allclose(t[:10], 0.0)                      # paused from the start
    assert not np.array_equal(kept[0], kept[2])           # copies: three different frames
    assert "c.pause()" in block and "anim.controller" in block


def test_crowd_frames_share_buffers_animator_frames_do_not(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 2, clip="walk")
    a, b = cr.update(0.1), cr.update(0.2)
    assert np.shares_memory(a.world, b.world) and np.shares_memory(a.pose.rotations, b.pose.rotations)
    assert a.bones is None                                # orient=False by default
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    a, b = anim.update(0.1), anim.update(0.2)
    assert not np.shares_memory(a.world, b.world) and not np.array_equal(a.world, b.world)
    assert a.bones is not None                            # orient=True by default
    doc = DOC.read_text()
    assert "`.copy()` what you keep" in doc and "orient=False" in doc and "orient=True" in doc
    assert "−1 is the last clip" in doc


def test_crowd_repr(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 3, clip="walk")
    assert repr(cr) == ("Crowd(3 characters, 22 joints, 4 clips ['idle', 'walk', 'run', 'punch'], 2 layer slots "
                        "(up to 0 user layers, 0 cross-fading), backend='cpu', root_motion='keep')")
    cr.add_layer("punch", which=[1])
    cr.crossfade_to([0, 2], "run", duration=0.5)
    r = repr(cr)
    assert "up to 1 user layer," in r and "2 cross-fading" in r and len(r) < 300
