"""The commands that read one file and write another: ``convert``, ``export``, ``retarget`` and
``bake`` (with ``convert`` / ``compress`` on a folder or glob: ``skelanim.batch``), and ``bench``."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .console import say, plural
from .errors import SkelanimError, UsageError


def bake_command(a):
    from .io import load
    from .files import atomic_write
    from .bake import bake, check_cli_times, held_times_warnings
    out = Path(a.output)
    if out.suffix.lower() != ".npz":             # (as every writer: .NPZ too)
        raise UsageError("bake writes .npz files; the output must end in .npz", out)
    check_cli_times(a.fps, a.times, getattr(a, "duration", None))
    asset = load(a.input, fps=None)
    d = bake(asset, clip=a.clip, fps=a.fps, times=a.times, duration=a.duration, backend=a.backend,
             skinning=a.skinning, loop=a.loop, root_motion=a.root_motion, root=a.root, max_memory=a.max_memory)
    clip = asset.with_rest_clip().clip(str(d["clip"]))
    for line in held_times_warnings(clip, d["times"], a.loop):     # held, as --loop once documents: said
        say(line)
    atomic_write(out, file_writer=lambda f: np.savez(f, **d))
    say(f"wrote {out}: {plural(len(d['times']), 'frame')} x {len(d['joint_names'])} joints"
         + (f", {d['skinned'].shape[1]} skinned vertices" if "skinned" in d else "")
         + f" of clip {str(d['clip'])!r}" + (" (the first; --clip chooses)" if a.clip is None and len(asset.clips) > 1 else ""))


def bench_command(a):
    from . import bench
    if getattr(a, "thread_wait", None):
        from .threads import set_thread_wait
        set_thread_wait(a.thread_wait)
    rows = bench.run(a.backend, quick=a.quick)
    if a.json:
        print(bench.to_json(rows))
    else:
        print(f"# skelanim bench, {time.strftime('%Y-%m-%d')}, {bench.machine()}")
        print(bench.format_table(rows))


def warmup_command(a):
    from .warmup import warmup
    try:
        r = warmup()
    except RuntimeError as e:
        raise SkelanimError(str(e)) from None
    if a.json:
        print(json.dumps(r))
    else:
        print(f"skelanim warmup: {r['compiled']} kernel signatures compiled, {r['loaded']} loaded from "
              f"{r['cache_dir']} in {r['seconds']:.1f} s")


def _check_output(inp, out, suffixes, what, which="the input file"):
    """Refuse an output path with the wrong suffix or equal to the input (it would be overwritten)."""
    out = Path(out)
    if out.suffix.lower() not in suffixes:
        others = {"convert": " (.glb / .bvh: 'skelanim export')", "retarget": " (.bvh: retarget to .spu, then "
                  "'skelanim export')"}.get(what, "")
        raise UsageError(f"{what} writes {' or '.join(suffixes)} files; the output must end in "
                         f"{' or '.join(suffixes)}{others}", out)
    refuse_overwriting(inp, out, which)


def refuse_overwriting(inp, out, which="the input file"):
    """A UsageError when ``out`` is the file ``inp`` (the same file by any path)."""
    out = Path(out)
    if inp not in (None, "builtin") and Path(inp).exists() and out.exists() and out.resolve() == Path(inp).resolve():
        raise UsageError(f"the output is {which}; it would be overwritten", out)


def _load_units(a):
    """Load ``a.input`` and normalize it to ``a.units`` / ``a.up`` (skelanim.units)."""
    from .io import load
    return normalize_cli(load(a.input, fps=a.fps, clips=a.clip), a.units, a.up, a.unit_cm)


def normalize_cli(asset, units, up, unit_cm=None):
    """``skelanim.units.normalize_asset`` with its warnings (unknown or assumed unit) printed as
    ``skelanim: warning: ...`` lines."""
    import warnings
    from .units import normalize_asset
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = normalize_asset(asset, units, up, unit_cm)
    for w in seen:
        say(f"skelanim: warning: {w.message}")
    return out


def _wrote(out, joints, clips, meshes, t0):
    """The status line of a written file: its contents and the seconds since ``t0`` (perf_counter)."""
    say(f"wrote {out}: {plural(joints, 'joint')}, {plural(clips, 'clip')}, {plural(meshes, 'mesh', 'meshes')} "
        f"in {time.perf_counter() - t0:.2f} s")


def folder_only(a, names):
    """Say that folder options given for one file do nothing (``convert x.bvh --json`` was silent)."""
    given = [f"--{n}" for n in names if getattr(a, n, None) not in (None, False)]
    if given:
        say(f"skelanim: warning: {', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to a folder or "
            f"glob input; ignored for the one file {a.input}")


def batch_command(a, compress):
    from . import batch
    s = batch.run_batch(a.input, a.output, compress=compress, t=a.t, max_error=a.max_error, unit_cm=a.unit_cm,
                        fps=getattr(a, "fps", None), jobs=a.jobs, scheduler=a.scheduler, force=a.force,
                        units=a.units, up=a.up)
    if a.json:
        print(json.dumps(s, indent=1))
    else:
        batch.print_summary(s, verb="compressed" if compress else "converted")
    if a.plot:
        batch.plot_summary(s, a.plot)
        say(f"wrote plot {Path(a.plot).resolve()}")
    if s["failed"]:           # every other file was done; the exit status still says something failed
        raise SkelanimError(f"{len(s['failed'])} of {plural(s['files'], 'file')} failed (each named above)", a.input)
    return s


def convert_command(a):
    from .batch import is_batch_input
    if is_batch_input(a.input):
        batch_command(a, compress=False)
        return
    from .io import load
    from .package.assets import save_package
    t0 = time.perf_counter()
    _check_output(a.input, a.output, (".spu",), "convert")
    folder_only(a, ("jobs", "scheduler", "force", "json", "plot"))
    asset = _load_units(a)
    if a.t is not None or a.max_error is not None:
        from .compress import CompressionSettings, compress_asset
        # the asset now knows its unit (normalized above; --unit-cm told the file's): errors in real cm
        settings = CompressionSettings.from_cli(a.t, a.max_error, None, asset)
        asset, reports = compress_asset(asset, settings, progress=say)
        if a.report:
            from .compress.report import print_reports
            print_reports(reports)
    else:
        reports = []
    save_package(asset, a.output)
    if a.report:                      # the bytes by chunk, compressed or not (--help says both)
        from .compress.report import print_package
        print_package(a.output, reports)
    _wrote(a.output, asset.skeleton.num_joints, len(asset.clips), len(asset.meshes), t0)


def export_command(a):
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
        if not a.clip and len(asset.clips) > 1:      # said, not silently chosen
            say(f"skelanim: note: {a.input} has {len(asset.clips)} clips and a BVH file holds one: writing "
                f"{asset.clips[0].name!r} (--clip NAME|INDEX to choose another)")
        write_bvh(asset, out, clip=a.clip[0] if a.clip else None, order=a.order or "ZXY")
    else:
        if a.order is not None:
            say(f"skelanim: warning: --order {a.order} applies to a .bvh output (a .glb stores quaternions): not used")
        write_glb(asset, out)
    _wrote(out, asset.skeleton.num_joints, 1 if bvh else len(asset.clips), 0 if bvh else len(asset.meshes), t0)


def retarget_command(a):
    from .io import load
    from .retarget import retarget, load_map
    from .package.assets import save_package
    from .export import write_glb
    t0 = time.perf_counter()
    out = Path(a.output)
    _check_output(a.source, out, (".spu", ".glb"), "retarget")
    _check_output(a.to, out, (".spu", ".glb"), "retarget", "the --to target")
    mapping = load_map(a.map) if a.map else None
    src = load(a.source, fps=a.fps)
    tgt = load(a.to)
    rows = []
    try:
        res = retarget(src, tgt, mapping, clips=a.clip, report=rows, ik_feet=a.ik_feet)
    except UsageError as e:             # a joint the --map names that a skeleton lacks: the map's fault
        if a.map and e.path is None and e.problem.startswith("joint map: "):
            raise UsageError(e.problem[len("joint map: "):], a.map) from None
        raise
    if a.report or a.json:
        if a.json:
            print(json.dumps(rows, indent=1))
        else:
            for r in rows:
                print(f"  {r['target']:<24} <- {r['source'] or '-':<24} {r['how'] or 'unmapped (rest pose)'}")
            print(f"  root scale {res.meta['retarget_root_scale']:g}: the target's travel per unit of the "
                  f"source's (the hips' heights with straight legs)")
    n = sum(r["source"] is not None for r in rows)
    (write_glb if out.suffix.lower() == ".glb" else save_package)(res, out)
    say(f"wrote {out}: {plural(len(res.clips), 'clip')} on {res.skeleton.num_joints} joints "
         f"({n} mapped, {res.skeleton.num_joints - n} at rest) in {time.perf_counter() - t0:.2f} s")
