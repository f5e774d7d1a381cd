"""Events and curves given to a stack are checked where the clips are known: a clip name that is
no clip of the stack (its events would never fire) is refused with the closest names, an event
past its clip's end too; a ClipTracks that knows its clip's duration refuses it at add_event, and
an event time that is not a number is a DataError naming it."""
import numpy as np
import pytest

from skelanim import Animator, Crowd
from skelanim.errors import DataError
from skelanim.tracks import ClipTracks


def test_set_tracks_refuses_a_mistyped_clip_name(builtin):
    cr = Crowd(builtin.skeleton, builtin.clips, 2, clip="walk")
    good = {"walk": ClipTracks("walk", [(0.5, "step")])}
    cr.set_tracks(good)
    with pytest.raises(DataError, match=r"set_tracks: no clip named 'wlak'; did you mean 'walk'\? \(have: 0:idle"):
        cr.set_tracks({"wlak": ClipTracks("wlak", [(0.5, "step")])})
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    with pytest.raises(DataError, match="no clip named 'jump'"):
        anim.set_tracks({"walk": good["walk"], "jump": ClipTracks("jump")})
    with pytest.raises(DataError, match="maps to a list, not a ClipTracks"):
        anim.set_tracks({"walk": [(0.5, "step")]})
    assert anim.stack._tracks == {}             # nothing was taken
    cr.update(0.6)                               # the good tracks set before are kept
    assert [e[3] for e in cr.fired] == ["step", "step"]
    # a name that differs only in case, or an index, selects the clip (as Crowd(clip=...) does)
    anim.set_tracks({"WALK": good["walk"]})
    anim.update(0.6)
    assert anim.events == [("walk", "step", 1)]


def test_events_past_the_clip_end(builtin):
    walk = next(c for c in builtin.clips if c.name == "walk")          # 1 s
    anim = Animator(builtin.skeleton, builtin.clips, clip="walk")
    with pytest.raises(DataError, match=r"clip 'walk': event 'late' at 5 s is past the clip's end \(1 s\)"):
        anim.set_tracks({"walk": ClipTracks("walk", [(0.5, "step"), (5.0, "late")])})
    anim.set_tracks({"walk": ClipTracks("walk", [(0.0, "start"), (1.0, "end")])})     # the ends are in
    # a ClipTracks of a Clip (or given a duration) refuses it at once
    tr = ClipTracks(walk)
    assert tr.clip == "walk" and tr.duration == pytest.approx(1.0)
    with pytest.raises(DataError, match=r"event 'x' at 5 s is past the clip's end \(1 s\)"):
        tr.add_event(5.0, "x")
    with pytest.raises(DataError, match="past the clip's end"):
        ClipTracks("walk", [(1.5, "x")], duration=1.0)
    tr.add_event(1.0, "end")
    assert tr.events == [(1.0, "end")]


@pytest.mark.parametrize("bad", ["a", None, [1, 2], "0.5"])
def test_event_time_not_a_number_is_a_data_error(bad):
    with pytest.raises(DataError, match=r"clip 'walk': event 'x': time .* is not a number"):
        ClipTracks("walk").add_event(bad, "x")
    with pytest.raises(DataError, match="is not a number"):
        ClipTracks("walk", [(bad, "x")])
    assert ClipTracks("walk", [(np.float32(0.25), "x")]).events == [(0.25, "x")]
