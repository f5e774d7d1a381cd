"""``skelanim render`` and ``skelanim demo``."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..console import plural
from ..errors import UsageError
from ..playback import Animator
from . import video


def _say(msg):
    from ..console import say
    say(msg)


def make_animator(asset, clip=None, root_motion="keep", extra_clips=()):
    """An Animator for ``asset`` (its clips, plus ``extra_clips`` kept out of the playlist, e.g. an
    additive layer); root motion: the built-in clips' own tracks, extracted for other files."""
    from ..runtime.root_motion import asset_up
    motions = None
    if asset.source == "builtin" and root_motion != "keep":
        from ..builtin import root_motions
        motions = root_motions(asset) + [None] * len(extra_clips)
    clips = list(asset.clips) + list(extra_clips)
    return Animator(asset.skeleton, clips, clip=clip, root_motion=root_motion, up=asset_up(asset), motions=motions,
                    playlist=[c.name for c in asset.clips], morph_defaults=asset.morph_defaults())


def simulate(asset, clips, crossfade=0.5, frozen=True, fps=30.0, durations=None, start_time=0.0,
             backend="cpu", root_motion="keep", events=(), extra_clips=()):
    """Play ``clips`` in order with cross-fades; returns a list of (Frame, caption).

    ``events``: (time in s, fn(animator)) called once when the simulation reaches that time (the
    demo's layer toggles); ``fn`` may return a caption suffix kept from then on (or None)."""
    anim = make_animator(asset, clips[0], root_motion, extra_clips)
    anim.controller.seek(start_time)
    dt = 1.0 / fps
    out = []
    gpu = None
    if backend == "gpu":
        if len(extra_clips):
            raise UsageError("layers (additive, masked) run on the CPU backend; use --backend cpu")
        from ..gpu import GpuAnimator
        from ..asset import Asset
        gpu = GpuAnimator(asset if root_motion == "keep" else
                          Asset(asset.skeleton, anim.bank.clips, asset.meshes, asset.skins, asset.source, asset.meta))
    states = []
    pending = sorted(events, key=lambda e: e[0])
    notes = {}
    clock = 0.0
    for k, name in enumerate(clips):
        c = asset.clip(name)
        d = durations[k] if durations else max(c.duration, 1.0)
        if k > 0:
            anim.crossfade_to(name, duration=crossfade, frozen=frozen)
        steps = max(int(round(d * fps)), 1)
        for s in range(steps):
            while pending and pending[0][0] <= clock + 1e-9:
                t_ev, fn = pending.pop(0)
                note = fn(anim)
                if isinstance(note, tuple):
                    notes[note[0]] = note[1]
            fr = anim.evaluate() if (k == 0 and s == 0) else anim.update(dt)
            if not (k == 0 and s == 0):
                clock += dt
            st = anim.status()
            cap = f"{st['clip']}  t={st['time']:.2f}s"
            if st["blending"]:
                cap += f"  blend {st['from_clip']}->{st['clip']} {st['blend_factor']:.2f}"
                cap += " (frozen)" if frozen else ""
            if root_motion == "apply":
                cap += "  | root motion"
            for v in notes.values():
                if v:
                    cap += f"  | {v}"
            out.append((fr, cap))
            f = anim.fade
            states.append((anim.clip_index, anim.controller.time, f.from_clip if f else -1,
                           f.from_controller.time if f else 0.0, f.factor if f else 1.0))
    if gpu is not None:  # the same poses from the GPU pipeline: every frame is one character of a batch
        from ..playback.frame import Frame
        cb, tb, ca, ta, fac = (np.array(x) for x in zip(*states))
        p = gpu.pipeline
        p.upload_state(cb, tb, ca, ta, fac)
        p.dispatch(orient=True)
        world, skinning, bones, mw = p.read_world(), p.read_skinning(), p.read_bones(), p.read_morph_weights()
        res = []
        for i, (fr, cap) in enumerate(out):
            w, sm, b = world[i:i + 1], skinning[i:i + 1], bones[i:i + 1]
            if fr.root is not None:        # the GPU poses in model space, placed by the root motion
                R = fr.root[:, None]
                w, sm, b = R @ w, R @ sm, R @ b
            res.append((Frame(None, w, sm, b, fr.root, None if mw is None else mw[i:i + 1]), cap))
        out = res
    return out


