"""``skelanim view``: an interactive window (GLFW) with the design's controls.

Keys (also shown in the window with H):

====================  ==========================================================
C / Shift+C           cross-fade to the next / previous clip (1 s, the design's t_start 0 to t_end 1)
F                     frozen transition (the design's) or ordinary cross-fade
Space                 play / pause
R                     reverse
+ / -                 faster / slower
L                     loop mode: repeat, once, ping-pong
Home                  back to the start of the clip
B                     show both / skin / bones
arrows, mouse drag    orbit;  mouse wheel or PageUp / PageDown zoom
M                     root motion on / off (the character walks on; the camera follows)
A                     additive layer on / off (built-in: a spine sway; files: the first clip, additive)
I                     IK on / off: feet planted (locked while in contact), the head looks at a moving target
P                     save a screenshot (skelanim-view-NNN.png in the current folder)
H                     help panel
Esc, Q                quit
====================  ==========================================================

The status line (clip, time, speed, loop mode, blend state, root motion, layers) is drawn at the top of the window,
mirrored in the window title, and printed whenever anything but the time changes.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..errors import BackendError, MissingDependencyError

SHOW = ("both", "skin", "bones")
FADE_SECONDS = 1.0      # the design's transition: t_start = 0, t_end = 1 (one second)
HELP = [   # key \t what it does
    "C / Shift+C\tnext / previous clip (cross-fade)",
    "F\tfrozen or ordinary cross-fade",
    "Space\tplay / pause",
    "R\treverse",
    "+ / -\tfaster / slower",
    "L\tloop mode: repeat, once, ping-pong",
    "Home\tback to the start of the clip",
    "B\tboth / skin / bones",
    "M\troot motion on / off",
    "A\tadditive layer on / off",
    "I\tIK: feet planted, look-at",
    "arrows, drag\torbit",
    "wheel, PgUp/PgDn\tzoom",
    "P\tscreenshot",
    "H\tthis help",
    "Esc, Q\tquit",
]


def status_key(anim, show, frozen=True, extras=()):
    """What the status line says apart from the running numbers (time, blend factor)."""
    st = anim.status()
    return (st["clip"], st["speed"] * st["direction"], st["playing"], anim.controller.loop, show, frozen,
            st["from_clip"], anim.root_motion, tuple(extras))


def status_line(anim, show, frozen=True, extras=()):
    """The status line; ``extras``: the layer toggles that are on (e.g. "+lean")."""
    st = anim.status()
    s = (f"skelanim | clip {st['clip']} | t {st['time']:.2f}s | speed {st['speed'] * st['direction']:+.2f}x"
         f" | {'playing' if st['playing'] else 'paused'} | {anim.controller.loop.name.lower()} | {show}"
         f" | {'frozen' if frozen else 'smooth'} fade | root motion {'on' if anim.root_motion == 'apply' else 'off'}")
    for e in extras:
        s += f" | {e}"
    if st["blending"]:
        s += f" | blend {st['from_clip']}->{st['clip']} {st['blend_factor']:.2f}"
    return s


def additive_layer(asset):
    """The viewer's additive layer: the built-in spine sway, or a file's first clip made additive
    relative to its first key."""
    from ..runtime.additive import make_additive
    if asset.source == "builtin":
        from ..builtin import lean_clip
        return make_additive(lean_clip(asset.skeleton), name="lean"), "+lean"
    return make_additive(asset.clips[0], name="additive"), "+additive"


def next_screenshot_path(folder=".") -> Path:
    folder = Path(folder)
    n = 1
    while (folder / f"skelanim-view-{n:03d}.png").exists():
        n += 1
    return folder / f"skelanim-view-{n:03d}.png"


def save_screenshot(ctx, size, path):
    """Read the window's framebuffer (bottom-up) and write it as a PNG, atomically."""
    from PIL import Image
    from ..files import atomic_write
    w, h = size
    img = np.frombuffer(ctx.screen.read(viewport=(0, 0, w, h), components=3), np.uint8).reshape(h, w, 3)[::-1]
    atomic_write(path, writer=lambda tmp: Image.fromarray(np.ascontiguousarray(img)).save(tmp, format="PNG"))


