"""``skelanim view``: an interactive window (GLFW) with the design's controls.

C cross-fades to the next clip (0.5 s frozen transition), Space plays / pauses, R reverses,
+ / - go faster / slower, B cycles bones / skin / both, arrow keys or a mouse drag orbit,
Esc or Q quits. The status line (clip, time, speed, blend state) is the window title and is
also printed whenever it changes.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from ..errors import BackendError, MissingDependencyError

SHOW = ("both", "skin", "bones")


def status_line(anim, show):
    st = anim.status()
    s = (f"skelanim | clip {st['clip']} | t {st['time']:.2f}s | speed {st['speed'] * st['direction']:+.2f}x"
         f" | {'playing' if st['playing'] else 'paused'} | {show}")
    if st["blending"]:
        s += f" | blend {st['from_clip']}->{st['clip']} {st['blend_factor']:.2f}"
    return s


def view(a):
    from ..io import load
    from ..playback import Animator
    from .renderer import Renderer
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise BackendError("no display to open a window on; use `skelanim render ... -o out.mp4` to render headless")
    try:
        import glfw
        import moderngl
    except ImportError:
        raise MissingDependencyError("the viewer needs glfw and moderngl: pip install 'skelanim[view]'") from None
    asset = load(a.input)
    if not glfw.init():
        raise BackendError("GLFW could not initialise the display; use `skelanim render` instead")
    try:
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        w, h = a.size
        win = glfw.create_window(w, h, "skelanim", None, None)
        if not win:
            raise BackendError("could not open an OpenGL 4.3 window; use `skelanim render` instead")
        glfw.make_context_current(win)
        glfw.swap_interval(1)
        ctx = moderngl.create_context()
        r = Renderer(asset, (w, h), ctx=ctx, offscreen=False)
        from ..runtime import pose_to_world
        worlds = [pose_to_world(asset.skeleton, c.sample(np.linspace(0, c.duration, 12), loop=False)) for c in asset.clips]
        r.frame_bounds(np.concatenate(worlds))
        anim = Animator(asset.skeleton, asset.clips)
        state = {"show": 0, "drag": None}

        def on_key(win_, key, sc, action, mods):
            if action not in (glfw.PRESS, glfw.REPEAT):
                return
            c = anim.controller
            if key == glfw.KEY_C:
                anim.crossfade_to(duration=0.5, frozen=True)
            elif key == glfw.KEY_SPACE:
                c.toggle()
                if anim.fade:
                    anim.fade.from_controller.playing = c.playing
            elif key == glfw.KEY_R:
                c.reverse()
            elif key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
                c.faster()
            elif key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
                c.slower()
            elif key == glfw.KEY_B:
                state["show"] = (state["show"] + 1) % 3
            elif key == glfw.KEY_LEFT:
                r.camera.yaw -= 10
            elif key == glfw.KEY_RIGHT:
                r.camera.yaw += 10
            elif key == glfw.KEY_UP:
                r.camera.pitch = min(r.camera.pitch + 5, 85)
            elif key == glfw.KEY_DOWN:
                r.camera.pitch = max(r.camera.pitch - 5, -85)
            elif key in (glfw.KEY_ESCAPE, glfw.KEY_Q):
                glfw.set_window_should_close(win_, True)

        def on_button(win_, button, action, mods):
            state["drag"] = glfw.get_cursor_pos(win_) if action == glfw.PRESS else None

        def on_move(win_, x, y):
            if state["drag"] is not None:
                x0, y0 = state["drag"]
                r.camera.yaw += (x - x0) * 0.4
                r.camera.pitch = float(np.clip(r.camera.pitch + (y - y0) * 0.4, -85, 85))
                state["drag"] = (x, y)

        glfw.set_key_callback(win, on_key)
        glfw.set_mouse_button_callback(win, on_button)
        glfw.set_cursor_pos_callback(win, on_move)
        last = time.perf_counter()
        shown = None
        while not glfw.window_should_close(win):
            now = time.perf_counter()
            dt, last = min(now - last, 0.1), now
            fr = anim.update(dt)
            fw, fh = glfw.get_framebuffer_size(win)
            r.draw(fr.skinning[0], fr.bones[0], show=SHOW[state["show"]], viewport=(max(fw, 1), max(fh, 1)))
            glfw.swap_buffers(win)
            line = status_line(anim, SHOW[state["show"]])
            glfw.set_window_title(win, line)
            coarse = line.split(" | t ")[0] + line.split("s |", 1)[-1]
            if coarse != shown:
                print(line, flush=True)
                shown = coarse
            glfw.poll_events()
    finally:
        glfw.terminate()
