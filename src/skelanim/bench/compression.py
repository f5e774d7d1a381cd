"""Rows of compressed clips: sampling from packed streams, Crowd.update on them, memory per joint
per second, and compression time."""
from __future__ import annotations

import time

import numpy as np

from ..clip import ClipBank
from ..runtime import Pose
from ..playback import Crowd
from ..threads import get_threads
from .timing import _row, _thread_counts, _ROUNDS, _interleaved, _rows_threads, _Frames


def _walk_cases(asset):
    """(label, skeleton, clip, cm per unit) of the built-in walk and, when the shared assets are
    present, the first clip of cmu_01_01 (whose unit is 5.644 cm)."""
    cases = [("builtin", asset.skeleton, asset.clip("walk"), 100.0)]
    path = _shared_bvh()
    if path is not None:
        from ..offline.bvh import load_bvh
        a = load_bvh(path)
        cases.append((path.name, a.skeleton, a.clips[0], 5.644))
    return cases


def memory_rows(asset):
    """``memory``: bytes per joint per second of animation: a dense clip (float32 T, R, S at its fps),
    the same clip compressed (the CLPZ chunk as stored, every key, 0.01 cm at the default unit), and
    the in-memory state of sampling it (the packed sampler's tables and a 1000-character cursor), on
    the built-in walk and, when the shared assets are present, cmu_01_01. ozz's runtime format:
    79–167 B/joint/s on its samples."""
    from ..compress import CompressionSettings, compress_clip
    cases = _walk_cases(asset)
    rows = []
    for label, sk, c, unit in cases:
        cc, _ = compress_clip(sk, c, CompressionSettings(unit_cm=unit, refine=0))
        cc.sample(np.linspace(0, c.duration, 1000))
        state = cc._tables.nbytes() + cc._cursor.nbytes
        J, dur = sk.num_joints, max(c.duration, 1e-9)
        dense = c.translations.nbytes + c.rotations.nbytes + c.scales.nbytes
        for kind, nbytes in (("dense", dense), ("compressed", cc.nbytes()), ("sampler_state", state)):
            rows.append({"stage": "memory", "backend": "cpu", "skeleton": label, "characters": 1, "joints": J,
                         "vertices": 0, "kind": kind, "bytes": int(nbytes),
                         "bytes_per_joint_second": round(nbytes / (J * dur), 1), "threads": get_threads()})
    return rows


def compress_rows():
    """``compress``: seconds to compress cmu_01_01 with the README command's settings (0.01 cm, unit
    5.644 cm, the Xiao thresholds searched too, the three rotation packings tried), at one thread
    and at all, interleaved, medians of 5 after a warm-up (compile time excluded: the kernels are
    cached), when the shared assets are present (ACL 2.1: 0.17 s). ``cpu_seconds`` is the process
    CPU time of the median run. ``compress_acl_scope``: the same clip and budget within ACL's own
    scope, for an apples-to-apples figure: one rotation format (segment-largest: drop-w, ACL's, does
    not hold 0.01 cm on this clip within 24 bits), every frame kept, no threshold searched."""
    path = _shared_bvh()
    if path is None:
        return []
    from ..compress import CompressionSettings, compress_clip
    from ..offline.bvh import load_bvh
    a = load_bvh(path)
    readme = CompressionSettings.from_cli(None, 0.01, 5.644, a)
    acl = CompressionSettings(max_error_cm=0.01, unit_cm=5.644, quat_packing="segment_largest")
    rows = []
    for stage, st, scope in (("compress", readme, "readme: thresholds 0/0.05/0.2 searched, 3 packings"),
                             ("compress_acl_scope", acl, "acl: -t 0, segment_largest only")):
        cpu, size = {}, {}

        def run():
            c0 = time.process_time()
            cc, rep = compress_clip(a.skeleton, a.clips[0], st)
            cpu.setdefault(get_threads(), []).append(time.process_time() - c0)
            size[get_threads()] = rep["bytes"]

        for c, sec in _interleaved(run, _thread_counts(), rounds=5, budget_s=0, block=1).items():
            r = _row(stage, "cpu", 1, a.skeleton.num_joints, 0, sec, c)
            r.update(skeleton=path.name, seconds=round(sec, 3), cpu_seconds=round(float(np.median(cpu[c][1:])), 3),
                     bytes=size[c], max_error_cm=st.max_error_cm, scope=scope)
            rows.append(r)
    return rows


