"""``skelanim bench``: per-stage timings as a table or JSON rows.

``crowd_update`` is the whole per-frame API path of :class:`~skelanim.playback.Crowd`: time control,
sampling, cross-fades of half the crowd, local-to-world and skinning matrices.

Rows: stage, backend, characters, joints, vertices, ms_per_frame, ns_per_joint, ns_per_vertex.
Every number is the best of several repeats in this one run (min filters out scheduler noise).
"""
from __future__ import annotations

import json
import platform
import time

import numpy as np

from .clip import Clip, ClipBank
from .math import qnormalize
from .runtime import Pose, sample_frames, blend2, pose_to_world, skinning_matrices, skin_lbs
from .runtime.frame import sample_blend_world
from .playback import Crowd
from .synthetic import synthetic_skeleton, synthetic_clips  # noqa: F401  (skelanim.bench.synthetic_*, as before)
from .threads import get_threads, set_threads, thread_wait


def _best(fn, budget_s=0.25, min_reps=3, max_reps=2000):
    fn()  # warm up (JIT, caches)
    times = []
    t_end = time.perf_counter() + budget_s
    while len(times) < min_reps or (time.perf_counter() < t_end and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _row(stage, backend, n, J, V, sec, threads=None):
    ms = sec * 1e3
    return {"stage": stage, "backend": backend, "characters": n, "joints": J, "vertices": V,
            "ms_per_frame": round(ms, 4), "ns_per_joint": round(sec * 1e9 / (n * J), 2) if J else None,
            "ns_per_vertex": round(sec * 1e9 / (n * V), 2) if V else None,
            "threads": get_threads() if threads is None else threads}


def _thread_counts():
    """(1, all threads) — or (1,) on a one-core machine."""
    from .threads import _cores
    return (1,) if _cores() <= 1 else (1, _cores())


_ROUNDS = {"rounds": 7, "budget_s": 0.3}      # run(quick=True) lowers these

# issue 16's table: ozz-animation 0.16 / ACL 2.1 on this machine class, one thread, SSE2 builds,
# 1000 characters x 67 joints (skin: 100 x 8,404 vertices, ns/vertex; compressed: cmu_01_01, ns/joint;
# compress: seconds). Rows at those sizes carry "anchor", "anchor_value" and "ratio" (skelanim / anchor).
ANCHORS = {"sample": ("ozz 0.16", 15.5), "blend": ("ozz 0.16", 5.5), "blend_nlerp": ("ozz 0.16", 5.5),
           "local_to_world": ("ozz 0.16", 7.5), "frame": ("ozz 0.16", 44.3), "skin": ("ozz 0.16", 4.4),
           "sample_compressed_clip": ("ACL 2.1", 14.7), "compress": ("ACL 2.1", 0.17)}


def _anchor(r):
    a = ANCHORS.get(r["stage"])
    if a is None or r.get("backend") != "cpu":       # the anchors are one-thread CPU figures
        return r
    if r["stage"] == "skin":
        ok, v = r["characters"] == 100, r.get("ns_per_vertex")
    elif r["stage"] == "sample_compressed_clip":
        ok, v = r["characters"] == 1000 and str(r.get("skeleton", "")).startswith("cmu_01_01"), r.get("ns_per_joint")
    elif r["stage"] == "compress":
        ok, v = True, r.get("seconds")
    else:
        ok, v = r["characters"] == 1000 and r.get("skeleton") == "synthetic-67", r.get("ns_per_joint")
    if ok and v:
        r["anchor"], r["anchor_value"] = a
        r["ratio"] = round(v / a[1], 2)
    return r


def _interleaved(fn, counts, rounds=None, budget_s=None):
    """Median seconds of fn at each thread count, the counts alternating call by call in one run
    (so that load from other processes hits every count alike)."""
    rounds = rounds or _ROUNDS["rounds"]
    budget_s = _ROUNDS["budget_s"] if budget_s is None else budget_s
    prev = get_threads()
    try:
        for c in counts:                       # warm up (JIT of the threaded and serial kernels)
            set_threads(c)
            fn()
        times = {c: [] for c in counts}
        t_end = time.perf_counter() + budget_s * len(counts)
        while min(len(v) for v in times.values()) < rounds or (time.perf_counter() < t_end and len(times[counts[0]]) < 500):
            for c in counts:
                set_threads(c)
                t0 = time.perf_counter()
                fn()
                times[c].append(time.perf_counter() - t0)
    finally:
        set_threads(prev)
    return {c: float(np.median(v)) for c, v in times.items()}


def _rows_threads(stage, n, J, V, fn, counts):
    return [_row(stage, "cpu", n, J, V, sec, c) for c, sec in _interleaved(fn, counts).items()]


def cpu_rows(sk, clips, ns, label, mesh=None, skin=None):
    bank = ClipBank(clips[:2] if len(clips) >= 2 else clips * 2)
    J = sk.num_joints
    rows = []
    for n in ns:
        rng = np.random.default_rng(n)
        ids_a = np.zeros(n, np.int64)
        ids_b = np.ones(n, np.int64)
        ta = rng.uniform(0, bank.durations[0], n)
        tb = rng.uniform(0, bank.durations[1], n)
        f = rng.uniform(0, 1, n).astype(np.float32)
        ca = bank.frame_coords(ids_a, ta)
        cb = bank.frame_coords(ids_b, tb)
        A = bank.sample(ids_a, ta)
        B = bank.sample(ids_b, tb)
        out = bank.sample(ids_a, ta)
        world = np.empty((n, J, 4, 4), np.float32)
        arrs = (bank.translations, bank.rotations, bank.scales)

        def sample():
            sample_frames(*arrs, *ca, out=out)

        def frame():
            sample_blend_world(sk, bank, ca, cb, f, out_pose=out, out_world=world)

        counts = _thread_counts() if n >= 100 else (1,)
        rows += _rows_threads("sample", n, J, 0, sample, counts)
        rows += _rows_threads("blend", n, J, 0, lambda: blend2(A, B, f, out=out), counts)
        rows += _rows_threads("blend_nlerp", n, J, 0, lambda: blend2(A, B, f, out=out, rotation="nlerp"), counts)
        rows += _rows_threads("local_to_world", n, J, 0, lambda: pose_to_world(sk, out, out=world), counts)
        rows += _rows_threads("frame", n, J, 0, frame, counts)
        crowd = Crowd(sk, clips, n, clip=np.arange(n) % len(clips), time=ta)
        crowd.crossfade_to(np.arange(n) % 2 == 0, duration=1e9)     # half the crowd stays mid-fade
        rows += _rows_threads("crowd_update", n, J, 0, lambda: crowd.update(1 / 60), counts)
        if mesh is not None and n <= 100:
            rows += skin_rows(sk, world, mesh, skin)
    for r in rows:
        r["skeleton"] = label
    return rows


def skin_rows(sk, world, mesh, skin):
    """``skin`` (linear blend) and ``skin_dqs`` (dual quaternion) of the mesh for the characters of
    ``world`` (N, J, 4, 4), positions and normals into ``out=`` arrays, at 1 and all threads.
    ``influences``: the mean count of non-zero weights per vertex (the kernels skip the zero ones),
    ``influence_slots``: K of the (V, K) joints / weights."""
    from .runtime import skin_dqs
    n, V = world.shape[0], mesh.num_vertices
    mats = skinning_matrices(sk, world)
    op, on = np.empty((n, V, 3), np.float32), np.empty((n, V, 3), np.float32)
    nrm = mesh.normals if mesh.normals is not None else np.tile(np.float32([0, 0, 1]), (V, 1))
    real = round(float((np.asarray(skin.weights) != 0).sum(1).mean()), 2)
    rows = _rows_threads("skin", n, sk.num_joints, V,
                         lambda: skin_lbs(mats, mesh.positions, skin.joints, skin.weights, nrm, out=op, out_normals=on),
                         _thread_counts())
    rows += _rows_threads("skin_dqs", n, sk.num_joints, V,
                          lambda: skin_dqs(mats, mesh.positions, skin.joints, skin.weights, nrm, out=op, out_normals=on),
                          _thread_counts())
    for r in rows:
        r.update(normals=True, influences=real, influence_slots=int(np.shape(skin.weights)[1]))
    return rows


def run(backend="cpu", quick=False):
    from .builtin import character
    _ROUNDS.update(rounds=3, budget_s=0.05) if quick else _ROUNDS.update(rounds=7, budget_s=0.3)
    ch = character()
    rows = cold_start_rows() if not quick else []
    ns = (1, 100) if quick else (1, 100, 1000)
    if backend in ("cpu", "all"):
        rows += cpu_rows(ch.skeleton, ch.clips[1:3], ns, "builtin", ch.meshes[0], ch.skins[0])
        sk67 = synthetic_skeleton()
        rows += cpu_rows(sk67, synthetic_clips(sk67), ns, "synthetic-67")
        rows += key_search_rows(sk67, ns)
        rows += morph_rows(ch, ns)
        rows += compressed_rows(ch, ns)
        rows += layer_rows(ch, ns)
        rows += io_rows(quick)
        rows += startup_rows(quick)
        rows += dataset_fk_rows(quick)
        rows += memory_rows(ch)
        if not quick:
            rows += compress_rows()
    if backend in ("gpu", "all"):
        from .gpu.bench import gpu_rows
        from .builtin import character
        rows += gpu_rows(_row, quick=quick, compressed_case=_walk_cases(character())[-1])
    wait = thread_wait()
    for r in rows:                  # how the idle threads of the multi-threaded rows waited (threads.py)
        if (r.get("threads") or 1) > 1:
            r["thread_wait"] = wait
    return [_anchor(r) for r in rows]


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


def _walk_cases(asset):
    """(label, skeleton, clip, cm per unit) of the built-in walk and, when the shared assets are
    present, the first clip of cmu_01_01 (whose unit is 5.644 cm)."""
    cases = [("builtin", asset.skeleton, asset.clip("walk"), 100.0)]
    path = _shared_bvh()
    if path is not None:
        from .offline.bvh import load_bvh
        a = load_bvh(path)
        cases.append((path.name, a.skeleton, a.clips[0], 5.644))
    return cases


def memory_rows(asset):
    """``memory``: bytes per joint per second of animation: a dense clip (float32 T, R, S at its fps),
    the same clip compressed (the CLPZ chunk as stored, every key, 0.01 cm at the default unit), and
    the in-memory state of sampling it (the packed sampler's tables and a 1000-character cursor), on
    the built-in walk and, when the shared assets are present, cmu_01_01. ozz's runtime format:
    79–167 B/joint/s on its samples."""
    from .compress import CompressionSettings, compress_clip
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
    5.644 cm, the Xiao thresholds searched too), at one thread and at all, interleaved, medians of
    3 after a warm-up (compile time excluded: the kernels are cached), when the shared assets are
    present (ACL 2.1: 0.17 s). ``cpu_seconds`` is the process CPU time of the median run."""
    path = _shared_bvh()
    if path is None:
        return []
    from .compress import CompressionSettings, compress_clip
    from .offline.bvh import load_bvh
    a = load_bvh(path)
    st = CompressionSettings.from_cli(None, 0.01, 5.644, a)
    cpu = {}

    def run():
        c0 = time.process_time()
        compress_clip(a.skeleton, a.clips[0], st)
        cpu.setdefault(get_threads(), []).append(time.process_time() - c0)

    rows = []
    for c, sec in _interleaved(run, _thread_counts(), rounds=3, budget_s=0).items():
        r = _row("compress", "cpu", 1, a.skeleton.num_joints, 0, sec, c)
        r.update(skeleton=path.name, seconds=round(sec, 3), cpu_seconds=round(float(np.median(cpu[c][1:])), 3))
        rows.append(r)
    return rows


def key_search_rows(sk, ns, frames=240):
    """Sampling at random times, key search included (``ClipBank.sample``): a dense uniform clip
    (direct index) vs the same keys at non-uniform times with steps (binary search per character)."""
    uni = synthetic_clips(sk, n_clips=1, frames=frames)[0]
    gaps = np.random.default_rng(2).uniform(0.2, 1.8, frames - 1) / uni.fps
    gaps[::17] = 0.0                                   # some steps (two keys at one time)
    keyed = Clip("keyed", uni.fps, uni.translations, uni.rotations, uni.scales,
                 times=np.concatenate([[0.0], np.cumsum(gaps)]))
    rows = []
    for n in ns:
        for stage, clip in (("sample_uniform_keys", uni), ("sample_nonuniform_keys", keyed)):
            bank = ClipBank([clip])
            ids = np.zeros(n, np.int64)
            t = np.random.default_rng(n).uniform(0, clip.duration, n)
            out = bank.sample(ids, t)
            r = _row(stage, "cpu", n, sk.num_joints, 0, _best(lambda: bank.sample(ids, t, out=out)))
            r["skeleton"] = "synthetic-67"
            r["keys"] = frames
            rows.append(r)
    return rows


def morph_rows(asset, ns, targets=8):
    """Morph targets before skinning on the built-in skin (8,404 vertices) with ``targets`` dense
    synthetic targets, every weight non-zero, positions and normals into ``out=`` arrays: ``morph``
    (p + Σ w·Δp, normals too) and ``morph+skin`` (then LBS, one fused pass: ``morph_skin_lbs``), at
    up to 100 characters, at 1 and all threads."""
    from .asset import Mesh
    from .runtime.morph import layout, apply_morphs, morph_skin_lbs
    mesh, skin = asset.meshes[0], asset.skins[0]
    rng = np.random.default_rng(3)
    V = mesh.num_vertices
    m = Mesh("m", mesh.positions, mesh.triangles, mesh.normals, morph_targets=rng.normal(0, 0.01, (targets, V, 3)),
             morph_normals=rng.normal(0, 0.1, (targets, V, 3)))
    lay = layout([m], [0], targets)
    sk = asset.skeleton
    J = sk.num_joints
    rows = []
    for n in (x for x in ns if x <= 100):
        w = rng.uniform(0.1, 1, (n, targets)).astype(np.float32)
        mats = skinning_matrices(sk, pose_to_world(sk, asset.clip("walk").sample(np.linspace(0, 1, n))))
        op, on = np.empty((n, V, 3), np.float32), np.empty((n, V, 3), np.float32)
        counts = _thread_counts() if n >= 100 else (1,)
        for stage, fn in (("morph", lambda: apply_morphs(m.positions, m.normals, lay, w, out=op, out_normals=on)),
                          ("morph+skin", lambda: morph_skin_lbs(mats, m.positions, m.normals, lay, w, skin.joints,
                                                                skin.weights, out=op, out_normals=on))):
            for r in _rows_threads(stage, n, J, V, fn, counts):
                r["skeleton"] = "builtin"
                r["morph_targets"] = targets
                rows.append(r)
    return rows


def layer_rows(asset, ns):
    """The layer model on the built-in character: ``crowd_update_additive`` (walk + an additive
    spine-sway layer at weight 0.5), ``crowd_update_ik`` (both feet planted by two-bone IK with foot
    locking, plus a spine2 → neck → head look-at), and ``ik_two_bone`` / ``ik_aim`` alone (one leg,
    one head; world matrices in, local corrections out)."""
    from .builtin import lean_clip
    from .runtime.additive import make_additive
    from .runtime.ik import two_bone_ik, aim_ik
    sk = asset.skeleton
    lean = make_additive(lean_clip(sk), name="lean")
    clips = list(asset.clips) + [lean]
    walk = asset.clips.index(asset.clip("walk"))
    J = sk.num_joints
    rows = []
    for n in ns:
        t = np.random.default_rng(n).uniform(0, 1, n)
        add = Crowd(sk, clips, n, clip=walk, time=t)
        add.add_layer("lean", mode="additive", weight=0.5, time=t)
        rows.append(_row("crowd_update_additive", "cpu", n, J, 0, _best(lambda: add.update(1 / 60))))
        ik = Crowd(sk, asset.clips, n, clip=walk, time=t)
        ik.ik.plant_feet([("thigh_l", "shin_l", "foot_l"), ("thigh_r", "shin_r", "foot_r")])
        look = ik.ik.add_aim(["spine2", "neck", "head"], [0.2, 0.4, 1.0])
        ik.ik.set(look, target=np.tile([0.5, 1.6, 2.0], (n, 1)))
        rows.append(_row("crowd_update_ik", "cpu", n, J, 0, _best(lambda: ik.update(1 / 60))))
        w = ik.update(1 / 60).world.copy()
        tgt = w[:, sk.index("foot_l"), :3, 3] + [0.0, 0.05, 0.05]
        ids = [sk.index(x) for x in ("thigh_l", "shin_l", "foot_l")]
        rows.append(_row("ik_two_bone", "cpu", n, J, 0, _best(lambda: two_bone_ik(w, *ids, tgt, (0, 0, 1.0)))))
        rows.append(_row("ik_aim", "cpu", n, J, 0, _best(lambda: aim_ik(w, sk.index("head"), tgt))))
    for r in rows:
        r["skeleton"] = "builtin"
    return rows


def compressed_rows(asset, ns):
    """Sampling a compressed clip straight from its packed streams vs the same clip dense, both at
    random times (key search included) and at advancing times (``_advancing``: a game's frames,
    the key cursors kept between calls) into caller-owned output arrays (as a game's pose buffer;
    ACL's figure writes into one too): every key kept, and with dropped keys (-t 0.5, cursor
    search), on the built-in walk and, when the shared assets are present, cmu_01_01. Medians of
    calls alternated between one thread and all (from 100 characters), as ``cpu_rows``; then
    ``crowd_update_compressed``."""
    from .compress import CompressionSettings, compress_clip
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


class _Frames:
    """The next of a cycle of time arrays, one per call."""

    def __init__(self, frames):
        self.frames, self.k = frames, 0

    def __call__(self):
        self.k = (self.k + 1) % len(self.frames)
        return self.frames[self.k]


def _crowd_compressed_rows(label, sk, cc, n):
    """``crowd_update_compressed``: ``Crowd.update`` (1/60 s) of n characters playing one
    compressed clip at random phases, sampled from its packed streams (``streams`` True) and from
    frames decoded once (False, the default: the fused frame kernel), the two crowds alternated
    call by call: medians of wall and of the thread's CPU time."""
    from .runtime import _kernels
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
                 Path(__file__).resolve().parents[2] / "../shared/assets/bvh/cmu_01_01_forward_jumps.bvh"):
        if cand.exists():
            return cand
    return None


