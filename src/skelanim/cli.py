"""The ``skelanim`` command line. Every SkelanimError prints one line and exits 2 (``--debug``: traceback)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .errors import SkelanimError, UsageError


def _floats(s):
    try:
        return [float(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}")


def _size(s):
    try:
        w, h = s.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {s!r}")
    if not (0 < w <= 16384 and 0 < h <= 16384):
        raise argparse.ArgumentTypeError(f"expected a width and height in 1..16384 pixels, got {s!r}")
    return w, h


def _say(msg):
    from .console import say
    say(msg)


# ---------------------------------------------------------------------------------------- commands
def _clip_info(c):
    d = {"name": c.name, "duration": round(c.duration, 6), "fps": c.fps, "frames": c.num_frames,
         "kind": type(c).__name__}
    times = getattr(c, "times", None)
    d["key_times"] = "uniform" if times is None else "explicit"
    if times is not None:
        d["steps"] = int((np.diff(times) == 0).sum())
    mw = getattr(c, "morph_weights", None)
    d["morph_weights"] = 0 if mw is None else int(mw.shape[1])
    if hasattr(c, "keys") and hasattr(c, "nbytes"):          # a compressed clip: what it keeps and costs
        size = c.nbytes()
        d["compressed"] = {"keys": int(len(c.keys)), "bytes": size, "ratio": round(40 * c.num_joints * c.num_frames / size, 3),
                           "packing": c.meta.get("packing"), "threshold_deg": c.meta.get("threshold_deg")}
    return d


def cmd_info(a):
    from .io import load
    asset = load(a.input, fps=a.fps)
    sk = asset.skeleton
    info = {
        "source": asset.source, "joints": sk.num_joints, "depth": sk.depth,
        "roots": [sk.names[j] for j in np.nonzero(sk.parents < 0)[0]],
        "clips": [_clip_info(c) for c in asset.clips],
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
        extra = (f"compressed: {z['keys']} keys, {z['bytes']:,} bytes, {z['ratio']:.2f}:1, {z['packing']}"
                 if z else "dense")
        keys = "" if c["key_times"] == "uniform" else f", the source's own key times ({c['steps']} steps)"
        keys += f", {c['morph_weights']} morph weights" if c["morph_weights"] else ""
        print(f"  clip {c['name']!r}: {c['duration']:.3f} s, {c['fps']:g} fps, {c['frames']} frames ({extra}){keys}")
    for m in info["meshes"]:
        mt = f", {m['morph_targets']} morph targets" if m["morph_targets"] else ""
        print(f"  mesh {m['name']!r}: {m['vertices']} vertices, {m['triangles']} triangles{mt}")
    for s in info["skins"]:
        print(f"  skin of {s['mesh']!r}: {s['vertices']} vertices, up to {s['max_influences']} influences")
    if a.tree:
        depth = np.zeros(sk.num_joints, int)
        for j, p in enumerate(sk.parents):
            depth[j] = 0 if p < 0 else depth[p] + 1
            print("  " + "  " * depth[j] + sk.names[j])


def cmd_bake(a):
    from .io import load, atomic_write
    from .bake import bake
    out = Path(a.output)
    if out.suffix != ".npz":
        raise UsageError("-o/--output must end in .npz", out)
    asset = load(a.input, fps=None)
    d = bake(asset, clip=a.clip, fps=a.fps, times=a.times, duration=a.duration, backend=a.backend,
             skinning=a.skinning, loop=a.loop, root_motion=a.root_motion, root=a.root)
    atomic_write(out, file_writer=lambda f: np.savez(f, **d))
    _say(f"wrote {out}: {len(d['times'])} frames x {len(d['joint_names'])} joints"
         + (f", {d['skinned'].shape[1]} skinned vertices" if "skinned" in d else ""))


def cmd_bench(a):
    from . import bench
    rows = bench.run(a.backend, quick=a.quick)
    if a.json:
        print(bench.to_json(rows))
    else:
        print(f"# skelanim bench, {time.strftime('%Y-%m-%d')}, {bench.machine()}")
        print(bench.format_table(rows))


def _check_output(inp, out, suffixes, what):
    """Refuse an output path with the wrong suffix or equal to the input (it would be overwritten)."""
    out = Path(out)
    if out.suffix.lower() not in suffixes:
        raise UsageError(f"{what} writes {' or '.join(suffixes)} files; the output must end in "
                         f"{' or '.join(suffixes)} (use 'skelanim export' for .glb / .bvh)", out)
    if inp not in (None, "builtin") and Path(inp).exists() and out.exists() and out.resolve() == Path(inp).resolve():
        raise UsageError("the output is the input file; it would be overwritten", out)


def _load_units(a):
    """Load ``a.input`` and normalize it to ``a.units`` / ``a.up`` (skelanim.units)."""
    import warnings
    from .io import load
    from .units import normalize_asset
    asset = load(a.input, fps=a.fps, clips=a.clip)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = normalize_asset(asset, a.units, a.up, a.unit_cm)
    for w in seen:
        _say(f"skelanim: warning: {w.message}")
    return out


def cmd_batch(a, compress):
    from . import batch
    s = batch.run_batch(a.input, a.output, compress=compress, t=a.t, max_error=a.max_error, unit_cm=a.unit_cm,
                        fps=getattr(a, "fps", None), jobs=a.jobs, scheduler=a.scheduler, force=a.force)
    if a.json:
        print(json.dumps(s, indent=1))
    else:
        batch.print_summary(s)
    if a.plot:
        batch.plot_summary(s, a.plot)
        _say(f"wrote plot {Path(a.plot).resolve()}")
    if s["failed"]:           # every other file was done; the exit status still says something failed
        raise SkelanimError(f"{len(s['failed'])} of {s['files']} file(s) failed (each named above)", a.input)
    return s


def cmd_convert(a):
    from .batch import is_batch_input
    if is_batch_input(a.input):
        cmd_batch(a, compress=False)
        return
    from .io import load
    from .package.assets import save_package
    t0 = time.perf_counter()
    _check_output(a.input, a.output, (".spu",), "convert")
    asset = _load_units(a)
    if a.t is not None or a.max_error is not None:
        from .compress import CompressionSettings, compress_asset
        # the asset now knows its unit (normalized above; --unit-cm told the file's): errors in real cm
        settings = CompressionSettings.from_cli(a.t, a.max_error, None, asset)
        asset, reports = compress_asset(asset, settings, progress=_say)
        if a.report:
            from .compress.report import print_reports
            print_reports(reports)
    save_package(asset, a.output)
    _say(f"wrote {a.output}: {asset.skeleton.num_joints} joints, {len(asset.clips)} clips, "
         f"{len(asset.meshes)} meshes in {time.perf_counter() - t0:.2f} s")


def cmd_export(a):
    from .export import write_glb, write_bvh
    t0 = time.perf_counter()
    out = Path(a.output)
    _check_output(a.input, out, (".glb", ".bvh"), "export")
    bvh = out.suffix.lower() == ".bvh"
    if bvh and a.clip and len(a.clip) > 1:
        raise UsageError("a BVH file holds one clip; give one --clip", out)
    if a.units is None:
        a.units = "cm" if bvh else "m"
    asset = _load_units(a)
    if a.root_motion == "extract":                 # in place: the root's travel and heading removed
        from .asset import Asset
        from .runtime.root_motion import extract_root_motion, asset_up
        clips = [extract_root_motion(asset.skeleton, c, up=asset_up(asset))[0] for c in asset.clips]
        asset = Asset(asset.skeleton, clips, asset.meshes, asset.skins, asset.source, dict(asset.meta),
                      user_chunks=list(asset.user_chunks), tracks=dict(asset.tracks or {}))
    if bvh:
        write_bvh(asset, out, clip=a.clip[0] if a.clip else None, order=a.order)
    else:
        write_glb(asset, out)
    _say(f"wrote {out}: {asset.skeleton.num_joints} joints, {1 if bvh else len(asset.clips)} clips, "
         f"{0 if bvh else len(asset.meshes)} meshes in {time.perf_counter() - t0:.2f} s")


def cmd_retarget(a):
    from .io import load
    from .retarget import retarget, load_map
    from .package.assets import save_package
    from .export import write_glb
    t0 = time.perf_counter()
    out = Path(a.output)
    _check_output(a.source, out, (".spu", ".glb"), "retarget")
    mapping = load_map(a.map) if a.map else None
    src = load(a.source, fps=a.fps)
    tgt = load(a.to)
    rows = []
    res = retarget(src, tgt, mapping, clips=a.clip, report=rows, ik_feet=a.ik_feet)
    if a.report or a.json:
        if a.json:
            print(json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"  {r['target']:<24} <- {r['source'] or '-':<24} {r['how'] or 'unmapped (rest pose)'}")
    n = sum(r["source"] is not None for r in rows)
    (write_glb if out.suffix.lower() == ".glb" else save_package)(res, out)
    _say(f"wrote {out}: {len(res.clips)} clips on {res.skeleton.num_joints} joints "
         f"({n} mapped, {res.skeleton.num_joints - n} at rest) in {time.perf_counter() - t0:.2f} s")


def cmd_chunk(a):
    from .package.format import make_chunk_file
    from .io import atomic_write, read_input
    atomic_write(a.output, make_chunk_file(a.type, a.name, read_input(a.rawfile)))
    _say(f"wrote {a.output}")


def cmd_pack(a):
    from .package.format import pack_chunk_files
    pack_chunk_files(a.chunks, a.output)
    _say(f"wrote {a.output}: {len(a.chunks)} chunks")


def cmd_extract(a):
    from .package.format import Package
    from .io import atomic_write
    with Package.open(a.package) as pkg:
        data = bytes(pkg.extract(a.type, a.name))
    atomic_write(a.output, data)
    _say(f"wrote {a.output}: {len(data)} bytes")


def cmd_ls(a):
    from .package.format import Package
    with Package.open(a.package) as pkg:
        if a.verify:
            pkg.verify()
        rows = [{"type": e.type, "name": e.name, "size": e.length, "checksum": f"{e.checksum:08x}",
                 "offset": e.offset} for e in pkg.entries]
        ver = pkg.version
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{a.package}: .spu version {ver}, {len(rows)} chunks" + (", checksums verified" if a.verify else ""))
    for r in rows:
        print(f"  {r['type']:4}  {r['size']:>10}  {r['checksum']}  {r['name']}")


def cmd_demo(a):
    from .render.commands import demo
    demo(a)


def cmd_render(a):
    from .render.commands import render
    render(a)


def cmd_view(a):
    from .render.viewer import view
    view(a)


def cmd_compress(a):
    from .batch import is_batch_input
    if a.input != "builtin" and is_batch_input(a.input):
        cmd_batch(a, compress=True)
        return
    from .compress.commands import compress_command
    compress_command(a)


# ---------------------------------------------------------------------------------------- parser
def _positive(s):
    v = _number(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


def _nonneg(s):
    v = _number(s)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s}")
    return v


def _number(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}")
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return v


class _BonesAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        if values not in (None, "all"):
            parser.error(f"argument --bones: expected nothing or 'all', got {values!r} (put INPUT before --bones)")
        namespace.show = "bones"
        namespace.all_bones = values == "all"


def _global_options(parser, top):
    """--debug, -q, -v: accepted before or after the command (SUPPRESS: a later spelling does not
    reset an earlier one)."""
    d = (lambda v: v) if top else (lambda v: argparse.SUPPRESS)
    parser.add_argument("--debug", action="store_true", default=d(False),
                        help="show the full traceback of an error")
    parser.add_argument("-q", "--quiet", action="store_true", default=d(False),
                        help="no status lines or progress bars on stderr (results and --json still print)")
    parser.add_argument("-v", "--verbose", action="count", default=d(0), help="more detail on stderr")


def build_parser():
    from . import __version__
    p = argparse.ArgumentParser(prog="skelanim", description="Skeletal animation: convert, sample, skin, compress, render.")
    p.add_argument("--version", action="version", version=f"skelanim {__version__}",
                   help="print the version and exit")
    _global_options(p, top=True)
    p.add_argument("--allow-dir", action="append", default=[], metavar="DIR",
                   help="a folder besides the asset's own that glTF buffer/image URIs may point into (repeatable)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _sub = sub.add_parser

    def add(name, **kw):
        sp = _sub(name, **kw)
        _global_options(sp, top=False)
        return sp

    def inp(sp):
        sp.add_argument("input", nargs="?", default="builtin",
                        help="builtin (default), or a .fbx, .gltf, .glb, .bvh or .spu file")

    def output(sp, required=True, default=None, what="output file", alias=()):
        sp.add_argument("-o", "--output", *alias, dest="output", required=required, default=default,
                        metavar="FILE", help=what + (f" (default {default})" if default else ""))

    CLIP = "a clip by name or index (0 = the first; default: the first clip)"

    s = add("info", help="joints, hierarchy, clips and skin of a file")
    inp(s); s.add_argument("--json", action="store_true", help="print the information as JSON on stdout")
    s.add_argument("--tree", action="store_true", help="print the joint hierarchy, indented")
    s.add_argument("--fps", type=_positive, help="resample FBX / glTF clips at this rate (frames per second)")
    s.set_defaults(fn=cmd_info)

    s = add("bake", help="world matrices and skinned vertices of a clip to .npz")
    inp(s); s.add_argument("--clip", metavar="NAME|INDEX", help=CLIP)
    s.add_argument("--fps", type=_positive, help="sample at this rate (default: the clip's own key times)")
    s.add_argument("--times", type=_floats, metavar="T1,T2,...", help="sample at these times in seconds")
    s.add_argument("--duration", type=_nonneg, metavar="SECONDS", help="sample this long (default: the clip's duration)")
    s.add_argument("--backend", choices=["cpu", "gpu"], default="cpu", help="where poses and vertices are computed")
    s.add_argument("--skinning", choices=["auto", "lbs", "dqs"], default="auto",
                   help="auto: as the source asks (linear, dual-quaternion or blended); or force linear blend / dual-quaternion")
    s.add_argument("--loop", choices=["once", "repeat", "pingpong"], default="once",
                   help="past the clip's end: hold the last frame (once), play on (repeat) or back and forth")
    s.add_argument("--root-motion", choices=["keep", "extract", "apply"], default="keep",
                   help="the root's horizontal travel and heading: as authored (keep), removed (extract: in "
                        "place), or integrated across loops (apply: walks on without snapping back)")
    s.add_argument("--root", help="root-motion joint (default: detected)")
    output(s, what="the .npz file to write", alias=("--out",))
    s.set_defaults(fn=cmd_bake)

    s = add("bench", help="timings per stage (table or --json)")
    s.add_argument("--json", action="store_true", help="print the rows as JSON")
    s.add_argument("--quick", action="store_true", help="fewer repeats and smaller sizes (a smoke run)")
    s.add_argument("--backend", choices=["cpu", "gpu", "all"], default="cpu", help="which rows to run")
    s.set_defaults(fn=cmd_bench)

    def comp_opts(sp):
        sp.add_argument("-t", type=_nonneg, default=None, metavar="DEG",
                        help="dropped-keyframe threshold in degrees (0 keeps every frame)")
        sp.add_argument("--max-error", type=_positive, default=None, metavar="CM",
                        help="error budget in cm: pick settings so the measured error stays under it")
        sp.add_argument("--unit-cm", type=_positive, default=None, metavar="CM",
                        help="centimetres per unit of the input file (default: the file's own unit; BVH: cm)")
        sp.add_argument("--report", action="store_true", help="print a table per clip")

    def unit_opts(sp, default_units="m", unit_cm=False, default_up="y"):
        sp.add_argument("--units", choices=["m", "cm", "mm", "file"], default=default_units,
                        help="rescale the whole asset to this length unit (file: keep the file's)"
                             + (f"; default {default_units}" if default_units else "; default m (.glb), cm (.bvh)"))
        sp.add_argument("--up", choices=["y", "z", "file"], default=default_up,
                        help=f"up axis of the result (default {default_up})")
        if unit_cm:
            sp.add_argument("--unit-cm", type=_positive, default=None, metavar="CM",
                            help="centimetres per unit of the input file (BVH has no unit field: cm assumed)")

    def batch_opts(sp):
        sp.add_argument("--jobs", "-j", type=int, default=None, metavar="N",
                        help="folders: files converted at once, in a process pool (default: every core)")
        sp.add_argument("--scheduler", metavar="ADDRESS",
                        help="folders: run on this dask.distributed scheduler (tcp://host:8786; pip install 'skelanim[dask]')")
        sp.add_argument("--force", action="store_true", help="folders: redo outputs that are newer than their inputs")

    s = add("convert", help="write skeleton, clips, skin and mesh into one .spu package (or a folder of them)")
    s.add_argument("input", help="a .fbx, .gltf, .glb, .bvh or .spu file, builtin, or a folder / glob of them")
    output(s, what="the .spu package to write (a folder for a folder or glob input)")
    s.add_argument("--fps", type=_positive, help="resample FBX / glTF clips at this rate (frames per second)")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX",
                   help="keep only this clip (by name or index; repeat for several)")
    # packages keep the file's units unless asked (datasets mix .bvh and .spu of the same takes)
    comp_opts(s); unit_opts(s, "file", default_up="file"); batch_opts(s)
    s.add_argument("--json", action="store_true", help="folders: print the summary as JSON on stdout")
    s.add_argument("--plot", metavar="PNG", help="folders: histograms of the clips' ratios and errors")
    s.set_defaults(fn=cmd_convert)

    s = add("export", help="write a file as glTF 2.0 binary (.glb) or BVH (.bvh)")
    inp(s); output(s, what="the .glb or .bvh file to write")
    s.add_argument("--fps", type=_positive, help="resample FBX / glTF clips at this rate (frames per second)")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX", help="keep only this clip (repeatable)")
    s.add_argument("--order", default="ZXY", help="BVH rotation order (default ZXY)")
    s.add_argument("--root-motion", choices=["keep", "extract"], default="keep",
                   help="the root's travel as authored (keep) or removed, in place (extract), for engines that drive it")
    unit_opts(s, None, unit_cm=True)
    s.set_defaults(fn=cmd_export)

    s = add("compress", help="compress clips into a package and measure the error (or a folder of files)")
    s.add_argument("input", nargs="?", default="builtin",
                   help="builtin (default), a .fbx, .gltf, .glb, .bvh or .spu file, or a folder / glob of them")
    output(s, what="the .spu package to write (a folder for a folder or glob input)"); comp_opts(s); batch_opts(s)
    s.add_argument("--json", action="store_true", help="print the per-clip results (folders: the summary) as JSON on stdout")
    s.add_argument("--plot", metavar="PNG",
                   help="draw the error per frame and the kept keys (folders: histograms of ratios and errors) to this PNG")
    s.set_defaults(fn=cmd_compress)

    s = add("retarget", help="put SOURCE's clips on the skeleton of --to TARGET (.spu or .glb)")
    s.add_argument("source", help="the file whose clips are retargeted (any input)")
    s.add_argument("--to", required=True, help="the target character (any input)")
    s.add_argument("--map", help='JSON joint map {"target joint": "source joint"} (overrides the automatic map)')
    output(s, what="the .spu or .glb file to write")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX", help="retarget only this clip (repeatable)")
    s.add_argument("--fps", type=_positive, help="resample the source's clips at this rate (frames per second)")
    s.add_argument("--report", action="store_true", help="print the joint map")
    s.add_argument("--json", action="store_true", help="print the joint map as JSON")
    s.add_argument("--ik-feet", action="store_true",
                   help="two-bone IK on the legs: ankles where the source's are relative to the hips (scaled)")
    s.set_defaults(fn=cmd_retarget)

    s = add("chunk", help="wrap a raw file into a typed chunk (VODKA)")
    s.add_argument("rawfile", help="the file whose bytes become the payload")
    s.add_argument("--type", required=True, help="chunk type, up to 4 characters (e.g. SKEL, USER)")
    s.add_argument("--name", required=True, help="chunk name")
    output(s, what="the .chunk file to write")
    s.set_defaults(fn=cmd_chunk)

    s = add("pack", help="pack chunk files into one .spu package (LIU)")
    s.add_argument("chunks", nargs="+", help="the .chunk files, in order")
    output(s, what="the .spu package to write")
    s.set_defaults(fn=cmd_pack)

    s = add("extract", help="write one chunk's payload bytes (eat)")
    s.add_argument("package", help="a .spu package")
    s.add_argument("--type", required=True, help="chunk type (e.g. SKEL, CLIP)")
    s.add_argument("--name", required=True, help="chunk name")
    output(s, what="where to write the payload bytes")
    s.set_defaults(fn=cmd_extract)

    s = add("ls", help="list the chunks of a package")
    s.add_argument("package", help="a .spu package"); s.add_argument("--json", action="store_true", help="print the chunks as JSON")
    s.add_argument("--verify", action="store_true", help="also check every payload's CRC-32")
    s.set_defaults(fn=cmd_ls)

    def render_opts(sp):
        sp.add_argument("--size", type=_size, default=(640, 480), metavar="WxH", help="image size in pixels (default 640x480)")
        sp.add_argument("--fps", type=_positive, default=None,
                        help="frames per second of a GIF/MP4 (default: the clip's own key times, 30 for the demo)")
        sp.add_argument("--backend", choices=["cpu", "gpu"], default="cpu", help="where poses are computed")
        sp.add_argument("--skinning", choices=["lbs", "dqs"], default="lbs", help="vertex shader: linear blend or dual-quaternion")
        sp.add_argument("--root-motion", choices=["keep", "extract", "apply"], default=None,
                        help="the root's travel: as authored (keep), in place (extract) or integrated (apply: "
                             "walks on, the camera follows); default keep (demo: apply)")
        sp.add_argument("--fixed-camera", action="store_true", help="with root motion: a fixed camera, no follow")
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--bones", dest="show", nargs="?", action=_BonesAction, metavar="all",
                       help="draw the bones only (--bones all: also helper and leaf joints no vertex uses)")
        sp.set_defaults(all_bones=False)
        g.add_argument("--skin", dest="show", action="store_const", const="skin", help="draw the skin only")
        g.add_argument("--both", dest="show", action="store_const", const="both", help="skin and bones (the default)")

    s = add("demo", help="render the built-in character through its clips to a video")
    output(s, required=False, default="skelanim-demo.mp4", what="the video to write (.mp4 or .gif)"); render_opts(s)
    s.add_argument("input", nargs="?", default="builtin", help="builtin (default), or a file whose clips to play")
    s.add_argument("--crossfade", type=_nonneg, default=0.5, metavar="SECONDS", help="cross-fade length (default 0.5)")
    s.set_defaults(fn=cmd_demo)

    s = add("render", help="render a file's clip(s) to .png, .gif or .mp4")
    inp(s); s.add_argument("--clip", metavar="NAME|INDEX", help=CLIP)
    s.add_argument("--then", action="append", default=[], metavar="NAME|INDEX",
                   help="cross-fade to this clip next (repeat for several)")
    s.add_argument("--crossfade", type=_nonneg, default=0.5, metavar="SECONDS",
                   help="cross-fade length between clips (default 0.5)")
    s.add_argument("--smooth", action="store_true", help="ordinary cross-fade (both clips play)")
    s.add_argument("--time", type=_number, default=0.0, metavar="SECONDS",
                   help="start time in the first clip (a PNG shows this instant), within [0, duration]")
    s.add_argument("--duration", type=_positive, metavar="SECONDS",
                   help="length of the video (default: one cycle of each clip, times --loops)")
    s.add_argument("--loops", type=int, default=1, metavar="N", help="cycles of a looping clip in a GIF/MP4 (default 1)")
    output(s, what="the image or video to write (.png, .gif or .mp4)"); render_opts(s)
    s.add_argument("--beside", metavar="TARGET", help="draw TARGET (e.g. a retargeted result) to the right, same clip and times")
    s.set_defaults(fn=cmd_render)

    s = add("view", help="interactive window: C next clip, Space pause, R reverse, +/- speed, B bones, H help")
    inp(s); s.add_argument("--size", type=_size, default=(960, 720), metavar="WxH", help="window size in pixels (default 960x720)")
    s.add_argument("--root-motion", choices=["keep", "apply"], default="keep", help="start with root motion (M toggles)")
    s.add_argument("--fixed-camera", action="store_true", help="do not follow the character (root motion)")
    s.set_defaults(fn=cmd_view)
    return p


# ---------------------------------------------------------------------------------------- errors
_INPUT_ATTRS = ("input", "package", "rawfile", "chunks")
_OUTPUT_ATTRS = ("output", "out", "o", "plot")
# Python module -> what to install when it is missing
_PIP_NAMES = {"moderngl": "moderngl", "glfw": "glfw", "imageio": "imageio imageio-ffmpeg",
              "imageio_ffmpeg": "imageio-ffmpeg", "PIL": "pillow", "numba": "numba", "ufbx": "ufbx",
              "pygltflib": "pygltflib", "numpy": "numpy", "glcontext": "glcontext"}


class Terminated(BaseException):
    """SIGTERM / SIGHUP: unwinds like Ctrl-C so atomic writes remove their temp files."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum, frame):
    raise Terminated(signum)


