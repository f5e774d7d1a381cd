"""``skelanim render`` and ``skelanim demo``."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..playback import Animator
from . import video


def _say(msg):
    from ..console import say
    say(msg)


def simulate(asset, clips, crossfade=0.5, frozen=True, fps=30.0, durations=None, start_time=0.0,
             backend="cpu"):
    """Play ``clips`` in order with cross-fades; returns a list of (Frame, caption)."""
    anim = Animator(asset.skeleton, asset.clips, clip=clips[0], morph_defaults=asset.morph_defaults())
    anim.controller.seek(start_time)
    dt = 1.0 / fps
    out = []
    gpu = None
    if backend == "gpu":
        from ..gpu import GpuAnimator
        gpu = GpuAnimator(asset)
    states = []
    for k, name in enumerate(clips):
        c = asset.clip(name)
        d = durations[k] if durations else max(c.duration, 1.0)
        if k > 0:
            anim.crossfade_to(name, duration=crossfade, frozen=frozen)
        steps = max(int(round(d * fps)), 1)
        for s in range(steps):
            fr = anim.evaluate() if (k == 0 and s == 0) else anim.update(dt)
            st = anim.status()
            cap = f"{st['clip']}  t={st['time']:.2f}s"
            if st["blending"]:
                cap += f"  blend {st['from_clip']}->{st['clip']} {st['blend_factor']:.2f}"
                cap += " (frozen)" if frozen else ""
            out.append((fr, cap))
            f = anim.fade
            states.append((anim.clip_index, anim.controller.time, f.from_clip if f else -1,
                           f.from_controller.time if f else 0.0, f.factor if f else 1.0))
    if gpu is not None:  # the same poses from the GPU pipeline: every frame is one character of a batch
        from ..playback.animator import Frame
        cb, tb, ca, ta, fac = (np.array(x) for x in zip(*states))
        p = gpu.pipeline
        p.upload_state(cb, tb, ca, ta, fac)
        p.dispatch(orient=True)
        world, skinning, bones, w = p.read_world(), p.read_skinning(), p.read_bones(), p.read_morph_weights()
        out = [(Frame(None, world[i:i + 1], skinning[i:i + 1], bones[i:i + 1], None if w is None else w[i:i + 1]), cap)
               for i, (_, cap) in enumerate(out)]
    return out


def clip_worlds(asset, names, samples=32):
    """World matrices (len(names) * samples, J, 4, 4) over the whole of each named clip (the floor)."""
    from ..runtime import pose_to_world
    out = []
    for n in names:
        c = asset.clip(n)
        out.append(pose_to_world(asset.skeleton, c.sample(np.linspace(0.0, c.duration, samples), loop=False)))
    return np.concatenate(out)


def render_frames(asset, frames, size, show, skinning="lbs", all_bones=False, names=None):
    from ..console import Progress
    from .renderer import Renderer
    r = Renderer(asset, size, skinning=skinning, all_bones=all_bones)
    worlds = np.stack([f.world[0] for f, _ in frames])
    ground = np.concatenate([worlds, clip_worlds(asset, names)]) if names else None
    r.frame_bounds(worlds, ground)
    imgs = []
    with Progress(len(frames), "render", unit="frame") as bar:
        for f, cap in frames:
            r.draw(f.skinning[0], f.bones[0], show=show,
                   morph_weights=None if f.morph_weights is None else f.morph_weights[0])
            imgs.append(video.caption(r.read(), cap))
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


def render(a):
    from ..io import load
    out = Path(a.output)
    ext = video.check_output(out)
    asset = load(a.input)
    first = asset.clip(a.clip)
    names = [first.name] + [asset.clip(n).name for n in a.then]
    show = a.show or "both"
    if not 0.0 <= a.time <= first.duration + 1e-9:
        raise UsageError(f"--time {a.time:g} is outside clip {first.name!r}, which lasts {first.duration:.3f} s "
                         f"(give 0 .. {first.duration:.3f})", asset.source or None)
    loops = getattr(a, "loops", 1)
    if loops < 1:
        raise UsageError(f"--loops must be >= 1, got {loops}")
    t0 = time.perf_counter()
    fps = a.fps
    if ext == ".png":
        frames = simulate(asset, names[:1], durations=[1.0 / 30], fps=30.0, start_time=a.time, backend=a.backend)[:1]
        fps = fps or 30.0
    elif a.duration is not None:
        fps = fps or first.fps
        durs = [a.duration / len(names)] * len(names)
        frames = simulate(asset, names, a.crossfade, frozen=not a.smooth, fps=fps, durations=durs,
                          start_time=a.time, backend=a.backend)
    else:   # one cycle of each clip (--loops N: N cycles), at the clip's own key rate unless --fps
        clips = [asset.clip(n) for n in names]
        n, fps = cycle_frames(first.duration, a.fps, first.fps, loops)
        durs = [n / fps] + [c.duration * loops for c in clips[1:]]
        frames = simulate(asset, names, a.crossfade, frozen=not a.smooth, fps=fps, durations=durs,
                          start_time=a.time, backend=a.backend)
    imgs = render_frames(asset, frames, a.size, show, a.skinning, getattr(a, "all_bones", False), names)
    video.write(out, imgs, fps)
    _say(f"wrote {out}: {len(imgs)} frame(s) {a.size[0]}x{a.size[1]}"
         + ("" if ext == ".png" else f", {len(imgs) / fps:.3f} s at {fps:.4g} fps")
         + f" in {time.perf_counter() - t0:.1f} s")


def demo(a):
    from ..io import load
    out = Path(a.output)
    video.check_output(out)
    t0 = time.perf_counter()
    asset = load(None if a.input == "builtin" else a.input)
    names = [c.name for c in asset.clips]
    if asset.source == "builtin":
        names = ["idle", "walk", "run", "punch"]
    durs = [2.0] * len(names)
    fps = a.fps or 30.0
    frames = simulate(asset, names, a.crossfade, frozen=True, fps=fps, durations=durs, backend=a.backend)
    imgs = render_frames(asset, frames, a.size, a.show or "both", a.skinning, getattr(a, "all_bones", False), names)
    video.write(out, imgs, fps)
    secs = len(imgs) / fps
    _say(f"wrote {out.resolve()}: {secs:.1f} s of video ({' -> '.join(names)}, {a.crossfade:g} s frozen cross-fades), "
         f"{len(imgs)} frames in {time.perf_counter() - t0:.1f} s")