def clip_worlds(asset, names, samples=32):
    """World matrices (len(names) * samples, J, 4, 4) over the whole of each named clip (the floor)."""
    from ..runtime import pose_to_world
    out = []
    for n in names:
        c = asset.clip(n)
        out.append(pose_to_world(asset.skeleton, c.sample(np.linspace(0.0, c.duration, samples), loop=False)))
    return np.concatenate(out)


def render_frames(asset, frames, size, show, skinning="auto", follow=True, all_bones=False, names=None, title=None):
    """Draw the frames; with root motion the camera follows each frame's character transform (and
    the grid stays under the feet) unless ``follow`` is False (a fixed camera framing the whole path).
    The grid lies at the lowest skinned vertex over the frames and the whole of the clips ``names``.
    ``title``: put before each frame's caption (``render --beside``: which panel is which file)."""
    from ..console import Progress
    from .renderer import Renderer
    from ..math import invert_affine
    r = Renderer(asset, size, skinning=skinning, all_bones=all_bones)
    roots = [f.root for f, _ in frames]
    moving = follow and all(x is not None for x in roots)
    worlds = np.stack([f.world[0] for f, _ in frames])
    if moving:                       # frame the character in its own space; follow it per frame
        inv = invert_affine(np.stack([x[0] for x in roots]).astype(np.float64))
        worlds = (inv[:, None] @ worlds).astype(np.float32)
    # the floor: the clips' own poses over their whole length (not the blend of this one video, so
    # the same clips always stand on the same floor); heights only, so root motion does not matter
    ground = clip_worlds(asset, names) if names else None
    # a video's camera frames its clips' whole poses too, so that videos of the same clips (a frozen
    # and an ordinary fade, say) share one camera and grid; a still or a followed character: itself
    fit = worlds if (moving or ground is None or len(frames) == 1) else np.concatenate([worlds, ground])
    r.frame_bounds(fit, ground)
    imgs = []
    with Progress(len(frames), "render", unit="frame") as bar:
        for f, cap in frames:
            if moving:
                r.follow(f.root[0])
            r.draw(f.skinning[0], f.bones[0], show=show,
                   morph_weights=None if f.morph_weights is None else f.morph_weights[0])
            imgs.append(video.caption(r.read(), f"{title}: {cap}" if title else cap))
            bar.update()
    return imgs


def cycle_frames(duration, fps=None, clip_fps=30.0, loops=1):
    """Frames and frame rate of a video holding exactly ``loops`` cycles of a ``duration`` s clip.

    ``fps=None``: the clip's own key rate. The frame count per cycle is round(duration * rate) (at
    least 1) and the rate is adjusted to count / duration when ``fps`` is not given, so the last
    frame is one step before the loop point and the video repeats seamlessly."""
    rate = float(clip_fps if fps is None else fps)
    n = max(int(round(duration * rate)), 1)
    if fps is None and duration > 0:
        rate = n / duration
    return n * max(int(loops), 1), rate


def video_bytes(num_frames, size, beside=False) -> int:
    """Estimated peak bytes of a GIF/MP4 render: every frame is held as an RGB image (W x H x 3 bytes)
    until the file is written, and the GIF writer makes one more copy; ``beside`` draws a second
    character and joins the two (three images a frame)."""
    w, h = size
    return int(num_frames) * w * h * 3 * (2 + (2 if beside else 0))


def check_video_fits(num_frames, size, beside=False, path=None, max_memory=None):
    """Refuse a video that would not fit in memory (``render --fps 100000``), before it is drawn:
    the memory limit of ``bake`` (``$SKELANIM_MAX_MEMORY``, else half of the available memory)."""
    from ..memory import check_fits
    check_fits(video_bytes(num_frames, size, beside),
               f"rendering {num_frames:,} frames of {size[0]}x{size[1]}" + (" (two characters)" if beside else ""),
               "render fewer frames (a lower --fps, a shorter --duration, fewer --loops) or a smaller --size",
               max_memory, path)


