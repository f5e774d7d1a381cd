"""``skelanim info``: joints, hierarchy, clips, meshes, skins and units of a file."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .console import plural, shown
from .resample import key_times_kind


def clip_info(c):
    """A JSON-able summary of one clip: duration (s), fps, frames, key times (``key_times``: "uniform",
    "fps_then_end" (every 1/fps and a last key at the end: resampled, ``skelanim.resample``) or
    "explicit"), morph weights, compression."""
    if hasattr(c, "info"):                 # a compressed clip read from its header (package.clip_summary)
        return dict(c.info)
    d = {"name": c.name, "duration": round(c.duration, 6), "fps": c.fps, "frames": c.num_frames,
         "kind": type(c).__name__}
    times = getattr(c, "times", None)
    d["key_times"] = key_times_kind(times, c.fps)
    if times is not None:
        d["steps"] = int((np.diff(times) == 0).sum())
    mw = getattr(c, "morph_weights", None)
    d["morph_weights"] = 0 if mw is None else int(mw.shape[1])
    if hasattr(c, "keys") and hasattr(c, "nbytes"):          # a compressed clip: what it keeps and costs
        from .compress.layout import dense_bytes
        size = c.nbytes()
        raw = dense_bytes(c.num_joints, c.num_frames, times is not None, 0 if mw is None else mw.size)
        d["compressed"] = {"keys": int(len(c.keys)), "bytes": size, "raw_bytes": raw, "ratio": round(raw / size, 3),
                           "packing": c.meta.get("packing"), "threshold_deg": c.meta.get("threshold_deg")}
    return d


def info_command(a):
    """Print what ``a.input`` holds (``a.json``: as JSON on stdout; ``a.tree``: the joint hierarchy)."""
    from .io import load
    if str(a.input).lower().endswith(".spu") and a.fps is None:
        # what is printed needs no decoding: compressed clips are read from their headers
        from .files import check_input
        from .package.assets import load_package
        check_input(a.input)
        asset = load_package(a.input, summarize_compressed=True)
    else:
        asset = load(a.input, fps=a.fps)
    sk = asset.skeleton
    info = {
        "source": asset.source, "joints": sk.num_joints, "depth": sk.depth,
        "roots": [sk.names[j] for j in np.nonzero(sk.parents < 0)[0]],
        "clips": [clip_info(c) for c in asset.clips],
        "meshes": [{"name": m.name, "vertices": m.num_vertices, "triangles": len(m.triangles),
                    "morph_targets": m.num_morphs} for m in asset.meshes],
        "skins": [{"mesh": s.mesh, "vertices": len(s.weights),
                   "max_influences": int((s.weights > 0).sum(1).max(initial=0))} for s in asset.skins],
        "meta": asset.meta,
    }
    from .units import asset_units, describe_units
    info["units"] = asset_units(asset)
    pkg = None
    if str(a.input).lower().endswith(".spu"):
        from .package.format import Package
        with Package.open(a.input) as p:
            pkg = {"path": str(a.input), "version": p.version, "chunks": len(p.entries),
                   "bytes": Path(a.input).stat().st_size}
        info["package"] = pkg
    if a.json:
        print(json.dumps(info, indent=1))
        return
    if pkg is not None:
        print(f"{pkg['path']}: .spu package (version {pkg['version']}, {pkg['chunks']} chunks, {pkg['bytes']:,} bytes) "
              f"from {info['source'] or 'an unknown source'}")
        print(f"  {info['joints']} joints, depth {info['depth']}, roots {', '.join(info['roots'])}")
    else:
        print(f"{info['source']}: {info['joints']} joints, depth {info['depth']}, roots {', '.join(info['roots'])}")
    print(f"  units: {describe_units(info['units'])}")
    for c in info["clips"]:
        z = c.get("compressed")
        extra = (f"compressed: {z['keys']} keys, {z['bytes']:,} bytes, {z['raw_bytes'] / z['bytes']:.2f}:1, {z['packing']}"
                 if z else "dense")
        # a clip with the source's own (non-uniform) key times has no frame rate worth printing
        if c["key_times"] == "uniform":
            timing = f"{c['fps']:g} fps, {plural(c['frames'], 'frame')}"
        elif c["key_times"] == "fps_then_end":
            timing = f"{c['fps']:g} fps, {plural(c['frames'], 'key')}, the last at the clip's end"
        else:
            timing = f"{plural(c['frames'], 'key')} at the source's own times"
            extra += f", {plural(c['steps'], 'step')}" if c["steps"] else ""
        mw = f", {c['morph_weights']} morph weights" if c["morph_weights"] else ""
        print(f"  clip {c['name']!r}: {c['duration']:.3f} s, {timing} ({extra}){mw}")
    for m in info["meshes"]:
        mt = f", {m['morph_targets']} morph targets" if m["morph_targets"] else ""
        print(f"  mesh {m['name']!r}: {m['vertices']} vertices, {m['triangles']} triangles{mt}")
    src = int((info["meta"] or {}).get("source_influences") or 0)
    for s in info["skins"]:
        # the source's own influences per vertex beyond the 4 kept: say so (the 4 heaviest, renormalized)
        cut = (f" (the source has up to {src} per vertex: the 4 heaviest kept, renormalized to sum 1)"
               if src > max(4, s["max_influences"]) else "")
        print(f"  skin of {s['mesh']!r}: {plural(s['vertices'], 'vertex', 'vertices')}, up to "
              f"{plural(s['max_influences'], 'influence')}{cut}")
    if a.tree:
        depth = np.zeros(sk.num_joints, int)
        for j, p in enumerate(sk.parents):
            depth[j] = 0 if p < 0 else depth[p] + 1
            print("  " + "  " * depth[j] + shown(sk.names[j]))
