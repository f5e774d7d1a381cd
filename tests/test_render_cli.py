"""What `skelanim render` writes, checked in the pictures themselves: the show modes, the frame count
and size of a GIF, --time, --duration, --fps, --smooth and --skinning. Colour-agnostic: the
background is read from each image's own corners, and modes are compared with each other."""
import numpy as np
import pytest

from conftest import asset, gl_context
from skelanim.cli import main

CAPTION = 19        # rows of the caption band at the top of every rendered frame (video.caption)


@pytest.fixture(scope="module")
def ctx():
    return gl_context()


def _png(p):
    from PIL import Image
    return np.asarray(Image.open(p).convert("RGB")).astype(int)[CAPTION:]


def _gif(p):
    import imageio.v2 as iio
    return [np.asarray(f)[..., :3].astype(int) for f in iio.mimread(str(p))]


def _fg(img, tol=40):
    """Pixels that differ from the image's background (the colour of its bottom corners)."""
    bg = np.median(np.concatenate([img[-3:, :3].reshape(-1, 3), img[-3:, -3:].reshape(-1, 3)]), 0)
    return np.abs(img - bg).sum(-1) > tol


def _diff(a, b, tol=40):
    return np.abs(a - b).sum(-1) > tol


def _render(tmp_path, name, *args):
    out = tmp_path / name
    assert main(["render", *args, "-o", str(out)]) == 0
    return out


def test_show_modes_bones_skin_both(ctx, tmp_path):
    """--bones draws the skeleton only, --skin the mesh only, --both the mesh with the bones drawn
    through it (README: --bones|--skin|--both)."""
    common = ["--clip", "walk", "--time", "0.3", "--size", "200x150"]
    bones, skin, both = (_png(_render(tmp_path, f"{m}.png", *common, f"--{m}")) for m in ("bones", "skin", "both"))
    bone_px = _diff(both, skin)            # what --both adds to the skin: the bones
    skin_px = _diff(skin, bones)           # where the mesh and the bones-only picture differ
    assert bone_px.sum() > 20
    assert (bone_px & _diff(bones, skin)).sum() >= 0.9 * bone_px.sum()   # ... where --bones has its bones
    assert skin_px.sum() > 3 * bone_px.sum()                             # the mesh covers more than the bones
    assert not _diff(both, skin)[~_diff(bones, skin)].any() or \
        _diff(both, skin)[~_diff(bones, skin)].mean() < 0.01              # --both = --skin outside the bones
    # a file input: the Fox, bones only, really draws bones only (less than its skin)
    fox = str(asset("gltf/Fox.glb"))
    fb = _png(_render(tmp_path, "fb.png", fox, "--clip", "Run", "--bones", "--size", "200x150"))
    fs = _png(_render(tmp_path, "fs.png", fox, "--clip", "Run", "--skin", "--size", "200x150"))
    assert 0 < _diff(fb, fs).sum() and _fg(fb).sum() < _fg(fs).sum()


def test_gif_frames_duration_fps_then_and_smooth(ctx, tmp_path):
    """--duration S at --fps F gives S*F frames, split between --clip and --then; the frames move;
    --smooth (ordinary cross-fade): the caption of a frame in the fade no longer says "(frozen)"."""
    args = ["--clip", "walk", "--then", "run", "--crossfade", "0.3", "--duration", "1.2", "--fps", "10",
            "--size", "400x100"]
    frozen = _gif(_render(tmp_path, "a.gif", *args))
    smooth = _gif(_render(tmp_path, "b.gif", *args, "--smooth"))
    assert len(frozen) == len(smooth) == 12                        # 1.2 s x 10 fps
    assert all(f.shape == (100, 400, 3) for f in frozen)          # --size 400x100
    body = [f[CAPTION:] for f in frozen]
    assert all(_diff(body[i], body[i + 1]).mean() > 0.001 for i in range(len(body) - 1))   # it plays
    # captions: the same for the first 0.6 s (walk alone), different in the 0.3 s fade to run
    cap = lambda f: f[:CAPTION]
    assert all(not _diff(cap(frozen[i]), cap(smooth[i])).any() for i in range(6))
    assert all(_diff(cap(frozen[i]), cap(smooth[i])).any() for i in range(6, 8))   # 0.1, 0.2 s into it
    assert (np.mean([_diff(a[CAPTION:], b[CAPTION:]).mean() for a, b in zip(frozen[6:8], smooth[6:8])]) >
            np.mean([_diff(a[CAPTION:], b[CAPTION:]).mean() for a, b in zip(frozen[:6], smooth[:6])]))