def render(a):
    from ..io import load
    out = Path(a.output)
    ext = video.check_output(out)
    asset = load(a.input).with_rest_clip()     # a static model renders its rest pose
    first = asset.clip(a.clip)
    names = [first.name] + [asset.clip(n).name for n in a.then]
    show = a.show or "both"
    if show == "skin" and not asset.meshes:     # nothing to draw but the bones: say so
        _say(f"skelanim: warning: {a.input}: no mesh to skin (a skeleton-only file); drawing its bones")
    start = a.time
    if a.time < 0 or a.time > first.duration + 1e-9:      # said, then used: the clip loops (either way)
        wrapped = a.time % first.duration if first.duration > 0 else 0.0
        if a.time < 0:                      # (past the end: as given, so that root motion travels the loops)
            start = wrapped
        where = "before the start" if a.time < 0 else "past the end"
        _say(f"skelanim: warning: --time {a.time:g} is {where} of clip {first.name!r} "
             f"({first.duration:.3f} s); it loops, so that is {wrapped:.3f} s into it")
    loops = getattr(a, "loops", 1)
    if loops < 1:
        raise UsageError(f"--loops must be >= 1, got {loops}")
    root_motion = getattr(a, "root_motion", None) or "keep"
    beside = None
    if getattr(a, "beside", None):      # loaded and its clips matched before any drawing: said at once
        beside = load(a.beside)
        beside_names = beside_clips(beside, names[:1] if ext == ".png" else names, a.beside)
        beside = beside.with_rest_clip()
    t0 = time.perf_counter()
    fps = a.fps
    if ext == ".png":
        if a.then:                            # a still shows one pose: say what is left out
            _say(f"skelanim: warning: a .png is one frame of {first.name!r}; --then "
                 f"{', '.join(names[1:])} needs a .gif or .mp4 output")
        unused = [f"{o} {v:g}" for o, v, unset in (("--duration", a.duration, None), ("--loops", loops, 1),
                                                    ("--fps", a.fps, None)) if v != unset]
        if unused:                            # options of a video, ignored by a still: said
            _say(f"skelanim: warning: a .png is one frame (at --time); {', '.join(unused)} "
                 f"{'does' if len(unused) == 1 else 'do'} not apply (only to a .gif or .mp4 output)")
        durs = [1.0 / 30]
        frames = simulate(asset, names[:1], durations=durs, fps=30.0, start_time=start, backend=a.backend,
                          root_motion=root_motion)[:1]
        fps = fps or 30.0
    else:
        if a.duration is not None:
            fps = fps or first.fps
            durs = [a.duration / len(names)] * len(names)
        else:   # one cycle of each clip (--loops N: N cycles), at the clip's own key rate unless --fps
            clips = [asset.clip(n) for n in names]
            n, fps = cycle_frames(first.duration, a.fps, first.fps, loops)
            durs = [n / fps] + [c.duration * loops for c in clips[1:]]
        check_video_fits(sum(max(int(round(d * fps)), 1) for d in durs), a.size, bool(getattr(a, "beside", None)),
                         asset.where, getattr(a, "max_memory", None))
        frames = simulate(asset, names, a.crossfade, frozen=not a.smooth, fps=fps, durations=durs,
                          start_time=start, backend=a.backend, root_motion=root_motion)
    imgs = render_frames(asset, frames, a.size, show, a.skinning, follow=not getattr(a, "fixed_camera", False),
                         all_bones=getattr(a, "all_bones", False), names=names,
                         title=f"source {_label(a.input)}" if beside is not None else None)
    if beside is not None:
        imgs = _beside(a, beside, beside_names, imgs, show, 30.0 if ext == ".png" else fps, durs, root_motion, start)
    video.write(out, imgs, fps)
    h, w = imgs[0].shape[:2] if imgs else (a.size[1], a.size[0])      # --beside: two side by side
    odd = f" (stored {w + w % 2}x{h + h % 2}: an MP4's sides are even)" if ext == ".mp4" and (w % 2 or h % 2) else ""
    _say(f"wrote {out}: {plural(len(imgs), 'frame')} {w}x{h}{odd}"
         + ("" if ext == ".png" else f", {len(imgs) / fps:.3f} s at {fps:.4g} fps")
         + f" in {time.perf_counter() - t0:.1f} s")


def _label(path):
    """A panel's title: the file's name (``builtin`` for the built-in character)."""
    return path if path in (None, "builtin") else Path(path).name


def beside_clips(other, names, path):
    """``render --beside``: the clips of ``other`` (the TARGET file ``path``) drawn beside the SOURCE
    clips ``names``, matched as ``--clip`` matches a name (its exact name, else the one clip that
    differs only in case); a name TARGET does not have is drawn as its first clip, with a warning
    naming both (the two files may be different characters, with clips of other names). A static
    model (no clips) shows its rest pose, as it does alone."""
    from ..clip import clip_index, _listing
    from ..errors import DataError
    if not other.clips:
        return [other.with_rest_clip().clips[0].name] * len(names)
    have = [c.name for c in other.clips]
    out = []
    for n in names:
        try:
            i = clip_index(have, n)
            problem = None if have[i].lower() == n.lower() else f"no clip named {n!r}"   # "2": an index
        except DataError as e:
            problem = e.problem
        if problem is None:
            out.append(have[i])
            continue
        if problem == f"no clip named {n!r}":
            problem += f" (have: {_listing(have)})"
        _say(f"skelanim: warning: --beside {path}: {problem}; drawing its first clip {have[0]!r} instead")
        out.append(have[0])
    return out


