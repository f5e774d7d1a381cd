"""Resampling to a frame rate (``resample_clip``, ``load(fps=)``, ``convert --fps``) keeps the clip's
duration and its end: keys every 1/fps and a last key at the source's end, so a loop still closes.
Checked against sampling the source clip itself: at the clip's ends, at every key, and at seeded
random times between keys (where the resampled clip is the lerp / slerp, written out here, of the
source's poses at the two neighbouring keys)."""
import numpy as np
import pytest

import skelanim
from skelanim import Asset, Clip
from test_fidelity_runtime import ref_slerp        # the textbook slerp, float64
from skelanim.cli import main
from skelanim.package.assets import save_package
from skelanim.resample import resample_clip, resample_times


def _loop_clip():
    """A closed 0.7083 s loop (17 intervals at 24 fps, like Fox's Walk): the built-in walk (a closed
    1 s loop) retimed, its first and last poses equal."""
    walk = skelanim.load().clip("walk")
    d = 17 / 24
    T, R, S = walk.sample(np.arange(18) / 17 * walk.duration, loop=False)
    return Clip("loop", 24.0, np.array(T), np.array(R), np.array(S)), d


def _same_rotation(a, b, atol):
    assert np.abs(np.abs((a.astype(np.float64) * b).sum(-1)) - 1).max() < atol


def _check(src, out, fps):
    d = src.duration
    assert out.duration == pytest.approx(d, abs=1e-9) and out.fps == fps
    t = out.frame_times()
    n = int(np.floor(d * fps + 1e-6))
    np.testing.assert_allclose(t[:n + 1], np.arange(n + 1) / fps, atol=1e-9)
    assert len(t) == n + 1 or (len(t) == n + 2 and t[-1] == pytest.approx(d, abs=1e-9))
    assert out.uniform == (len(t) == n + 1)
    # the ends (and every key) are the source's poses there
    for ti in (np.array([0.0, d]), t):
        for x, y in zip(src.sample(ti, loop=False), out.sample(ti, loop=False)):
            np.testing.assert_allclose(np.abs(y), np.abs(x), atol=2e-6)
    # the loop closes as the source's does: the same gap between the last and the first pose
    for k, (x, y) in enumerate(zip(src.sample(np.array([0.0, d]), loop=False),
                                   out.sample(np.array([0.0, d]), loop=False))):
        if k == 1:
            gx, gy = np.abs((x[0] * x[1]).sum(-1)), np.abs((y[0] * y[1]).sum(-1))
        else:
            gx, gy = x[1] - x[0], y[1] - y[0]
        np.testing.assert_allclose(gy, gx, atol=2e-6)
    # looping playback just past the end is the source's pose just past its start
    eps = 1e-4
    for x, y in zip(src.sample(np.array([d + eps]), loop=True), out.sample(np.array([d + eps]), loop=True)):
        np.testing.assert_allclose(np.abs(y), np.abs(x), atol=2e-3)
    # between keys: lerp / slerp of the source's poses at the two neighbouring keys
    rng = np.random.default_rng(7)
    tr = np.r_[rng.uniform(0, d, 40), rng.uniform(t[-2], d, 5)]
    k = np.clip(np.searchsorted(t, tr, side="right") - 1, 0, len(t) - 2)
    u = (tr - t[k]) / (t[k + 1] - t[k])
    (T0, R0, S0), (T1, R1, S1) = src.sample(t[k], loop=False), src.sample(t[k + 1], loop=False)
    T, R, S = out.sample(tr, loop=False)
    np.testing.assert_allclose(T, T0 + (T1 - T0) * u[:, None, None], atol=2e-5)
    np.testing.assert_allclose(S, S0 + (S1 - S0) * u[:, None, None], atol=2e-6)
    _same_rotation(R, ref_slerp(R0, R1, np.broadcast_to(u[:, None], R.shape[:2])[..., None]), 1e-6)


@pytest.mark.parametrize("fps", [30.0, 10.0, 7.3, 48.0])
def test_resampled_loop_keeps_its_end(fps):
    src, d = _loop_clip()
    out = resample_clip(src, fps)
    assert src.duration == pytest.approx(d)
    _check(src, out, fps)
    if fps == 48.0:                         # 0.7083 s is 34 frames at 48 fps: on the grid, uniform
        assert out.uniform and out.num_frames == 35


def test_non_uniform_source_keeps_its_end():
    src, _ = _loop_clip()
    t = np.r_[0.0, np.sort(np.random.default_rng(3).uniform(0, 0.7, 9)), 0.73]
    T, R, S = src.sample(t / 0.73 * src.duration, loop=False)
    _check(Clip("n", 24.0, np.array(T), np.array(R), np.array(S), times=t), resample_clip(
        Clip("n", 24.0, np.array(T), np.array(R), np.array(S), times=t), 30.0), 30.0)


def test_grid_only_when_asked():
    t = resample_times(17 / 24, 30.0, keep_end=False)
    np.testing.assert_allclose(t, np.arange(22) / 30)       # 0 .. 0.7 s, 1/30 apart
    np.testing.assert_allclose(resample_times(17 / 24, 30.0)[-2:], [0.7, 17 / 24])
    assert list(resample_times(0.0, 30.0)) == [0.0]


def test_convert_fps_keeps_a_loop_closed(tmp_path):
    """The user's case: ``convert --fps 30`` of a 0.708 s loop ended at 0.700 s."""
    b = skelanim.load()
    src, d = _loop_clip()
    p = tmp_path / "loop.spu"
    save_package(Asset(b.skeleton, [src], b.meshes, b.skins, source="loop"), p)
    out = tmp_path / "loop30.spu"
    assert main(["convert", str(p), "--fps", "30", "--units", "file", "--up", "file", "-o", str(out)]) == 0
    c = skelanim.load(out).clip("loop")
    _check(skelanim.load(p).clip("loop"), c, 30.0)
    assert c.num_frames == 23 and c.frame_times()[-1] == pytest.approx(d)
    from skelanim.info import clip_info
    assert clip_info(c)["key_times"] == "fps_then_end" and clip_info(c)["fps"] == 30.0


def test_info_says_resampled_with_a_last_key_at_the_end(tmp_path, capsys):
    """``info`` (dense and compressed, the latter read from its header) names the rate and the end key."""
    import json
    b = skelanim.load()
    src, _ = _loop_clip()
    p = tmp_path / "loop.spu"
    save_package(Asset(b.skeleton, [src], [], [], source="loop"), p)
    for extra in ([], ["--max-error", "0.01"]):
        out = tmp_path / f"loop30{len(extra)}.spu"
        assert main(["convert", str(p), "--fps", "30", *extra, "-o", str(out)]) == 0
        capsys.readouterr()
        assert main(["info", str(out), "--json"]) == 0
        c = json.loads(capsys.readouterr().out)["clips"][0]
        assert c["key_times"] == "fps_then_end" and c["frames"] == 23 and c["duration"] == pytest.approx(17 / 24)
        assert ("compressed" in c) == bool(extra)
        assert main(["info", str(out)]) == 0
        assert "30 fps, 23 keys, the last at the clip's end" in capsys.readouterr().out