def io_rows(quick=False):
    """Import / convert / package-open times on a real BVH when the shared assets are present."""
    from pathlib import Path
    rows = []
    cand = _shared_bvh()
    if cand is None:
        return rows
    try:
        from .offline.bvh import load_bvh
        from .package.assets import save_package, load_package
    except ImportError:
        return rows
    import tempfile
    asset = load_bvh(cand)
    J = asset.skeleton.num_joints
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "x.spu"
        rows.append(_row("import_bvh", "cpu", 1, J, 0, _best(lambda: load_bvh(cand), budget_s=0.5, min_reps=2)))
        rows.append(_row("convert_bvh", "cpu", 1, J, 0,
                         _best(lambda: save_package(load_bvh(cand), out), budget_s=0.5, min_reps=2)))
        from .package import Package
        from .builtin import character
        small = Path(d) / "small.spu"
        save_package(character(), small)

        def open_toc(p):
            with Package.open(p):
                pass
        rows.append(_row("open_package_toc", "cpu", 1, J, 0, _best(lambda: open_toc(out), budget_s=0.3)))
        rows.append(_row("load_package", "cpu", 1, J, 0, _best(lambda: load_package(out), budget_s=0.3)))
        rows.append(_row("open_package_toc", "cpu", 1, 22, 0, _best(lambda: open_toc(small), budget_s=0.3)))
        rows.append(_row("load_package", "cpu", 1, 22, 0, _best(lambda: load_package(small), budget_s=0.3)))
        sizes = {cand.name: out.stat().st_size, "builtin": small.stat().st_size}
    for r in rows:
        r["skeleton"] = cand.name if r["joints"] == J else "builtin"
        r["ns_per_joint"] = None          # a whole file read or written: per joint it means nothing
        if r["stage"] in ("open_package_toc", "load_package"):
            r["bytes"] = sizes[r["skeleton"]]
    glb = cand.parent.parent / "gltf" / "RobotExpressive_raylib.glb"      # start-up of a 1.6 MB GLB (issue 10)
    if glb.exists():
        from .offline.gltf import load_gltf
        g = load_gltf(glb)
        r = _row("import_gltf", "cpu", 1, g.skeleton.num_joints, sum(m.num_vertices for m in g.meshes),
                 _best(lambda: load_gltf(glb), budget_s=0.5, min_reps=2))
        r["skeleton"], r["bytes"] = glb.name, glb.stat().st_size
        r["ns_per_joint"] = r["ns_per_vertex"] = None
        rows.append(r)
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
    for base in (Path(__file__).resolve().parents[2], Path.cwd()):
        p = base / ".." / "shared" / "assets" / rel
        if p.exists():
            return p.resolve()
    return None