def compressed_rows(asset, ns):
    """Sampling a compressed clip straight from its packed streams vs the same clip dense, both at
    random times (key search included) and at advancing times (``_advancing``: a game's frames,
    the key cursors kept between calls) into caller-owned output arrays (as a game's pose buffer;
    ACL's figure writes into one too): every key kept, and with dropped keys (-t 0.5, cursor
    search), on the built-in walk and, when the shared assets are present, cmu_01_01. Medians of
    calls alternated between one thread and all (from 100 characters), as ``cpu_rows``; then
    ``crowd_update_compressed``."""
    from ..compress import CompressionSettings, compress_clip
    cases = _walk_cases(asset)
    rows = []
    for label, sk, c, unit in cases:
        full, _ = compress_clip(sk, c, CompressionSettings(unit_cm=unit, refine=0))
        keyed, _ = compress_clip(sk, c, CompressionSettings(unit_cm=unit, threshold_deg=0.5, budget_includes_keys=False,
                                                            refine=0))
        J = sk.num_joints
        bank = ClipBank([c])
        for n in ns:
            t = np.random.default_rng(n).uniform(0, c.duration, n)
            ids = np.zeros(n, np.int64)
            out = Pose(np.empty((n, J, 3), np.float32), np.empty((n, J, 4), np.float32), np.empty((n, J, 3), np.float32))
            # a game's frames: each character at its own phase, 1/60 s later every call (64
            # frames, cycled), the clips keeping each character's key cursor between calls
            frames = [np.ascontiguousarray((t + k / 60.0) % c.duration) for k in range(64)]
            step = _Frames(frames)
            for stage, fn in (("sample_dense_clip", lambda: bank.sample(ids, t, out=out)),
                              ("sample_compressed_clip", lambda: full.sample(t, out=out)),
                              ("sample_compressed_clip_t0.5", lambda: keyed.sample(t, out=out)),
                              ("sample_dense_clip_advancing", lambda: bank.sample(ids, step(), out=out)),
                              ("sample_compressed_clip_advancing", lambda: full.sample(step(), out=out)),
                              ("sample_compressed_clip_t0.5_advancing", lambda: keyed.sample(step(), out=out))):
                for r in _rows_threads(stage, n, J, 0, fn, _thread_counts() if n >= 100 else (1,)):
                    r["skeleton"] = label
                    rows.append(r)
            rows += _crowd_compressed_rows(label, sk, full, n)
    return rows


def _crowd_compressed_rows(label, sk, cc, n):
    """``crowd_update_compressed``: ``Crowd.update`` (1/60 s) of n characters playing one
    compressed clip at random phases, sampled from its packed streams (``streams`` True) and from
    frames decoded once (False, the default: the fused frame kernel), the two crowds alternated
    call by call: medians of wall and of the thread's CPU time."""
    from ..runtime import _kernels
    phase = np.random.default_rng(n + 1).uniform(0, cc.duration, n)
    crowds = {s: Crowd(sk, [cc], n, time=phase, streams=s) for s in (True, False)}
    for c in crowds.values():
        c.update(1 / 60)
    _kernels.wait()
    wall, cpu = {s: [] for s in crowds}, {s: [] for s in crowds}
    t_end = time.perf_counter() + 2 * _ROUNDS["budget_s"]
    while len(wall[True]) < _ROUNDS["rounds"] or (time.perf_counter() < t_end and len(wall[True]) < 500):
        for s, c in crowds.items():
            w0, c0 = time.perf_counter(), time.thread_time()
            c.update(1 / 60)
            cpu[s].append(time.thread_time() - c0)
            wall[s].append(time.perf_counter() - w0)
    rows = []
    for s in crowds:
        r = _row("crowd_update_compressed", "cpu", n, sk.num_joints, 0, float(np.median(wall[s])))
        r.update(skeleton=label, streams=s, default=not s,
                 cpu_ms=round(float(np.median(cpu[s])) * 1e3, 4))
        rows.append(r)
    return rows


def _shared_bvh():
    from pathlib import Path
    for cand in (Path.cwd() / "../shared/assets/bvh/cmu_01_01_forward_jumps.bvh",
                 Path(__file__).resolve().parents[3] / "../shared/assets/bvh/cmu_01_01_forward_jumps.bvh"):
        if cand.exists():
            return cand
    return None
