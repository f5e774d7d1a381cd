"""Key counts of imported FBX clips and their error against ufbx's own evaluation.

    PYTHONPATH=src python tools/fbx_fidelity.py [FILES...] [--json OUT]

For every clip: the keys, the curve key times they started from, and the largest error of the
imported clip (sampled as the runtime does: ``clip.sample`` then ``pose_to_world``, float32) against
``ufbx.evaluate_scene`` (run by this repository's FBX worker, ``joints`` mode), at every key time
(1 µs either side of a step's instant), at one seeded random time inside every key interval, and
at the clip's two ends: joint world
positions in cm (and in units of the length scale), and per channel the local translation (cm),
rotation (degrees) and scale; for files with blend shapes, the skinned and morphed vertices (cm)
against ufbx's. Run it with another checkout's ``src`` on PYTHONPATH to measure that
checkout's importer against the same reference. Default files: every FBX of ../shared/assets/fbx and
../shared/assets/features/fbx."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent
ASSETS = HERE.parent / "shared" / "assets"


def ufbx_joints(path, stack, times):
    """ufbx's world matrices and local TRS of every node (this repository's worker, whatever
    skelanim is being measured)."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "ref.npz"
        env = dict(os.environ, PYTHONPATH=str(HERE / "src"))
        subprocess.run([sys.executable, "-m", "skelanim.offline._fbx_worker", "joints", str(path), str(out), str(stack),
                        ",".join(repr(float(t)) for t in times)], check=True, env=env, capture_output=True)
        with np.load(out) as z:
            return {k: z[k] for k in z.files}


def angle_deg(a, b):
    """The angle (degrees) of the rotation between unit quaternions a and b (x, y, z, w), from the
    vector part of conj(a)·b (well conditioned near 0, unlike arccos of the dot product)."""
    a = a.astype(np.float64) / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b.astype(np.float64) / np.linalg.norm(b, axis=-1, keepdims=True)
    w = (a * b).sum(-1)
    v = a[..., 3:] * b[..., :3] - b[..., 3:] * a[..., :3] - np.cross(a[..., :3], b[..., :3])
    return np.degrees(2 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w)))


def morphed_vertex_error(path, a, ci, clip, times, world):
    """The largest distance (file units) of skinned, morphed vertices from ufbx's
    (``reference_evaluate``: ``evaluate_scene`` with skinning, its blend offsets added), with the
    clip's morph weights (``sample_morph_weights``) and its world matrices."""
    from skelanim.offline.fbx import reference_evaluate
    from skelanim.runtime import skin_mesh, skinning_matrices
    ref = reference_evaluate(path, ci, a.meta["clip_starts"][ci] + times)
    w = clip.sample_morph_weights(times, loop=False)
    w = np.repeat(a.morph_defaults()[None], len(times), 0) if w is None else w
    mats, sl, worst = skinning_matrices(a.skeleton, world.astype(np.float32)), a.morph_slices(), 0.0
    for k, (mesh, skin) in enumerate(zip(a.meshes, a.skins)):
        for i in range(len(times)):
            p = mesh.positions.astype(np.float64)
            if mesh.num_morphs:
                p = p + np.einsum("m,mvc->vc", w[i, sl[k]], mesh.morph_targets)
            got = skin_mesh(mats[i:i + 1], p.astype(np.float32), skin)[0]
            worst = max(worst, float(np.linalg.norm(got - ref[f"skinned{k}"][i], axis=-1).max(initial=0)))
    return worst


def measure(path, seed=0):
    import skelanim
    from skelanim.runtime import pose_to_world
    t0 = time.perf_counter()
    a = skelanim.load(path)
    load_s = time.perf_counter() - t0
    sk, unit_cm, scale = a.skeleton, float(a.meta["unit_cm"]), float(a.meta["length_scale"])
    res = a.meta.get("resampling", {})
    rows = []
    for ci, clip in enumerate(a.clips):
        ft = clip.frame_times()
        kt = np.unique(ft)
        # a step (two keys at one time) is checked just before and just after its instant, where
        # either side is right (ufbx's evaluation at the instant itself depends on float rounding)
        step = np.isin(kt, ft[1:][np.diff(ft) == 0])
        kt = np.unique(np.r_[kt[~step], kt[step] - 1e-6, kt[step] + 1e-6].clip(0, clip.duration))
        rng = np.random.default_rng(seed + ci)
        between = kt[:-1] + (kt[1:] - kt[:-1]) * rng.uniform(0.02, 0.98, len(kt) - 1) if len(kt) > 1 else np.zeros(0)
        ends = np.array([0.0, clip.duration])
        times = np.r_[kt, between, ends]
        kind = np.r_[np.zeros(len(kt), int), np.ones(len(between), int), np.full(2, 2)]
        ref = ufbx_joints(path, ci, a.meta["clip_starts"][ci] + times)
        names = list(ref["names"])
        col = [names.index(n) for n in sk.names]
        pose = clip.sample(times, loop=False)
        T, R, S = pose
        world = pose_to_world(sk, pose).astype(np.float64)
        dp = np.linalg.norm(world[..., :3, 3] - ref["world"][:, col][..., :3, 3], axis=-1)   # (n, J)
        row = {"clip": clip.name, "duration": clip.duration, "keys": int(clip.num_frames),
               "curve_keys": res.get("clips", {}).get(clip.name, {}).get("curve_keys"),
               "tolerance": res.get("tolerance"), "length_scale": scale, "unit_cm": unit_cm}
        for k, label in enumerate(("keys", "between", "ends")):
            m = kind == k
            row[f"world_cm_{label}"] = float(dp[m].max(initial=0) * unit_cm)
        row["world_rel"] = float(dp.max(initial=0) / scale)
        row["local_t_cm"] = float(np.abs(T - ref["local_t"][:, col]).max(initial=0) * unit_cm)
        row["local_r_deg"] = float(angle_deg(R, ref["local_r"][:, col]).max(initial=0))
        row["local_s"] = float(np.abs(S - ref["local_s"][:, col]).max(initial=0))
        if a.num_morphs:
            row["morph_vertices_cm"] = morphed_vertex_error(path, a, ci, clip, times, world) * unit_cm
        rows.append(row)
    return {"file": str(path), "load_s": load_s, "clips": rows}


def label(f):
    p = Path(f).resolve()
    try:
        return str(p.relative_to(ASSETS.resolve()).with_suffix(""))
    except ValueError:
        return p.stem


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    files = a.files or sorted(str(p) for sub in ("fbx", "features/fbx") for p in (ASSETS / sub).glob("*.fbx"))
    out = []
    print("| file | clip | s | curve keys | keys | keys/s | world cm at keys | between | ends | of size | "
          "local T cm | R deg | S |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for f in files:
        r = measure(f)
        out.append(r)
        for c in r["clips"]:
            kps = c["keys"] / c["duration"] if c["duration"] > 0 else 0
            print(f"| {label(f)} | {c['clip']} | {c['duration']:.3f} | {c['curve_keys']} | "
                  f"{c['keys']} | {kps:.0f} | {c['world_cm_keys']:.1e} | {c['world_cm_between']:.1e} | "
                  f"{c['world_cm_ends']:.1e} | {c['world_rel']:.1e} | {c['local_t_cm']:.1e} | "
                  f"{c['local_r_deg']:.1e} | {c['local_s']:.1e} |", flush=True)
        for c in r["clips"]:
            if "morph_vertices_cm" in c:
                print(f"|   morphed vertices, {c['clip']}: {c['morph_vertices_cm']:.1e} cm |")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