def _install_signal_handlers():
    import signal
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            try:
                if signal.getsignal(sig) in (signal.SIG_DFL, None):
                    signal.signal(sig, _on_signal)
            except (ValueError, OSError):   # not the main thread
                pass


def _precheck(a):
    """Refuse bad inputs (missing, directory, FIFO, device) and outputs (directory, missing or
    read-only folder, non-regular file) before any work is done."""
    from .io import check_input, check_output
    if a.command in ("convert", "compress"):
        from .batch import is_batch_input
        if a.input != "builtin" and is_batch_input(a.input):
            return              # a folder or glob: skelanim.batch checks the folders and each file
    for attr in _INPUT_ATTRS:
        v = getattr(a, attr, None)
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, str) and x != "builtin":
                check_input(x)
    for attr in _OUTPUT_ATTRS:
        v = getattr(a, attr, None)
        if isinstance(v, str) and v:
            check_output(v)


def _subject(a):
    for attr in _INPUT_ATTRS:
        v = getattr(a, attr, None)
        if isinstance(v, str):
            return v
    return f"skelanim {a.command}"


def _missing_dependency(e: ImportError, a) -> str:
    mod = (e.name or "").split(".")[0]
    if mod:
        pip = _PIP_NAMES.get(mod, mod)
        return (f"skelanim {a.command}: needs the Python package {mod!r}, which is not installed: "
                f"pip install {pip}")
    # a Python package is there but its system library is not (glfw, moderngl's libGL / libEGL)
    return (f"skelanim {a.command}: a system library is missing ({e}); on Debian: "
            f"apt-get install libglfw3 libegl1 libgl1 libgl1-mesa-dri")


