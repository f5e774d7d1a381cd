"""The viewer under Xvfb, driven with xdotool as a person would."""
import os
import shutil
import subprocess
import sys
import time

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
    time.sleep(1.0)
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
        time.sleep(0.3)
    pytest.fail("viewer window did not appear")


def _key(env, wid, *keys):
    subprocess.run(["xdotool", "key", "--window", wid, *keys], env=env, check=True)


def _wait_file(path, timeout=10):
    t_end = time.time() + timeout
    while time.time() < t_end and not path.exists():
        time.sleep(0.2)
    assert path.exists(), f"{path} was not written"
    time.sleep(0.2)
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def test_viewer_reacts_to_keys(display, tmp_path):
    env = dict(os.environ, DISPLAY=display)
    proc = subprocess.Popen([sys.executable, "-m", "skelanim.cli", "view", "--size", "320x240"], env=env,
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wid = _wait_window(env, proc)
        time.sleep(1.0)
        assert "clip idle" in _title(env, wid)
        subprocess.run(["xdotool", "key", "--window", wid, "c"], env=env, check=True)
        time.sleep(1.0)
        assert "clip walk" in _title(env, wid)          # C cross-faded to the next clip
        subprocess.run(["xdotool", "key", "--window", wid, "space"], env=env, check=True)
        time.sleep(0.5)
        t1 = _title(env, wid)
        time.sleep(0.7)
        t2 = _title(env, wid)
        assert "paused" in t1 and t1 == t2                # after Space the time stops
        subprocess.run(["xdotool", "key", "--window", wid, "b"], env=env, check=True)
        time.sleep(0.5)
        assert "| skin" in _title(env, wid)
        _key(env, wid, "shift+c")
        time.sleep(0.5)
        assert "clip idle" in _title(env, wid)          # Shift+C goes back to the previous clip
        _key(env, wid, "l")
        time.sleep(0.3)
        assert "| once |" in _title(env, wid)
        _key(env, wid, "f")
        time.sleep(0.3)
        assert "smooth fade" in _title(env, wid)
        assert "root motion off" in _title(env, wid)
        _key(env, wid, "m", "a")                         # root motion and the additive layer on
        time.sleep(0.5)
        assert "root motion on" in _title(env, wid) and "+lean" in _title(env, wid)
        _key(env, wid, "m", "a")
        time.sleep(0.5)
        assert "root motion off" in _title(env, wid) and "+lean" not in _title(env, wid)
        # the status line is drawn inside the window: P saves what the window shows
        _key(env, wid, "p")
        img = _wait_file(tmp_path / "skelanim-view-001.png")
        assert img.shape == (240, 320, 3)
        band, body = img[:16], img[40:]
        assert (band.min(-1) > 180).sum() > 100          # light text on the dark status band
        bg = body[2, 2]
        assert (np.abs(body - bg).sum(-1) > 60).mean() > 0.03   # the character is in the picture
        _key(env, wid, "h")                              # the help panel at the bottom
        time.sleep(0.5)
        _key(env, wid, "p")
        img2 = _wait_file(tmp_path / "skelanim-view-002.png")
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
