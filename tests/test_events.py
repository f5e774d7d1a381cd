"""Events fire exactly once per crossing; user curves blend with the layers; TRAK chunks round-trip."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from skelanim import Animator
from skelanim.tracks import ClipTracks, crossings
from skelanim.errors import DataError, FormatError


def _ref_count(te, old, new, d, mode):
    """Reference: enumerate the crossing phases one by one; playback starting at the clip's start
    (forward from phase 0) fires an event at 0."""
    lo, hi = min(old, new), max(old, new)
    fwd = new >= old
    inside = (lambda p: lo < p <= hi) if fwd else (lambda p: lo <= p < hi)
    at_start = int(old == 0 and new > old and te == 0)
    if mode == 1:                                   # once: the phase is clamped to [0, d]
        return int(inside(te)) + at_start
    period = d if mode == 0 else 2 * d
    firsts = [te] if mode == 0 else ([te, 2 * d - te] if 0 < te < d else [te])
    n = 0
    for f in firsts:
        k0 = math.floor((lo - f) / period) - 1
        k1 = math.ceil((hi - f) / period) + 1
        n += sum(inside(f + k * period) for k in range(k0, k1 + 1))
    return n + at_start


@settings(max_examples=300)
@given(st.integers(0, 64), st.integers(-448, 448), st.integers(-448, 448), st.sampled_from([0, 1, 2]),
       st.sampled_from([0.5, 1.0, 1.25]))
def test_crossings_match_enumeration(frac, old, new, mode, d):
    """On a dyadic grid (exact in binary, so landing exactly on an event is tested too)."""
    te, old, new = frac / 64 * d, old / 64, new / 64
    if mode == 1:
        old, new = min(max(old, 0), d), min(max(new, 0), d)
    got = crossings([te], [old], [new], d, mode)[0, 0]
    assert got == _ref_count(te, old, new, d, mode)


def test_footstep_fires_once_per_crossing_with_large_dt_wraps_and_reverse(builtin):
    tr = {"walk": ClipTracks("walk", [(0.4, "step_l"), (0.9, "step_r")])}
    small, big = Animator(builtin.skeleton, builtin.clips, clip="walk"), Animator(builtin.skeleton, builtin.clips, clip="walk")
    for a in (small, big):
        a.set_tracks(tr)
    n_small = {}
    for _ in range(10):
        small.update(0.3)
        for c, e, k in small.events:
            n_small[e] = n_small.get(e, 0) + k
    big.update(3.0)
    assert n_small == {"step_l": 3, "step_r": 3}
    assert sorted(big.events) == [("walk", "step_l", 3), ("walk", "step_r", 3)]
    big.controller.reverse()
    big.update(2.55)                                  # 3.0 -> 0.45 backwards: 2.4, 1.4 and 2.9, 1.9, 0.9
    assert sorted(big.events) == [("walk", "step_l", 2), ("walk", "step_r", 3)]
    exact = Animator(builtin.skeleton, builtin.clips, clip="walk")
    exact.set_tracks(tr)
    exact.update(0.4)
    assert exact.events == [("walk", "step_l", 1)]    # landing on it fires it ...
    exact.update(0.0)
    exact.update(0.1)
    assert exact.events == []                         # ... once


def test_user_curve_blends_with_the_cross_fade(builtin):
    tr = {"walk": ClipTracks("walk", curves={"speed": ([0, 1], [1.0, 2.0])}),
          "run": ClipTracks("run", curves={"speed": ([0, 0.5], [4.0, 5.0])})}
    a = Animator(builtin.skeleton, builtin.clips, clip="walk")
    a.set_tracks(tr)
    a.update(0.5)
    assert a.curve("speed") == pytest.approx(1.5)
    a.crossfade_to("run", duration=1.0, frozen=False)
    a.update(0.25)                                    # walk at 0.75 (1.75), run at 0.25 (4.5), factor 0.25
    assert a.curve("speed") == pytest.approx(0.75 * 1.75 + 0.25 * 4.5, abs=1e-6)
    assert np.isnan(a.stack.curve("nothing")[0])


def test_tracks_round_trip_through_the_package(tmp_path, builtin):
    from skelanim.package.assets import save_package, load_package
    from skelanim.asset import Asset
    tr = ClipTracks("walk", [(0.4, "step_l"), (0.9, "step_r")], {"bounce": ([0, 0.5, 1], [0, 1, 0])})
    tr.add_event(0.1, "breath")
    a = Asset(builtin.skeleton, builtin.clips, builtin.meshes, builtin.skins, "builtin", dict(builtin.meta),
              tracks={"walk": tr})
    p = tmp_path / "t.spu"
    save_package(a, p)
    b = load_package(p)
    got = b.tracks["walk"]
    assert got.events == [(0.1, "breath"), (0.4, "step_l"), (0.9, "step_r")]
    np.testing.assert_allclose(got.value("bounce", [0.25, 0.75, 2.0]), [0.5, 0.5, 0.0])
    with pytest.raises(DataError):
        tr.add_event(float("nan"), "x")
    with pytest.raises(DataError):
        tr.set_curve("bad", [0, 1], [1.0])
    # a corrupt chunk names the problem
    from skelanim.package import arrays
    bad = arrays.encode("clip_tracks", {"event_times": np.zeros(2), "curve_counts": np.zeros(0, np.int64),
                                        "curve_times": np.zeros(0), "curve_values": np.zeros(0, np.float32)},
                        {"events": ["one"], "curves": []})
    with pytest.raises(FormatError, match="counts"):
        ClipTracks.from_payload("walk", bad)


def test_an_event_at_the_start_fires_when_playback_starts_there(builtin):
    """An event at 0 never fired on a once clip played from 0, and on a repeating clip only at its
    first wrap; an event at a once clip's end fires on arriving there, not again when it plays back."""
    from skelanim.playback.time_controller import LoopMode
    d = builtin.clip("walk").duration
    tr = {"walk": ClipTracks("walk", [(0.0, "start"), (d, "end")])}
    once = Animator(builtin.skeleton, builtin.clips, clip="walk", loop=LoopMode.ONCE)
    once.set_tracks(tr)
    once.update(0.1)
    assert once.events == [("walk", "start", 1)]
    once.update(d)                                    # to the end, held
    assert once.events == [("walk", "end", 1)]
    once.controller.reverse()
    once.update(0.1)                                  # back from the end: not again
    assert once.events == []
    rep = Animator(builtin.skeleton, builtin.clips, clip="walk")
    rep.set_tracks(tr)
    rep.update(0.1)
    assert rep.events == [("walk", "start", 1)]