def test_time_option_and_loop(ctx, tmp_path):
    """--time T renders the clip at T seconds: walk loops, so T and T + its duration are the same
    picture, and T = 0 is a different one."""
    from skelanim.builtin import character
    dur = character().clip("walk").duration
    at = lambda t: _png(_render(tmp_path, f"t{t}.png", "--clip", "walk", "--time", repr(t), "--skin",
                                "--size", "200x150"))
    a, b, c = at(0.4), at(0.4 + dur), at(0.0)
    assert _diff(a, b).mean() < 0.002 and _diff(a, c).mean() > 0.01
    assert _diff(at(0.4 - dur), a).mean() < 0.002        # before the start: wrapped as well (was refused)


def test_render_and_bake_dqs(ctx, tmp_path, builtin):
    """--skinning dqs: bake's vertices are skin_dqs of the bake's own world matrices (not LBS's), and
    the renderer's DQS picture differs from its LBS picture where joints bend."""
    from skelanim.runtime import skin_dqs, skin_lbs
    assert main(["bake", "--clip", "punch", "--skinning", "dqs", "-o", str(tmp_path / "d.npz")]) == 0
    assert main(["bake", "--clip", "punch", "-o", str(tmp_path / "l.npz")]) == 0
    d, l = np.load(tmp_path / "d.npz"), np.load(tmp_path / "l.npz")
    assert np.array_equal(d["world"], l["world"])
    mesh, skin = builtin.meshes[0], builtin.skins[0]
    mats = d["world"].astype(np.float32) @ builtin.skeleton.inverse_bind
    np.testing.assert_allclose(d["skinned"], skin_dqs(mats, mesh.positions, skin.joints, skin.weights), atol=1e-4)
    np.testing.assert_allclose(l["skinned"], skin_lbs(mats, mesh.positions, skin.joints, skin.weights), atol=1e-4)
    assert np.abs(d["skinned"] - l["skinned"]).max() > 1e-3 * mesh.bbox_diagonal()
    assert main(["bake", "--skinning", "dqs", "--backend", "gpu", "-o", str(tmp_path / "e.npz")]) == 2
    args = ["--clip", "punch", "--time", "0.5", "--skin", "--size", "200x150"]
    dq = _png(_render(tmp_path, "dq.png", *args, "--skinning", "dqs"))
    lb = _png(_render(tmp_path, "lb.png", *args))
    assert _fg(dq).mean() > 0.02 and _diff(dq, lb).sum() > 0


def test_png_with_then_says_it_shows_one_clip(ctx, tmp_path, capsys):
    """A .png is one frame of the first clip: --then is said to need a video (it was ignored
    silently); without --then nothing is said."""
    capsys.readouterr()
    a = _png(_render(tmp_path, "a.png", "--clip", "walk", "--then", "run", "--size", "160x120"))
    err = capsys.readouterr().err
    assert a.size and "--then run needs a .gif or .mp4" in err and "'walk'" in err, err
    _render(tmp_path, "b.png", "--clip", "walk", "--size", "160x120")
    assert "--then" not in capsys.readouterr().err


def test_skin_on_a_file_without_a_mesh_says_it_draws_bones(ctx, tmp_path, capsys):
    """--skin of a skeleton-only file (BVH) cannot draw a skin: it says so and draws the bones."""
    from conftest import asset
    capsys.readouterr()
    img = _png(_render(tmp_path, "s.png", str(asset("bvh/pybvh_bvh_test1.bvh")), "--skin", "--size", "160x120"))
    err = capsys.readouterr().err
    assert "no mesh to skin" in err and "drawing its bones" in err and _fg(img).mean() > 0.001, err
    _render(tmp_path, "b.png", "--skin", "--size", "160x120")          # the built-in character has a skin
    assert "no mesh" not in capsys.readouterr().err


def _captions(monkeypatch):
    """The caption of every frame drawn, in order (the text video.caption is given)."""
    from skelanim.render import video
    seen, real = [], video.caption
    monkeypatch.setattr(video, "caption", lambda img, text: seen.append(text) or real(img, text))
    return seen


