"""The viewer under Xvfb, driven with xdotool as a person would."""
import os
import shutil
import subprocess
import sys
import time

import pytest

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


def test_viewer_reacts_to_keys(display):
    env = dict(os.environ, DISPLAY=display)
    proc = subprocess.Popen([sys.executable, "-m", "skelanim.cli", "view", "--size", "320x240"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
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