def view(a):
    from ..io import load
    from ..playback.time_controller import LoopMode
    from .overlay import TextOverlay
    from .renderer import Renderer
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise BackendError("no display to open a window on; use `skelanim render ... -o out.mp4` to render headless")
    try:
        import glfw
        import moderngl
    except ImportError as e:
        if e.name is None:      # the Python package is there, its system library is not (libglfw)
            raise MissingDependencyError(f"the viewer needs the GLFW system library ({e}): "
                                         f"apt-get install libglfw3, or pip install glfw (bundles it)") from None
        raise MissingDependencyError(f"the viewer needs {e.name}: pip install glfw moderngl") from None
    asset = load(a.input)
    glfw.ERROR_REPORTING = "ignore"      # a failed init is said in the error line, not as a warning of bytes
    try:
        ok = glfw.init()
    finally:
        glfw.ERROR_REPORTING = "warn"
    if not ok:
        why = glfw.get_error()[1] if hasattr(glfw, "get_error") else None
        why = why.decode("utf-8", "replace") if isinstance(why, bytes) else why
        raise BackendError("GLFW could not initialise the display" + (f" ({why})" if why else "")
                           + "; use `skelanim render` instead")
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
        r = Renderer(asset, (w, h), ctx=ctx, offscreen=False, skinning=getattr(a, "skinning", None) or "auto")
        overlay, help_overlay = TextOverlay(ctx), TextOverlay(ctx)
        from ..runtime import pose_to_world
        worlds = [pose_to_world(asset.skeleton, c.sample(np.linspace(0, c.duration, 12), loop=False)) for c in asset.clips]
        r.frame_bounds(np.concatenate(worlds))
        from .commands import make_animator
        add_clip, add_label = additive_layer(asset)
        anim = make_animator(asset, root_motion=getattr(a, "root_motion", "keep") or "keep", extra_clips=[add_clip])
        state = {"show": 0, "drag": None, "frozen": True, "help": False, "shot": False, "add": None, "ik": False}
        rig = {}

        def ik_setup():
            """Feet planted on the ground and a look-at job (once); False when no legs / head are found."""
            if not rig:
                from ..playback.rig import find_legs_and_head
                legs, look = find_legs_and_head(asset.skeleton)
                if legs is None and look is None:
                    print("IK: no leg or head chain found by name", flush=True)
                    return False
                if legs is not None:
                    anim.stack.ik.plant_feet(legs, up=r.up)
                rig["look"] = anim.stack.ik.add_aim(look, [0.2, 0.4, 1.0]) if look is not None else None
            return True
        follow = not getattr(a, "fixed_camera", False)
        loops = [LoopMode.REPEAT, LoopMode.ONCE, LoopMode.PING_PONG]

        def zoom(f):
            r.camera.zoom = float(np.clip(r.camera.zoom * f, 0.2, 8.0))

        held = {glfw.KEY_LEFT, glfw.KEY_RIGHT, glfw.KEY_UP, glfw.KEY_DOWN, glfw.KEY_PAGE_UP, glfw.KEY_PAGE_DOWN}

        def on_key(win_, key, sc, action, mods):
            # a held key repeats the camera's moves only: held +, C or Space acted ~30 times a second
            # (the speed x1.5^30 in a second, a fade restarted every frame)
            if action != glfw.PRESS and not (action == glfw.REPEAT and key in held):
                return
            c = anim.controller
            if key == glfw.KEY_C:
                step = -1 if mods & glfw.MOD_SHIFT else 1
                anim.crossfade_to((anim.playlist.index + step) % len(anim.playlist.names), duration=FADE_SECONDS, frozen=state["frozen"])
            elif key == glfw.KEY_F:
                state["frozen"] = not state["frozen"]
            elif key == glfw.KEY_SPACE:
                c.toggle()                 # the character's control: every layer, the faded-from clip too
            elif key == glfw.KEY_R:
                c.reverse()
            elif key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
                c.faster()
            elif key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
                c.slower()
            elif key == glfw.KEY_L:
                t = c.time
                anim.loop = c.loop = loops[(loops.index(c.loop) + 1) % len(loops)]
                c.seek(t)
            elif key == glfw.KEY_HOME:
                c.seek(0.0)
            elif key == glfw.KEY_B:
                state["show"] = (state["show"] + 1) % 3
            elif key == glfw.KEY_M:
                anim.set_root_motion("keep" if anim.root_motion == "apply" else "apply")
            elif key == glfw.KEY_I:
                state["ik"] = not state["ik"] and ik_setup()
                anim.stack.ik.enabled = bool(state["ik"])
            elif key == glfw.KEY_A:
                if state["add"] is None:
                    state["add"] = anim.add_layer(add_clip.name, mode="additive", fade_in=0.3)
                else:
                    anim.remove_layer(state["add"], fade_out=0.3)
                    state["add"] = None
            elif key == glfw.KEY_H:
                state["help"] = not state["help"]
            elif key == glfw.KEY_P:
                state["shot"] = True               # taken after the next frame is drawn
            elif key == glfw.KEY_LEFT:
                r.camera.yaw -= 10
            elif key == glfw.KEY_RIGHT:
                r.camera.yaw += 10
            elif key == glfw.KEY_UP:
                r.camera.pitch = min(r.camera.pitch + 5, 85)
            elif key == glfw.KEY_DOWN:
                r.camera.pitch = max(r.camera.pitch - 5, -85)
            elif key == glfw.KEY_PAGE_UP:
                zoom(1.15)
            elif key == glfw.KEY_PAGE_DOWN:
                zoom(1 / 1.15)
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
        glfw.set_scroll_callback(win, lambda win_, dx, dy: zoom(1.15 ** dy))
        last = time.perf_counter()
        shown = None
        test_hook = os.environ.get("SKELANIM_VIEW_TEST", "") not in ("", "0")
        while not glfw.window_should_close(win):
            now = time.perf_counter()
            dt, last = min(now - last, 0.1), now
            if state["ik"] and rig.get("look") is not None:        # a target circling in front of the head
                tt = time.perf_counter()
                rt = anim.stack.root_transform[0].astype(np.float64)
                h = r.camera.hi - r.camera.lo
                size = float(np.max(h))
                local = np.array([np.sin(tt) * 0.6 * size, 0.85 * size, 0.8 * size]) if r.up == "Y" else \
                    np.array([np.sin(tt) * 0.6 * size, -0.8 * size, 0.85 * size])
                anim.stack.ik.set(rig["look"], target=rt[:3, :3] @ local + rt[:3, 3])
            fr = anim.update(dt)
            if fr.root is not None and follow:
                r.follow(fr.root[0])
            elif fr.root is None:
                r.follow(np.eye(4))
            extras = ([add_label] if state["add"] is not None else []) + (["IK"] if state["ik"] else [])
            fw, fh = glfw.get_framebuffer_size(win)
            vp = (max(fw, 1), max(fh, 1))
            ctx.screen.use()
            show = SHOW[state["show"]]
            r.draw(fr.skinning[0], fr.bones[0], show=show, viewport=vp,
                   morph_weights=None if fr.morph_weights is None else fr.morph_weights[0])
            line = status_line(anim, show, state["frozen"], extras)
            overlay.draw([line.removeprefix("skelanim | ").replace(" | ", "  |  ")], vp)
            if state["help"]:
                help_overlay.draw(HELP, vp, bottom=True, width=340)
            if state["shot"]:
                state["shot"] = False
                path = next_screenshot_path()
                save_screenshot(ctx, vp, path)
                print(f"saved {path}", flush=True)
            glfw.swap_buffers(win)
            if test_hook:     # tests read the camera from the title (SKELANIM_VIEW_TEST=1)
                line += f" | camera yaw {r.camera.yaw:.1f} pitch {r.camera.pitch:.1f} zoom {r.camera.zoom:.4f}"
            glfw.set_window_title(win, line)
            coarse = status_key(anim, show, state["frozen"], extras)
            if coarse != shown:
                print(line, flush=True)
                shown = coarse
            glfw.poll_events()
    finally:
        glfw.terminate()
