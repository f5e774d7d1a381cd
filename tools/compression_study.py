#!/usr/bin/env python3
"""Regenerate the result tables of docs/compression.md.

usage: python tools/compression_study.py [../shared/assets] > /tmp/tables.md

1. Xiao dropped keyframes alone on cmu_01_01 (kept keys stored as float32 TRS): threshold sweep.
2. The full codec at ACL's default precision (0.01 cm, 3 cm shell) on every BVH and FBX clip.
"""
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from skelanim.compress import CompressionSettings, compress_clip, measure_error
from skelanim.compress.codec import xiao_keys, keyed_clip
from skelanim.io import load


def main(root):
    root = Path(root)
    print(f"Generated {time.strftime('%Y-%m-%d')} by `python tools/compression_study.py` on "
          f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, NumPy {np.__version__}.\n")
    src = root / "bvh/cmu_01_01_forward_jumps.bvh"
    a = load(src)
    c = a.clips[0]
    raw = 40 * c.num_joints * c.num_frames
    print(f"### Xiao dropped keyframes alone: `{src.name}` ({c.num_frames} frames, {c.num_joints} joints, "
          "--unit-cm 5.644; kept keys stored as float32 T, R, S)\n")
    print("| -t (deg) | keys kept | ratio | max error (cm) | mean error (cm) |")
    print("|---|---|---|---|---|")
    for t in (0, 0.1, 0.25, 0.5, 1, 2, 5):
        keys = xiao_keys(a.skeleton, c, t)
        e = measure_error(a.skeleton, c, keyed_clip(c, keys), unit_cm=5.644)
        size = len(keys) * (40 * c.num_joints + 4)
        print(f"| {t:g} | {len(keys)} / {c.num_frames} | {raw / size:.2f} | {e['max_cm']:.4f} | {e['mean_cm']:.4f} |")
    print()
    print("### Full codec, 0.01 cm budget (ACL's default precision), every BVH and FBX clip\n")
    print("Units: BVH 1 cm per unit unless said (CMU cgspeed files: 5.644), FBX from the file.\n")
    print("| file | clip | frames × joints | unit cm | keys kept | bits / component | packing | bytes | ratio | max cm (bound) | ACL max cm | p99 cm (bound) | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    files = sorted((root / "bvh").glob("*.bvh")) + sorted((root / "fbx").glob("*.fbx"))
    for f in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            asset = load(f)
        unit = 5.644 if f.name.startswith("cmu_0") and "iclone" not in f.name or f.name == "cmu_12_01_walk.bvh" else \
            float(asset.meta.get("unit_cm", 1.0))
        for clip in asset.clips:
            if clip.num_frames < 2:
                continue
            t0 = time.perf_counter()
            cc, r = compress_clip(asset.skeleton, clip, CompressionSettings(unit_cm=unit, max_error_cm=0.01))
            dt = time.perf_counter() - t0
            print(f"| {f.name} | {clip.name} | {clip.num_frames} × {clip.num_joints} | {unit:g} | {r['keys_kept']} | "
                  f"{r['mean_bits']:.2f} | {r['packing']} | {r['bytes']} | {r['ratio']:.2f} | {r['max_cm']:.4f} | {r['acl_max_cm']:.4f} | "
                  f"{r['p99_cm']:.4f} | {dt:.1f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / ".." / "shared" / "assets")