def test_beside_matches_clip_names_as_clip_does_and_says_a_fallback(ctx, tmp_path, capsys, monkeypatch):
    """--beside draws TARGET's clip of the source clip's name, matched as --clip matches (the Fox's
    'Walk' is the built-in 'walk'; it drew the first clip, 'idle'); a name TARGET does not have is
    drawn as its first clip, said with a warning naming what is drawn instead."""
    fox = str(asset("gltf/Fox.glb"))
    seen = _captions(monkeypatch)
    capsys.readouterr()
    b = _png(_render(tmp_path, "b.png", fox, "--clip", "Walk", "--beside", "builtin", "--size", "160x120"))
    assert "warning" not in capsys.readouterr().err
    assert "walk  t=0.00s" in seen[1], seen
    walk = _png(_render(tmp_path, "w.png", "--clip", "walk", "--size", "160x120"))
    idle = _png(_render(tmp_path, "i.png", "--clip", "idle", "--size", "160x120"))
    assert _diff(b[:, 160:], walk).mean() < 0.002 and _diff(walk, idle).mean() > 0.002
    seen.clear()
    _render(tmp_path, "s.png", fox, "--clip", "Survey", "--beside", "builtin", "--size", "64x48")
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert warn == ["skelanim: warning: --beside builtin: no clip named 'Survey' (have: 0:idle, 1:walk, 2:run, "
                    "3:punch); drawing its first clip 'idle' instead"], warn
    assert "idle  t=0.00s" in seen[1], seen
    # a video: every clip (--clip and --then) is matched, each missing one said once
    _render(tmp_path, "v.gif", "--clip", "walk", "--then", "punch", "--beside", fox, "--size", "32x24", "--fps", "5")
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert warn == [f"skelanim: warning: --beside {fox}: no clip named 'punch' (have: 0:Survey, 1:Walk, 2:Run); "
                    "drawing its first clip 'Survey' instead"], warn


def test_beside_panels_are_titled_with_their_files(ctx, tmp_path, monkeypatch):
    """With --beside each panel's caption begins with its file: 'source NAME' on the left, 'beside
    NAME' on the right (both were the clip and time only); a single panel keeps its caption."""
    seen = _captions(monkeypatch)
    fox = asset("gltf/Fox.glb")
    _render(tmp_path, "b.png", str(fox), "--clip", "Walk", "--beside", "builtin", "--size", "64x48")
    assert seen == ["source Fox.glb: Walk  t=0.00s", "beside builtin: walk  t=0.00s"], seen
    seen.clear()
    _render(tmp_path, "v.gif", "--clip", "walk", "--beside", str(fox), "--size", "32x24", "--fps", "4")
    assert len(seen) == 8 and seen[0] == "source builtin: walk  t=0.00s" and seen[4] == "beside Fox.glb: Walk  t=0.00s", seen
    seen.clear()
    _render(tmp_path, "a.png", "--clip", "walk", "--size", "64x48")
    assert seen == ["walk  t=0.00s"], seen


def test_video_encoding_has_a_progress_bar_of_its_own(ctx, tmp_path, capsys, monkeypatch):
    """After the drawing's bar, a GIF/MP4's encoding (as long again for a long video) showed nothing:
    it is a bar of its own ('encode', a tick per frame encoded), on a terminal and not with -q."""
    from skelanim import console
    monkeypatch.setattr(console, "bar_enabled", lambda: console.level >= console.NORMAL)   # as on a terminal
    ticks = []

    class Counted(console.Progress):
        def __init__(self, total, desc="", unit="it"):
            super().__init__(total, desc, unit)
            self.row = [desc, total, 0]
            ticks.append(self.row)

        def update(self, n=1):
            self.row[2] += n
            super().update(n)

    monkeypatch.setattr(console, "Progress", Counted)
    for ext in ("mp4", "gif"):
        ticks.clear()
        _render(tmp_path, f"v.{ext}", "--clip", "walk", "--size", "32x24", "--fps", "10")
        assert ticks == [["render", 10, 10], ["encode", 10, 10]], (ext, ticks)
        err = capsys.readouterr().err
        assert "encode:" in err and f"wrote {tmp_path / ('v.' + ext)}" in err, err
        assert main(["-q", "render", "--clip", "walk", "--size", "32x24", "--fps", "10", "-o", str(tmp_path / f"q.{ext}")]) == 0
        assert "encode" not in capsys.readouterr().err


def test_png_says_the_video_options_it_ignores(ctx, tmp_path, capsys):
    """--duration, --loops and --fps are options of a GIF/MP4: a .png (one frame) said nothing of them."""
    capsys.readouterr()
    _render(tmp_path, "d.png", "--duration", "0.5", "--size", "32x24")
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert warn == ["skelanim: warning: a .png is one frame (at --time); --duration 0.5 does not apply "
                    "(only to a .gif or .mp4 output)"], warn
    _render(tmp_path, "e.png", "--loops", "3", "--fps", "10", "--size", "32x24")
    assert "--loops 3, --fps 10 do not apply" in capsys.readouterr().err
    _render(tmp_path, "f.png", "--time", "0.5", "--size", "32x24")
    _render(tmp_path, "g.gif", "--duration", "0.5", "--fps", "4", "--size", "32x24")
    assert "warning" not in capsys.readouterr().err