def _child_env(**extra):
    """The environment of a measured child process: this skelanim first on PYTHONPATH."""
    import os
    from pathlib import Path
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[1])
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
    RobotExpressive (1.6 MB GLB, 14 clips, morph targets). ``first_crowd_update``: the first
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


def dataset_fk_rows(quick=False):
    """FK over a padded dataset batch (clips, frames, joints): skelanim's NumPy reference, the Numba
    kernel, and skelanim.tensor on torch CPU (and CUDA when present, synchronized), float32.
    ``characters`` = frames in the batch; ``frames_per_s`` = frames / time. The batch is the real
    cmu_01_01 clip cut into 8 clips when the shared assets are present, else synthetic-67."""
    from .runtime import Pose
    src = _shared_bvh()
    if src is not None:
        from .offline.bvh import load_bvh
        a = load_bvh(src)
        sk, c = a.skeleton, a.clip()
        label = "cmu_01_01"
    else:
        sk = synthetic_skeleton()
        c = synthetic_clips(sk, 1, 2752)[0]
        label = "synthetic-67"
    C, F = (2, 120) if quick else (8, 340)
    n = C * F
    T = c.translations[:n].reshape(C, F, -1, 3)
    R = c.rotations[:n].reshape(C, F, -1, 4)
    S = c.scales[:n].reshape(C, F, -1, 3)
    pose = Pose(T, R, S)
    J = sk.num_joints
    rows = []

    def add(backend, sec):
        r = _row("dataset_fk", backend, n, J, 0, sec)
        r["frames_per_s"] = round(n / sec)
        r["source"] = f"{label}, {C} clips x {F} frames"
        rows.append(r)

    add("numba", _best(lambda: pose_to_world(sk, pose)))
    add("numpy", _best(lambda: pose_to_world(sk, pose, backend="numpy")))
    try:
        import torch
        from . import tensor as st
    except Exception:
        return rows
    devs = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)                   # one thread, as the Numba kernel
    try:
        _torch_fk_rows(torch, st, sk, T, R, S, devs, add)
    finally:
        torch.set_num_threads(threads)
    return rows


