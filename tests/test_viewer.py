"""The viewer under Xvfb, driven with xdotool as a person would."""
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytestmark = pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                reason="Xvfb and xdotool are needed (apt-get install xvfb xdotool)")


@pytest.fixture
def display():
    num = 90 + os.getpid() % 50
    xvfb = subprocess.Popen(["Xvfb", f":{num}", "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    env = dict(os.environ, DISPLAY=f":{num}")
    t_end = time.time() + 20
    while subprocess.run(["xdotool", "getdisplaygeometry"], env=env, capture_output=True).returncode != 0:
        assert xvfb.poll() is None and time.time() < t_end, "Xvfb did not start"
        time.sleep(0.05)
    yield f":{num}"
    xvfb.kill()
    xvfb.wait()


def _title(env, wid):
    return subprocess.run(["xdotool", "getwindowname", wid], env=env, capture_output=True, text=True).stdout.strip()


def _wait_window(env, proc, timeout=60):
    t_end = time.time() + timeout
    while time.time() < t_end:
        r = subprocess.run(["xdotool", "search", "--name", "skelanim"], env=env, capture_output=True, text=True)
        if r.stdout.strip():
            return r.stdout.split()[0]
        if proc.poll() is not None:
            pytest.fail(f"viewer exited: {proc.stderr.read()}")
        time.sleep(0.1)
    pytest.fail("viewer window did not appear")


def _status(title):
    """The status line's fields (the window title mirrors it; SKELANIM_VIEW_TEST adds the camera)."""
    f = {}
    for k, pat in (("clip", r"clip (\S+)"), ("t", r"t (-?[\d.]+)s"), ("speed", r"speed ([+-][\d.]+)x"),
                   ("yaw", r"yaw (-?[\d.]+)"), ("pitch", r"pitch (-?[\d.]+)"), ("zoom", r"zoom ([\d.]+)")):
        m = re.search(pat, title)
        f[k] = (m.group(1) if k == "clip" else float(m.group(1))) if m else None
    f["title"] = title
    return f


def _wait(env, wid, pred, what, timeout=15):
    """Poll the window's status line until pred(status) holds (no fixed sleeps)."""
    t_end = time.time() + timeout
    st = None
    while time.time() < t_end:
        st = _status(_title(env, wid))
        if st["speed"] is not None and pred(st):
            return st
        time.sleep(0.03)
    pytest.fail(f"viewer: {what} did not show in the status line: {st and st['title']!r}")


def _key(env, wid, *keys):
    subprocess.run(["xdotool", "key", "--window", wid, *keys], env=env, check=True)


def _wait_file(path, timeout=10):
    t_end = time.time() + timeout
    while time.time() < t_end:
        if path.exists():
            try:
                return np.asarray(Image.open(path).convert("RGB")).astype(int)
            except OSError:        # (atomic writes: the name appears complete, but be safe)
                pass
        time.sleep(0.05)
    pytest.fail(f"{path} was not written")


def test_viewer_reacts_to_keys(display, tmp_path):
    import skelanim
    # the viewer runs in tmp_path (its screenshots land there): import the skelanim under test
    src = str(Path(skelanim.__file__).resolve().parents[1])
    env = dict(os.environ, DISPLAY=display, SKELANIM_VIEW_TEST="1",
               PYTHONPATH=os.pathsep.join([src] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    proc = subprocess.Popen([sys.executable, "-m", "skelanim.cli", "view", "--size", "320x240"], env=env,
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wid = _wait_window(env, proc)
        # the first frame may wait for kernels to compile on a cold cache, on a busy machine: minutes
        st = _wait(env, wid, lambda s: s["clip"] == "idle" and "playing" in s["title"], "the first clip playing",
                   timeout=180)
        cam0 = st
        _key(env, wid, "c")
        _wait(env, wid, lambda s: s["clip"] == "walk", "C: next clip")
        _key(env, wid, "space")
        t1 = _wait(env, wid, lambda s: "paused" in s["title"], "Space: paused")["t"]
        time.sleep(0.4)                                  # (an absence of change needs some time to pass)
        assert _status(_title(env, wid))["t"] == t1      # after Space the time stops
        _key(env, wid, "Home")
        _wait(env, wid, lambda s: s["t"] == 0.0, "Home: back to the start")
        speed = _status(_title(env, wid))["speed"]
        assert speed == 1.0
        _key(env, wid, "plus")
        fast = _wait(env, wid, lambda s: s["speed"] > speed, "+: faster")["speed"]
        _key(env, wid, "minus")
        _wait(env, wid, lambda s: abs(s["speed"] - speed) < 1e-6, "-: slower")
        _key(env, wid, "minus")
        _wait(env, wid, lambda s: 0 < s["speed"] < speed, "-: slower than the start")
        _key(env, wid, "plus", "r")
        _wait(env, wid, lambda s: s["speed"] == -speed, "R: reversed")
        _key(env, wid, "space")                          # play backwards from 0: wraps and runs down
        ts = []
        t_end = time.time() + 10
        while len(ts) < 6 and time.time() < t_end:
            t = _status(_title(env, wid))["t"]
            if not ts or t != ts[-1]:
                ts.append(t)
            time.sleep(0.05)
        steps = np.diff(ts[1:])
        assert (steps < 0).sum() > (steps > 0).sum(), f"time does not run backwards: {ts}"
        _key(env, wid, "r", "space")
        _wait(env, wid, lambda s: s["speed"] == speed and "paused" in s["title"], "R again, paused")
        # camera: arrows orbit (10° yaw, 5° pitch per press), PgUp/PgDn and the wheel zoom (x1.15)
        y0, p0, z0 = cam0["yaw"], cam0["pitch"], cam0["zoom"]
        assert None not in (y0, p0, z0), cam0["title"]
        _key(env, wid, "Left", "Left", "Up")
        _wait(env, wid, lambda s: (s["yaw"], s["pitch"]) == (y0 - 20, p0 + 5), "arrows: orbit")
        _key(env, wid, "Right", "Down")
        _wait(env, wid, lambda s: (s["yaw"], s["pitch"]) == (y0 - 10, p0), "arrows back")
        _key(env, wid, "Prior")
        _wait(env, wid, lambda s: abs(s["zoom"] - z0 * 1.15) < 1e-3, "PgUp: zoom in")
        _key(env, wid, "Next", "Next")
        _wait(env, wid, lambda s: abs(s["zoom"] - z0 / 1.15) < 1e-3, "PgDn: zoom out")
        subprocess.run(["xdotool", "click", "--window", wid, "4"], env=env, check=True)   # wheel up
        _wait(env, wid, lambda s: abs(s["zoom"] - z0) < 1e-3, "wheel: zoom in")
        # drag with the left button, 50 pixels to the right: the camera orbits by up to 0.4° per pixel
        # (the viewer reads the cursor when it handles the press, so the steps give it frames to do so)
        steps = [a for x in range(110, 151, 10) for a in ("sleep", "0.1", "mousemove", "--window", wid, str(x), "120")]
        subprocess.run(["xdotool", "mousemove", "--window", wid, "100", "120", "sleep", "0.1", "mousedown", "1",
                        *steps, "mouseup", "1"], env=env, check=True)
        _wait(env, wid, lambda s: y0 - 10 + 0.4 * 10 - 0.01 <= s["yaw"] <= y0 - 10 + 0.4 * 50 + 0.01, "drag: orbit")
        _key(env, wid, "b")
        _wait(env, wid, lambda s: "| skin" in s["title"], "B: skin only")
        _key(env, wid, "shift+c")
        _wait(env, wid, lambda s: s["clip"] == "idle", "Shift+C: previous clip")
        _key(env, wid, "l")
        _wait(env, wid, lambda s: "| once |" in s["title"], "L: loop mode once")
        _key(env, wid, "f")
        _wait(env, wid, lambda s: "smooth fade" in s["title"], "F: ordinary cross-fade")
        assert "root motion off" in _title(env, wid)
        _key(env, wid, "m", "a")                         # root motion and the additive layer on
        _wait(env, wid, lambda s: "root motion on" in s["title"] and "+lean" in s["title"], "M, A: root motion, layer")
        _key(env, wid, "m", "a")
        _wait(env, wid, lambda s: "root motion off" in s["title"] and "+lean" not in s["title"], "M, A again: off")
        _key(env, wid, "i")
        _wait(env, wid, lambda s: "| IK" in s["title"], "I: IK on")
        _key(env, wid, "i")
        _wait(env, wid, lambda s: "| IK" not in s["title"], "I: IK off")
        # the status line is drawn inside the window: P saves what the window shows
        _key(env, wid, "p")
        img = _wait_file(tmp_path / "skelanim-view-001.png")
        assert img.shape == (240, 320, 3)                # the --size given
        band, body = img[:16], img[40:]
        # light text on the dark status band: a ~70-character line of glyphs lights well over 100 pixels
        assert (band.min(-1) > 180).sum() > 100
        bg = body[2, 2]                                  # a corner: background, whatever its colour
        assert (np.abs(body - bg).sum(-1) > 60).mean() > 0.03   # the character is in the picture
        _key(env, wid, "h")                              # the help panel at the bottom
        _key(env, wid, "p")
        img2 = _wait_file(tmp_path / "skelanim-view-002.png")
        # the help panel: 13 lines of light text where there was none
        assert (img2[-60:].min(-1) > 180).sum() > (img[-60:].min(-1) > 180).sum() + 100
        # q closes the window on key press, so the release may find no window: don't check
        subprocess.run(["xdotool", "key", "--window", wid, "q"], env=env, stderr=subprocess.DEVNULL)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_view_without_display_says_so():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "view"], env=env, capture_output=True, text=True)
    assert r.returncode == 2 and "render" in r.stderr and "Traceback" not in r.stderr
