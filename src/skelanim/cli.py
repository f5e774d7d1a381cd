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
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {s!r}")


def _say(msg):
    print(msg, file=sys.stderr, flush=True)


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
    from .units import asset_units, describe_units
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
        "units": asset_units(asset),
    }
    if a.json:
        print(json.dumps(info, indent=1))
        return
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
    out = Path(a.out)
    if out.suffix != ".npz":
        raise UsageError("--out must end in .npz", out)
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


def cmd_convert(a):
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
    atomic_write(a.o, make_chunk_file(a.type, a.name, read_input(a.rawfile)))
    _say(f"wrote {a.o}")


def cmd_pack(a):
    from .package.format import pack_chunk_files
    pack_chunk_files(a.chunks, a.o)
    _say(f"wrote {a.o}: {len(a.chunks)} chunks")


def cmd_extract(a):
    from .package.format import Package
    from .io import atomic_write
    with Package.open(a.package) as pkg:
        data = bytes(pkg.extract(a.type, a.name))
    atomic_write(a.o, data)
    _say(f"wrote {a.o}: {len(data)} bytes")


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
    from .compress.commands import compress_command
    compress_command(a)


# ---------------------------------------------------------------------------------------- parser
def build_parser():
    p = argparse.ArgumentParser(prog="skelanim", description="Skeletal animation: convert, sample, skin, compress, render.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--allow-dir", action="append", default=[], metavar="DIR",
                   help="a folder besides the asset's own that glTF buffer/image URIs may point into (repeatable)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def inp(sp):
        sp.add_argument("input", nargs="?", default="builtin",
                        help="builtin (default), or a .fbx, .gltf, .glb, .bvh or .spu file")

    s = sub.add_parser("info", help="joints, hierarchy, clips and skin of a file")
    inp(s); s.add_argument("--json", action="store_true"); s.add_argument("--tree", action="store_true")
    s.add_argument("--fps", type=float)
    s.set_defaults(fn=cmd_info)

    s = sub.add_parser("bake", help="world matrices and skinned vertices of a clip to .npz")
    inp(s); s.add_argument("--clip"); s.add_argument("--fps", type=float); s.add_argument("--times", type=_floats)
    s.add_argument("--duration", type=float); s.add_argument("--backend", choices=["cpu", "gpu"], default="cpu")
    s.add_argument("--skinning", choices=["auto", "lbs", "dqs"], default="auto",
                   help="auto: as the source asks (linear, dual-quaternion or blended); or force linear blend / dual-quaternion")
    s.add_argument("--loop", choices=["once", "repeat", "pingpong"], default="once",
                   help="past the clip's end: hold the last frame (once), play on (repeat) or back and forth")
    s.add_argument("--root-motion", choices=["keep", "extract", "apply"], default="keep",
                   help="the root's horizontal travel and heading: as authored (keep), removed (extract: in "
                        "place), or integrated across loops (apply: walks on without snapping back)")
    s.add_argument("--root", help="root-motion joint (default: detected)")
    s.add_argument("--out", "-o", required=True)
    s.set_defaults(fn=cmd_bake)

    s = sub.add_parser("bench", help="timings per stage (table or --json)")
    s.add_argument("--json", action="store_true"); s.add_argument("--quick", action="store_true")
    s.add_argument("--backend", choices=["cpu", "gpu", "all"], default="cpu")
    s.set_defaults(fn=cmd_bench)

    def comp_opts(sp):
        sp.add_argument("-t", type=float, default=None, metavar="DEG",
                        help="dropped-keyframe threshold in degrees (0 keeps every frame)")
        sp.add_argument("--max-error", type=float, default=None, metavar="CM",
                        help="error budget in cm: pick settings so the measured error stays under it")
        sp.add_argument("--unit-cm", type=float, default=None,
                        help="centimetres per unit of the input file (default: the file's own unit; BVH: cm)")
        sp.add_argument("--report", action="store_true", help="print a table per clip")

    def unit_opts(sp, default_units="m", unit_cm=False, default_up="y"):
        sp.add_argument("--units", choices=["m", "cm", "mm", "file"], default=default_units,
                        help="rescale the whole asset to this length unit (file: keep the file's)"
                             + (f"; default {default_units}" if default_units else "; default m (.glb), cm (.bvh)"))
        sp.add_argument("--up", choices=["y", "z", "file"], default=default_up,
                        help=f"up axis of the result (default {default_up})")
        if unit_cm:
            sp.add_argument("--unit-cm", type=float, default=None, metavar="CM",
                            help="centimetres per unit of the input file (BVH has no unit field: cm assumed)")

    s = sub.add_parser("convert", help="write skeleton, clips, skin and mesh into one .spu package")
    s.add_argument("input"); s.add_argument("-o", "--output", required=True)
    s.add_argument("--fps", type=float); s.add_argument("--clip", action="append")
    # packages keep the file's units unless asked (datasets mix .bvh and .spu of the same takes)
    comp_opts(s); unit_opts(s, "file", default_up="file")
    s.set_defaults(fn=cmd_convert)

    s = sub.add_parser("export", help="write a file as glTF 2.0 binary (.glb) or BVH (.bvh)")
    inp(s); s.add_argument("-o", "--output", required=True)
    s.add_argument("--fps", type=float); s.add_argument("--clip", action="append", help="keep only this clip (repeatable)")
    s.add_argument("--order", default="ZXY", help="BVH rotation order (default ZXY)")
    s.add_argument("--root-motion", choices=["keep", "extract"], default="keep",
                   help="the root's travel as authored (keep) or removed, in place (extract), for engines that drive it")
    unit_opts(s, None, unit_cm=True)
    s.set_defaults(fn=cmd_export)

    s = sub.add_parser("compress", help="compress clips into a package and measure the error")
    inp(s); s.add_argument("-o", "--output", required=True); comp_opts(s)
    s.add_argument("--json", action="store_true"); s.add_argument("--plot")
    s.set_defaults(fn=cmd_compress)

    s = sub.add_parser("retarget", help="put SOURCE's clips on the skeleton of --to TARGET (.spu or .glb)")
    s.add_argument("source"); s.add_argument("--to", required=True, help="the target character (any input)")
    s.add_argument("--map", help='JSON joint map {"target joint": "source joint"} (overrides the automatic map)')
    s.add_argument("-o", "--output", required=True); s.add_argument("--clip", action="append")
    s.add_argument("--fps", type=float); s.add_argument("--report", action="store_true", help="print the joint map")
    s.add_argument("--json", action="store_true", help="print the joint map as JSON")
    s.add_argument("--ik-feet", action="store_true",
                   help="two-bone IK on the legs: ankles where the source's are relative to the hips (scaled)")
    s.set_defaults(fn=cmd_retarget)

    s = sub.add_parser("chunk", help="wrap a raw file into a typed chunk (VODKA)")
    s.add_argument("rawfile"); s.add_argument("--type", required=True); s.add_argument("--name", required=True)
    s.add_argument("-o", required=True)
    s.set_defaults(fn=cmd_chunk)

    s = sub.add_parser("pack", help="pack chunk files into one .spu package (LIU)")
    s.add_argument("chunks", nargs="+"); s.add_argument("-o", required=True)
    s.set_defaults(fn=cmd_pack)

    s = sub.add_parser("extract", help="write one chunk's payload bytes (eat)")
    s.add_argument("package"); s.add_argument("--type", required=True); s.add_argument("--name", required=True)
    s.add_argument("-o", required=True)
    s.set_defaults(fn=cmd_extract)

    s = sub.add_parser("ls", help="list the chunks of a package")
    s.add_argument("package"); s.add_argument("--json", action="store_true")
    s.add_argument("--verify", action="store_true", help="also check every payload's CRC-32")
    s.set_defaults(fn=cmd_ls)

    def render_opts(sp, out_required=True):
        sp.add_argument("--size", type=_size, default=(640, 480))
        sp.add_argument("--fps", type=float, default=30.0)
        sp.add_argument("--backend", choices=["cpu", "gpu"], default="cpu", help="where poses are computed")
        sp.add_argument("--skinning", choices=["lbs", "dqs"], default="lbs", help="vertex shader: linear blend or dual-quaternion")
        sp.add_argument("--root-motion", choices=["keep", "extract", "apply"], default=None,
                        help="the root's travel: as authored (keep), in place (extract) or integrated (apply: "
                             "walks on, the camera follows); default keep (demo: apply)")
        sp.add_argument("--fixed-camera", action="store_true", help="with root motion: a fixed camera, no follow")
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--bones", dest="show", action="store_const", const="bones")
        g.add_argument("--skin", dest="show", action="store_const", const="skin")
        g.add_argument("--both", dest="show", action="store_const", const="both")

    s = sub.add_parser("demo", help="render the built-in character through its clips to a video")
    s.add_argument("-o", "--output", default="skelanim-demo.mp4"); render_opts(s)
    s.add_argument("input", nargs="?", default="builtin")
    s.add_argument("--crossfade", type=float, default=0.5)
    s.set_defaults(fn=cmd_demo)

    s = sub.add_parser("render", help="render a file's clip(s) to .png, .gif or .mp4")
    inp(s); s.add_argument("--clip"); s.add_argument("--then", action="append", default=[])
    s.add_argument("--crossfade", type=float, default=0.5); s.add_argument("--smooth", action="store_true",
                                                                           help="ordinary cross-fade (both clips play)")
    s.add_argument("--time", type=float, default=0.0); s.add_argument("--duration", type=float)
    s.add_argument("-o", "--output", required=True); render_opts(s)
    s.add_argument("--beside", metavar="TARGET", help="draw TARGET (e.g. a retargeted result) to the right, same clip and times")
    s.set_defaults(fn=cmd_render)

    s = sub.add_parser("view", help="interactive window: C next clip, Space pause, R reverse, +/- speed, B bones, H help")
    inp(s); s.add_argument("--size", type=_size, default=(960, 720))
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
    a = parser.parse_args(argv)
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
