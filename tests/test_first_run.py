"""The README's first command, literally, in a fresh virtual environment on a clean copy of the repo.

No ``--system-site-packages``: every dependency is installed into the empty venv by pip (from its
cache or local wheels when the machine has them, so the test takes tens of seconds, not minutes). Then the
package is reinstalled and a crowd is updated: the Numba kernels must come from the on-disk cache
written by the first run (no compilation after a reinstall). Marked ``first_run`` (runs by default
and in CI; ``-m "not first_run"`` skips it locally).
"""
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.first_run

CHECK_CACHE = r"""
import numpy as np, skelanim
from skelanim.runtime import _kernels
a = skelanim.load(None)
c = skelanim.Crowd(a.skeleton, a.clips, 10)
c.update(1 / 30)
assert _kernels.wait()
c.update(1 / 30)
m, s = a.merged_skin()
skelanim.skin_lbs(c.evaluate().skinning, m.positions, s.joints, s.weights)
from skelanim import _jit
ks = _jit.registered("skelanim.")      # every kernel this process used (single- or multi-threaded)
hits = sum(sum(f.stats.cache_hits.values()) for f in ks)
misses = sum(sum(f.stats.cache_misses.values()) for f in ks)
print("CACHE", hits, misses)
"""


def _readme_first_command():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    line = block.splitlines()[0]
    return line.split("#")[0].strip()


def _clean_copy(dst):
    try:
        files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                               cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: cannot make a clean copy")
    for f in filter(None, files):
        src = ROOT / f.decode()
        if src.is_file():
            (dst / f.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f.decode())


def _fresh_venv(venv):
    """An empty venv. Seeding pip into it (ensurepip) takes 5-15 s here, so when this Python's pip
    can drive another interpreter (``pip --python``, pip >= 22.3) the venv gets a ``pip`` script that
    runs this pip against the venv's interpreter: what it installs still lands in the empty venv."""
    ver = subprocess.run([sys.executable, "-m", "pip", "--version"], capture_output=True, text=True).stdout.split()
    major, minor = (int(x) for x in (ver[1].split(".") + ["0"])[:2]) if len(ver) > 1 else (0, 0)
    if (major, minor) < (22, 3):
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        return
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    pip = venv / "bin" / "pip"
    pip.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m pip --python "{venv / "bin" / "python"}" "$@"\n')
    pip.chmod(0o755)


def test_readme_first_command_in_fresh_venv(tmp_path):
    cmd = _readme_first_command()
    assert cmd == "pip install -e . && skelanim demo", cmd
    repo = tmp_path / "repo"
    repo.mkdir()
    _clean_copy(repo)
    assert not list(repo.rglob("__pycache__")) and not list(repo.rglob("*.egg-info"))
    venv = tmp_path / "venv"
    t = {}
    t0 = time.perf_counter()
    _fresh_venv(venv)
    t["venv"] = time.perf_counter() - t0
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    t0 = time.perf_counter()
    r = subprocess.run(["bash", "-c", cmd], cwd=repo, env=env, capture_output=True, text=True, timeout=900)
    t["install_and_demo"] = time.perf_counter() - t0
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    out = repo / "skelanim-demo.mp4"
    assert out.stat().st_size > 10_000
    assert "wrote" in r.stderr and str(out) in r.stderr
    # the installed package is the copy's, not the checkout's
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import skelanim; print(skelanim.__file__)"],
                           env=env, capture_output=True, text=True, cwd=tmp_path).stdout.strip()
    assert where.startswith(str(repo)), where
    # every kernel signature once (the demo may not use them all), then reinstall: all load from the cache
    r = subprocess.run([str(venv / "bin" / "python"), "-c", CHECK_CACHE], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    t0 = time.perf_counter()
    r = subprocess.run(["bash", "-c", "pip install -q -e ."], cwd=repo, env=env, capture_output=True, text=True)
    t["reinstall"] = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run([str(venv / "bin" / "python"), "-c", CHECK_CACHE], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    hits, misses = map(int, r.stdout.split("CACHE")[1].split())
    assert hits >= 4 and misses == 0, r.stdout
    print("first-run timings (s):", {k: round(v, 1) for k, v in t.items()})