def _torch_fk_rows(torch, st, sk, T, R, S, devs, add):
    for dev in devs:
        tT, tR, tS = (torch.as_tensor(x, device=dev) for x in (T, R, S))

        def run_fk():
            with torch.no_grad():
                st.fk(sk, tR, tT, tS)
            if dev == "cuda":
                torch.cuda.synchronize()
        add(f"torch-{dev}", _best(run_fk))

        def run_grad():
            r = tR.clone().requires_grad_(True)
            st.fk_positions(sk, r, tT, tS).sum().backward()
            if dev == "cuda":
                torch.cuda.synchronize()
        add(f"torch-{dev}+grad", _best(run_grad))


def machine() -> str:
    try:
        import cpuinfo
        name = cpuinfo.get_cpu_info().get("brand_raw", platform.processor())
    except Exception:
        name = platform.processor() or platform.machine()
    return f"{name}, Python {platform.python_version()}, NumPy {np.__version__}, thread wait {thread_wait()}"


def format_table(rows) -> str:
    """The rows as a Markdown table; a memory row shows its kind and bytes per joint per second."""
    cols = ["stage", "backend", "skeleton", "characters", "joints", "vertices", "threads", "ms_per_frame",
            "ns_per_joint", "ns_per_vertex", "bytes_per_joint_second"]
    cells = [[("" if r.get(c) is None else str(r.get(c, ""))) for c in cols] for r in rows]
    for x, r in zip(cells, rows):
        if r.get("kind"):
            x[0] += f" ({r['kind']})"
    w = [max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(cols)]
    line = lambda xs: "| " + " | ".join(x.ljust(w[i]) for i, x in enumerate(xs)) + " |"
    return "\n".join([line(cols), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(x) for x in cells])


def to_json(rows) -> str:
    return json.dumps(rows, indent=1)
