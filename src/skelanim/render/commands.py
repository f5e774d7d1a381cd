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
    print(msg, file=sys.stderr, flush=True)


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


def render_frames(asset, frames, size, show, skinning="lbs"):
    from .renderer import Renderer
    r = Renderer(asset, size, skinning=skinning)
    r.frame_bounds(np.stack([f.world[0] for f, _ in frames]))
    imgs = []
    step = max(len(frames) // 4, 1) if len(frames) >= 120 else 0
    for i, (f, cap) in enumerate(frames):
        r.draw(f.skinning[0], f.bones[0], show=show,
               morph_weights=None if f.morph_weights is None else f.morph_weights[0])
        imgs.append(video.caption(r.read(), cap))
        if step and (i + 1) % step == 0 and i + 1 < len(frames):
            _say(f"  rendered {i + 1}/{len(frames)} frames")
    return imgs


def render(a):
    from ..io import load
    out = Path(a.output)
    ext = video.check_output(out)
    asset = load(a.input)
    names = [asset.clip(a.clip).name] + [asset.clip(n).name for n in a.then]
    show = a.show or "both"
    t0 = time.perf_counter()
    if ext == ".png":
        frames = simulate(asset, names[:1], durations=[1.0 / a.fps], start_time=a.time, backend=a.backend)[:1]
    else:
        durs = None
        if a.duration is not None:
            if a.duration <= 0:
                raise UsageError("--duration must be > 0")
            durs = [a.duration / len(names)] * len(names)
        frames = simulate(asset, names, a.crossfade, frozen=not a.smooth, fps=a.fps, durations=durs,
                          start_time=a.time, backend=a.backend)
    imgs = render_frames(asset, frames, a.size, show, a.skinning)
    video.write(out, imgs, a.fps)
    _say(f"wrote {out}: {len(imgs)} frame(s) {a.size[0]}x{a.size[1]} in {time.perf_counter() - t0:.1f} s")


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
    frames = simulate(asset, names, a.crossfade, frozen=True, fps=a.fps, durations=durs, backend=a.backend)
    imgs = render_frames(asset, frames, a.size, a.show or "both", a.skinning)
    video.write(out, imgs, a.fps)
    secs = len(imgs) / a.fps
    _say(f"wrote {out.resolve()}: {secs:.1f} s of video ({' -> '.join(names)}, {a.crossfade:g} s frozen cross-fades), "
         f"{len(imgs)} frames in {time.perf_counter() - t0:.1f} s")