def _quiet_stdout():
    """After EPIPE: point stdout at /dev/null so that the flush at exit does not fail again."""
    import os
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None):
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
    except SystemExit as e:               # --help, --version (0) and usage errors (2): return the code
        return e.code if isinstance(e.code, int) else 2
    from . import console
    console.set_level(a.quiet, a.verbose)
    _install_signal_handlers()
    if getattr(a, "allow_dir", None):
        import os
        from .offline.gltf_checks import ENV_ALLOW
        os.environ[ENV_ALLOW] = os.pathsep.join([*a.allow_dir, os.environ.get(ENV_ALLOW, "")]).rstrip(os.pathsep)
    try:
        _precheck(a)
        a.fn(a)
        sys.stdout.flush()
    except SkelanimError as e:
        if a.debug:
            raise
        print(f"skelanim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("skelanim: interrupted", file=sys.stderr)
        return 130
    except Terminated as t:
        return 128 + t.signum
    except BrokenPipeError:                 # `skelanim info X --json | head -1`: stop quietly
        _quiet_stdout()
        return 141
    except ImportError as e:
        if a.debug:
            raise
        print(f"skelanim: error: {_missing_dependency(e, a)}", file=sys.stderr)
        return 2
    except MemoryError:
        if a.debug:
            raise
        print(f"skelanim: error: {_subject(a)}: out of memory", file=sys.stderr)
        return 2
    except OSError as e:
        if a.debug:
            raise
        where = e.filename if e.filename is not None else _subject(a)
        print(f"skelanim: error: {where}: {e.strerror or e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - a bug: one line, a distinct exit code, --debug for the traceback
        if a.debug:
            raise
        print(f"skelanim: error: {_subject(a)}: internal error ({type(e).__name__}: {str(e)[:200]}); "
              f"this is a bug in skelanim, --debug shows the traceback", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
