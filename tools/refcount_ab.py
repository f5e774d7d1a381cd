"""A/B timing of the runtime kernels: this checkout's skelanim against a copy of an older one,
in one process, calls alternated (old block, new block, ...), on the bench's own inputs.

    git archive <old-commit> src/skelanim | tar -x -C /tmp/old && mv /tmp/old/src/skelanim /tmp/old/skelanim_old
    PYTHONPATH=src python tools/refcount_ab.py /tmp/old [stage ...]

Prints per stage and thread count the medians of time.thread_time() and of wall time (ms per
call) for old and new, and whether the outputs are bit-identical (np.array_equal)."""
import importlib
import os
import sys
import time

import numpy as np

sys.path.insert(0, sys.argv[1])
STAGES = sys.argv[2:] or ["sample", "blend", "blend_nlerp", "local_to_world", "frame", "crowd_update", "skin",
                          "sample_compressed_clip"]
THREADS = tuple(int(x) for x in os.environ.get('AB_THREADS', '1,2').split(','))
OLD, NEW = importlib.import_module("skelanim_old"), importlib.import_module("skelanim")


def M(P, name):
    return importlib.import_module(P.__name__ + "." + name)


_CACHE = {}


def cases(P, stage):
    syn = M(P, "synthetic")
    rt = M(P, "runtime")
    clipm = M(P, "clip")
    n = 100 if stage == "skin" else 1000
    if stage in ("sample", "blend", "blend_nlerp", "local_to_world", "frame", "crowd_update"):
        sk = syn.synthetic_skeleton()
        clips = syn.synthetic_clips(sk)
        bank = clipm.ClipBank(clips[:2])
        J = sk.num_joints
        rng = np.random.default_rng(n)
        ids_a, ids_b = np.zeros(n, np.int64), np.ones(n, np.int64)
        ta = rng.uniform(0, bank.durations[0], n)
        tb = rng.uniform(0, bank.durations[1], n)
        f = rng.uniform(0, 1, n).astype(np.float32)
        ca, cb = bank.frame_coords(ids_a, ta), bank.frame_coords(ids_b, tb)
        A, B, out = bank.sample(ids_a, ta), bank.sample(ids_b, tb), bank.sample(ids_a, ta)
        world = np.zeros((n, J, 4, 4), np.float32)
        arrs = (bank.translations, bank.rotations, bank.scales)
        res = lambda: (out.translations, out.rotations, out.scales, world)
        UNITS[stage] = (n * J, "joint")
        if stage == "sample":
            return lambda: rt.sample_frames(*arrs, *ca, out=out), res
        if stage == "blend":
            return lambda: rt.blend2(A, B, f, out=out), res
        if stage == "blend_nlerp":
            return lambda: rt.blend2(A, B, f, out=out, rotation="nlerp"), res
        if stage == "local_to_world":
            return lambda: rt.pose_to_world(sk, A, out=world), res
        if stage == "frame":
            fr = M(P, "runtime.frame")
            return lambda: fr.sample_blend_world(sk, bank, ca, cb, f, out_pose=out, out_world=world), res
        if stage == "crowd_update":
            crowd = M(P, "playback").Crowd(sk, clips, n, clip=np.arange(n) % len(clips), time=ta)
            crowd.crossfade_to(np.arange(n) % 2 == 0, duration=1e9)
            st = {}

            def run():
                st["r"] = crowd.update(0.0)        # dt 0: the same frame every call (comparable outputs)
            return run, lambda: (st["r"].world,)
    if stage == "skin":
        ch = M(P, "builtin").character()
        sk, mesh, skin = ch.skeleton, ch.meshes[0], ch.skins[0]
        bank = clipm.ClipBank(ch.clips[1:3])
        ta = np.random.default_rng(n).uniform(0, bank.durations[0], n)
        pose = bank.sample(np.zeros(n, np.int64), ta)
        mats = rt.skinning_matrices(sk, rt.pose_to_world(sk, pose))
        V = mesh.num_vertices
        UNITS[stage] = (n * V, "vertex")
        op, on = np.empty((n, V, 3), np.float32), np.empty((n, V, 3), np.float32)
        nrm = mesh.normals
        return (lambda: rt.skin_lbs(mats, mesh.positions, skin.joints, skin.weights, nrm, out=op, out_normals=on),
                lambda: (op, on))
    if stage == "sample_compressed_clip":
        comp = M(P, "compress")
        bvh = M(P, "offline.bvh")
        a = bvh.load_bvh("/work/shared/assets/bvh/cmu_01_01_forward_jumps.bvh")
        sk, c = a.skeleton, a.clips[0]
        full, _ = comp.compress_clip(sk, c, comp.CompressionSettings(unit_cm=5.644, refine=0))
        J = sk.num_joints
        t = np.random.default_rng(n).uniform(0, c.duration, n)
        out = rt.Pose(np.zeros((n, J, 3), np.float32), np.zeros((n, J, 4), np.float32), np.zeros((n, J, 3), np.float32))
        UNITS[stage] = (n * J, "joint")
        return lambda: full.sample(t, out=out), lambda: (out.translations, out.rotations, out.scales)
    raise SystemExit(f"unknown stage {stage}")


UNITS = {}


def measure(stage, rounds=int(os.environ.get('AB_ROUNDS', 25)), block=4):
    fo, ro = cases(OLD, stage)
    fn, rn = cases(NEW, stage)
    res = {}
    for threads in THREADS:
        for P in (OLD, NEW):
            M(P, "threads").set_threads(threads)
        fo(); fn()
        same = all(np.array_equal(a, b) for a, b in zip(ro(), rn()))
        cpu = {"old": [], "new": []}
        wall = {"old": [], "new": []}
        for _ in range(rounds):
            for key, fx in (("old", fo), ("new", fn)):
                fx()
                for _ in range(block):
                    w0, c0 = time.perf_counter(), time.thread_time()
                    fx()
                    cpu[key].append(time.thread_time() - c0)
                    wall[key].append(time.perf_counter() - w0)
        res[threads] = {k: (np.median(cpu[k]) * 1e3, np.median(wall[k]) * 1e3) for k in cpu}
        res[threads]["same"] = same
    return res


if __name__ == "__main__":
    print(f"load {os.getloadavg()[0]:.2f}", flush=True)
    print(f"{'stage':24s} thr  old cpu/wall ms    new cpu/wall ms   new/old(wall) bit-identical")
    summary = {}
    for s in STAGES:
        r = measure(s)
        for th in THREADS:
            (oc, ow), (nc, nw) = r[th]["old"], r[th]["new"]
            u, name = UNITS[s]
            print(f"{s:24s} {th}  {oc:7.3f} {ow:7.3f}   {nc:7.3f} {nw:7.3f}   {nw / ow:5.2f} (cpu {nc / oc:4.2f})  {r[th]['same']}"
                  f"   ns/{name} wall {ow * 1e6 / u:.2f} -> {nw * 1e6 / u:.2f}", flush=True)
        if len(THREADS) > 1:
            print(f"{'':24s}    scaling(wall) old {r[1]['old'][1] / r[2]['old'][1]:.2f}x  new {r[1]['new'][1] / r[2]['new'][1]:.2f}x",
              flush=True)
    print(f"load {os.getloadavg()[0]:.2f}")