def _beside(a, other, onames, imgs, show, fps, durs, root_motion, start):
    """``render SOURCE --beside TARGET``: TARGET's clips ``onames`` (:func:`beside_clips`) drawn at
    the same times (the same frame rate and lengths), to the right of each SOURCE frame (e.g. a clip
    and its retargeted result)."""
    if Path(a.output).suffix.lower() == ".png":
        frames = simulate(other, onames[:1], durations=durs[:1], fps=fps, start_time=start, backend=a.backend,
                          root_motion=root_motion)[:1]
    else:
        frames = simulate(other, onames, a.crossfade, frozen=not a.smooth, fps=fps, durations=durs,
                          start_time=start, backend=a.backend, root_motion=root_motion)
    right = render_frames(other, frames, a.size, show, a.skinning, follow=not getattr(a, "fixed_camera", False),
                          all_bones=getattr(a, "all_bones", False), names=onames, title=f"beside {_label(a.beside)}")
    n = min(len(imgs), len(right))
    return [np.concatenate([imgs[i], right[i]], axis=1) for i in range(n)]


def demo(a):
    from ..io import load
    out = Path(a.output)
    if video.check_output(out) == ".png":       # 240 frames drawn, then one kept: refused first
        raise UsageError("demo writes a video; the output must end in .mp4 or .gif (one still: "
                         "'skelanim render --time T -o X.png')", out)
    t0 = time.perf_counter()
    asset = load(None if a.input == "builtin" else a.input)
    names = [c.name for c in asset.clips]
    if asset.source == "builtin":
        names = ["idle", "walk", "run", "punch"]
    durs = [2.0] * len(names)
    root_motion = getattr(a, "root_motion", None) or ("apply" if asset.source == "builtin" else "keep")
    extra, events, shows = [], [], []
    if asset.source == "builtin" and a.backend == "cpu":
        extra, events, shows = demo_layers(asset)
    fps = a.fps or 30.0
    frames = simulate(asset, names, a.crossfade, frozen=True, fps=fps, durations=durs, backend=a.backend,
                      root_motion=root_motion, events=events, extra_clips=extra)
    imgs = render_frames(asset, frames, a.size, a.show or "both", a.skinning, follow=not getattr(a, "fixed_camera", False),
                         all_bones=getattr(a, "all_bones", False), names=names)
    video.write(out, imgs, fps)
    secs = len(imgs) / fps
    what = ", ".join([f"{a.crossfade:g} s frozen cross-fades"] + (["root motion (camera follows)"] if root_motion == "apply" else [])
                     + shows)
    _say(f"wrote {out.resolve()}: {secs:.1f} s of video ({' -> '.join(names)}; {what}), "
         f"{len(imgs)} frames in {time.perf_counter() - t0:.1f} s")


def demo_layers(asset):
    """The built-in demo's layers: an additive spine sway (lean) fading in during the walk and out
    in the punch. Returns (extra clips, events for :func:`simulate`, what they show)."""
    from ..builtin import lean_clip
    from ..runtime.additive import make_additive
    lean = make_additive(lean_clip(asset.skeleton), name="lean")
    slot = {}

    def lean_on(anim):
        slot["lean"] = anim.add_layer("lean", mode="additive", weight=1.0, fade_in=0.5)
        return ("lean", "+ lean (additive layer)")

    def lean_off(anim):
        anim.remove_layer(slot["lean"], fade_out=0.5)
        return ("lean", None)

    def ik_on(anim):
        rig = anim.stack.ik
        rig.plant_feet([("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")])
        look = rig.add_aim(["spine2", "neck", "head"], [0.2, 0.4, 1.0])
        rt = anim.stack.root_transform[0].astype(np.float64)         # a point ahead and to the left
        rig.set(look, target=rt[:3, :3] @ np.array([1.6, 1.7, 2.5]) + rt[:3, 3])
        return ("ik", "+ IK (feet planted, look-at)")

    return ([lean], [(2.5, lean_on), (4.0, ik_on), (6.5, lean_off)],
            ["an additive lean layer (2.5-7 s)", "IK from 4 s (feet planted with foot locking, the head looks at a point)"])