@pytest.mark.parametrize("loop", ["once", "repeat", "pingpong"])
def test_an_event_at_0_fires_once_when_playback_arrives_there_and_leaves(builtin, loop):
    """Playback that came back to 0 (in reverse, or forward at a repeating clip's seam) fired the
    event at 0 on arriving, and again when it left 0 forward: the start rule (playback from the
    clip's start includes it) took the arrival for a start. Now one firing per arrival; a seek (or
    a new layer) at 0 starts playback there again, and fires it."""
    from skelanim import Crowd
    tr = {"walk": ClipTracks("walk", [(0.0, "start"), (0.5, "half")])}
    cr = Crowd(builtin.skeleton, builtin.clips, 1, clip="walk", loop=loop)
    cr.set_tracks(tr)
    got = []
    for speed, dt in [(1, .25), (-1, .25), (-1, .125), (1, .125), (1, .25), (-1, .25), (1, .0625)]:
        cr.speed[0] = speed
        cr.update(dt)
        got.append([(r[3], r[4]) for r in cr.fired if r[3] == "start"])
    arrive = [[("start", 1)]] if loop != "once" else [[]]
    # first update starts at 0; back to 0; held at (or wrapped past) 0; forward from 0: once each
    assert got[:2] == [[("start", 1)], [("start", 1)]]
    assert got[2] == [] and got[4] == [] and got[6] == []
    assert got[3] == (arrive[0] if loop != "once" else [])      # repeat / ping-pong cross 0 coming back
    assert got[5] == ([("start", 1)] if loop != "once" else [])   # back to 0 again (once: stopped at 0.125)
    a = Animator(builtin.skeleton, builtin.clips, clip="walk", loop=loop)
    a.set_tracks(tr)
    a.update(0.25)
    a.controller.reverse()
    a.update(0.25)                                   # arrives at 0: fires
    assert ("walk", "start", 1) in a.events
    a.controller.reverse()
    a.layer(0).seek(0.0)
    a.update(0.125)                                  # after a seek to 0: playback starts there again
    assert ("walk", "start", 1) in a.events


def test_a_time_step_beyond_any_clock_is_refused(builtin):
    """``update(1e300)`` with root motion applied gave a root at infinity and NaN world matrices,
    with only NumPy's overflow warnings; steps past 1e12 s are now a TimeError (1e9 s still plays)."""
    import numpy as np
    import skelanim
    from skelanim.errors import TimeError
    cr = skelanim.Crowd(builtin.skeleton, builtin.clips, 2, clip="walk", root_motion="apply")
    with pytest.raises(TimeError, match="beyond 1e\\+12 s"):
        cr.update(1e300)
    cr.update(1e9)
    assert np.isfinite(cr.evaluate().world).all()


def test_an_update_that_moves_a_clip_beyond_any_clock_is_refused_before_it_changes_anything(builtin):
    """speed 1e9 × dt 1e11 reported an event crossed -9,223,372,036,854,775,808 times; speed 1e300
    stored an inf phase, after which every update failed ('NaN or inf in phases, written there in
    place'). The clip time one update moves (|dt · speed · time_scale|) is checked first: a
    TimeError, and the character plays on once the speed is sane again."""
    import numpy as np
    import skelanim
    from skelanim.errors import TimeError
    a = Animator(builtin.skeleton, builtin.clips, clip="walk")
    a.set_tracks({"walk": ClipTracks("walk", [(0.5, "step")])})
    for speed, dt in ((1e9, 1e11), (1e300, 1e11), (1e290, 1.0)):
        a.controller.speed = speed
        with pytest.raises(TimeError, match="one update moves a clip"):
            a.update(dt)
        assert a.events == [] or all(e[2] > 0 for e in a.events)
    a.controller.speed = 1.0
    a.update(0.6)
    assert a.events == [("walk", "step", 1)]
    cr = skelanim.Crowd(builtin.skeleton, builtin.clips, 3, clip="walk")
    before = cr.phases.copy()
    cr.speed[:] = 1e300
    with pytest.raises(TimeError):
        cr.update(1e11)
    np.testing.assert_array_equal(cr.phases, before)
    cr.speed[:] = 1.0
    cr.update(0.1)
