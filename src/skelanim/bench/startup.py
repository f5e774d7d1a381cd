"""Rows measured in fresh processes: cold and warm start of a crowd, the CLI's first commands."""
from __future__ import annotations

import time


from .timing import _row


_CROWD_START = """
import time, sys
t0 = time.perf_counter()
import numpy as np
import skelanim
from skelanim.bench import synthetic_skeleton, synthetic_clips
from skelanim.runtime import _kernels
sk = synthetic_skeleton()
clips = synthetic_clips(sk)
crowd = skelanim.Crowd(sk, clips, 1000, clip=np.arange(1000) % 2, time=np.linspace(0, 1, 1000))
crowd.crossfade_to(np.arange(1000) % 2 == 0, duration=1e9)
t1 = time.perf_counter()
crowd.update(1 / 60)
t2 = time.perf_counter()
crowd.update(1 / 60)
t3 = time.perf_counter()
_kernels.wait()
t4 = time.perf_counter()
crowd.update(1 / 60)
t5 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t1, t5 - t4)
"""


def cold_start_rows():
    """``cold_start`` / ``warm_start``: a fresh Python process that imports skelanim, builds a crowd
    (1000 characters, synthetic-67, half cross-fading) and updates it, first with an empty kernel
    cache (a new ``SKELANIM_CACHE_DIR``: every kernel the update takes is compiled), then again with
    the cache that run filled. ``ms_per_frame``: the first update (the NumPy path while the kernels
    load or compile in the background); ``numba_ready_ms``: from the first update until the compiled
    kernels are ready; ``process_ms`` / ``process_cpu_ms``: the whole process, start to exit, wall and
    user + system CPU; ``compiled_update_ms``: the first update on the compiled kernels."""
    import shutil
    import sys
    import tempfile
    cache = tempfile.mkdtemp(prefix="skelanim-cold-cache-")
    rows = []
    try:
        env = _child_env(SKELANIM_CACHE_DIR=cache)
        for stage in ("cold_start", "warm_start"):
            wall, cpu, out = _timed_process([sys.executable, "-c", _CROWD_START], env, timeout=1200)
            setup, first, second, ready, compiled = (float(x) for x in out.split())
            row = _row(stage, "cpu", 1000, 67, 0, first)
            row.update(skeleton="synthetic-67", import_setup_ms=round(setup * 1e3, 1),
                       second_update_ms=round(second * 1e3, 3), numba_ready_ms=round(ready * 1e3, 1),
                       compiled_update_ms=round(compiled * 1e3, 3), process_ms=round(wall * 1e3, 1),
                       process_cpu_ms=round(cpu * 1e3, 1), load_avg=_load_avg())
            rows.append(row)
    except Exception:
        return rows
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return rows


_FIRST_UPDATE = """
import sys, time
t0 = time.perf_counter()
import skelanim
from skelanim.runtime import _kernels
asset = skelanim.load(sys.argv[1] if len(sys.argv) > 1 else None)
crowd = skelanim.Crowd(asset.skeleton, asset.clips, n=1000)
t1 = time.perf_counter()
crowd.update(1 / 30)
t2 = time.perf_counter()
_kernels.wait()
print(t2 - t1, time.perf_counter() - t1, t1 - t0, asset.skeleton.num_joints)
"""


def _shared_asset(rel):
    """``../shared/assets/<rel>`` beside this checkout (or the current folder), or None."""
    from pathlib import Path
    for base in (Path(__file__).resolve().parents[3], Path.cwd()):
        p = base / ".." / "shared" / "assets" / rel
        if p.exists():
            return p.resolve()
    return None


def _child_env(**extra):
    """The environment of a measured child process: this skelanim first on PYTHONPATH."""
    import os
    from pathlib import Path
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def _timed_process(args, env, timeout=300):
    """Run ``args`` to its exit: (wall s, user + system CPU s of it and its children, stdout)."""
    import resource
    import subprocess
    u0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(args, env=env, check=True, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    u1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, u1.ru_utime - u0.ru_utime + u1.ru_stime - u0.ru_stime, r.stdout


def _load_avg():
    import os
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def startup_rows(quick=False):
    """Start-up, each a fresh process timed from start to exit (what a user waits for), median of 5
    runs (1 with ``quick``): ``ms_per_frame`` the median wall time, ``cpu_ms`` the median user +
    system CPU (robust to a busy machine), ``wall_min_ms``, ``load_avg`` (1-minute load average).

    ``startup_python`` (``python -c pass``) and ``startup_numpy`` (``import numpy``) are the floor
    under every command; ``startup_info`` is ``skelanim info`` on a small BVH (58 kB, 24 joints; the
    built-in character when the shared assets are missing), ``startup_info_glb`` on
    RobotExpressive (RobotExpressive_raylib.glb: 1.6 MB, 14 clips, 19 meshes; raylib's copy has no
    morph targets). ``first_crowd_update``: the first
    ``Crowd.update`` of 1000 built-in characters after ``import skelanim`` and load (the kernels
    load from the cache in the background meanwhile: ``numba_ready_ms`` says when they were ready;
    ``process_ms`` / ``process_cpu_ms`` the whole process)."""
    import statistics
    import sys
    env = _child_env()
    reps = 1 if quick else 5
    med = statistics.median

    def measure(stage, args, **fields):
        runs = [_timed_process(args, env) for _ in range(reps)]
        r = _row(stage, "cpu", 1, 0, 0, med(w for w, _, _ in runs))
        r.update(ns_per_joint=None, cpu_ms=round(med(c for _, c, _ in runs) * 1e3, 1),
                 wall_min_ms=round(min(w for w, _, _ in runs) * 1e3, 1), runs=reps, load_avg=_load_avg(), **fields)
        return r

    py = sys.executable
    rows = [measure("startup_python", [py, "-c", "pass"], skeleton=None),
            measure("startup_numpy", [py, "-c", "import numpy"], skeleton=None)]
    bvh = _shared_asset("bvh/pybvh_bvh_test1.bvh")
    rows.append(measure("startup_info", [py, "-m", "skelanim.cli", "info", str(bvh or "builtin")],
                        skeleton=bvh.name if bvh is not None else "builtin"))
    glb = _shared_asset("gltf/RobotExpressive_raylib.glb")
    if glb is not None:
        rows.append(measure("startup_info_glb", [py, "-m", "skelanim.cli", "info", str(glb)],
                            skeleton=glb.name, bytes=glb.stat().st_size))
    first = []
    for _ in range(reps):
        wall, cpu, out = _timed_process([py, "-c", _FIRST_UPDATE], env)
        first.append([float(x) for x in out.split()] + [wall, cpu])
    update, ready, load, J, wall, cpu = (med(col) for col in zip(*first))
    r = _row("first_crowd_update", "cpu", 1000, int(J), 0, update)
    r.update(skeleton="builtin", numba_ready_ms=round(ready * 1e3, 1), import_and_load_ms=round(load * 1e3, 1),
             process_ms=round(wall * 1e3, 1), process_cpu_ms=round(cpu * 1e3, 1), runs=reps, load_avg=_load_avg())
    rows.append(r)
    return rows
