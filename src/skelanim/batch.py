"""Whole folders at once: ``skelanim convert|compress DIR_OR_GLOB -o OUTDIR``.

Every input file becomes ``OUTDIR/<its path relative to the folder>.spu`` (compressed clips with
``compress`` or with ``-t`` / ``--max-error``). Files run in a process pool (``jobs``, default every
core) or on a ``dask.distributed`` cluster (``scheduler``: its address); a failed file is reported and
skipped, the others go on; an output newer than its input is kept (re-runs redo only what changed;
``force`` redoes everything). The summary counts files and clips, gives the clips' compression
ratios and the worst errors, and the throughput in clips per second per core.

Outputs are never read back as inputs: when OUTDIR is the input folder, its ``.spu`` files are left
out of the scan (they are this or an earlier run's packages, each at its own output path); when OUTDIR
is inside the input folder, all of it is left out; either is said once. ``walk.bvh`` and ``walk.glb``
side by side become ``walk.spu`` and ``walk.glb.spu``, said too (and in the summary's ``same_name``).
The workers' warnings reach the user, each naming its file, and the encoder's compile notice is said
before the work when its kernels are not cached.
"""
from __future__ import annotations

import glob
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from .console import plural
from .errors import SkelanimError, UsageError
from .io import SUFFIXES

__all__ = ["BatchJob", "Plan", "find_inputs", "plan", "make_plan", "process_one", "run_batch", "summarize", "plot_summary",
           "is_batch_input"]


def is_batch_input(spec) -> bool:
    """A folder or a glob pattern (``*``, ``?``, ``[``) rather than one file."""
    s = str(spec)
    return Path(s).is_dir() or any(ch in s for ch in "*?[")


def find_inputs(spec) -> tuple[list[Path], Path]:
    """(files, root): the model files of a folder (recursively) or matching a glob (``**`` recursive),
    sorted, and the folder their output paths are relative to."""
    s = str(spec)
    if Path(s).is_dir():
        root = Path(s)
        files = [p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in SUFFIXES]
    else:
        files = [Path(p) for p in glob.glob(s, recursive=True)]
        files = [p for p in files if p.is_file() and p.suffix.lower() in SUFFIXES]
        head = []
        for part in Path(s).parts:
            if any(ch in part for ch in "*?["):
                break
            head.append(part)
        root = Path(*head) if head else Path(".")
    if not files:
        raise UsageError(f"no {', '.join(SUFFIXES)} files found", s)
    return sorted(files), root


@dataclass
class BatchJob:
    """One file of a batch: where it comes from and goes, and what to do with it."""
    src: str
    out: str
    compress: bool = False
    t: float | None = None
    max_error: float | None = None
    unit_cm: float | None = None
    fps: float | None = None
    units: str = "m"          # skelanim.units.normalize_asset: the package's length unit and up axis
    up: str = "y"
    options: dict = field(default_factory=dict)


# skelanim.files.atomic_write's temp files (``.<stem>.<pid>[-n].tmp<suffix>``): half-written outputs
_TEMP = re.compile(r"^\..+\.\d+(?:-\d+)?\.tmp\.[A-Za-z0-9]+$")


def _where(p: Path) -> Path:
    """``p`` with its folder resolved (symlinked folders, ``..``), the file's own name kept."""
    return p.parent.resolve() / p.name


def _check_outdir(outdir) -> Path:
    """The output folder of a folder or glob input: a folder, or a name that can become one."""
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise UsageError("-o/--output must be a folder when the input is a folder or a glob", out)
    typed_as_folder = str(outdir).endswith(("/", os.sep))
    if not out.exists() and not typed_as_folder and out.suffix.lower() in SUFFIXES:
        raise UsageError(f"-o/--output names a {out.suffix} file, but a folder or glob input writes one package "
                         f"per file into an output folder: give a folder name (e.g. -o {out.with_suffix('')})", out)
    return out


def _leave_out_outputs(files, root, outdir):
    """(files kept, files left out, why): outputs are never read back as inputs. When OUTDIR is the
    input folder, its packages (``.spu``: outputs of this or an earlier run, each at its own output
    path) are left out and its other model files are the inputs; when OUTDIR is inside the input
    folder, everything in it is left out. skelanim's temp files (half-written outputs) are left out anywhere."""
    files = [f for f in files if not _TEMP.match(f.name)]
    out, top = Path(outdir).resolve(), Path(root).resolve()
    if out != top and top not in out.parents:
        return files, [], None
    kept, left = [], []
    for f in files:
        folder = _where(f).parent
        inside = folder == out or out in folder.parents
        (left if inside and (out != top or f.suffix.lower() == ".spu") else kept).append(f)
    if not left:
        return kept, left, None
    if out == top:
        why = (f"leaving out {plural(len(left), '.spu file')} in {outdir}: it is the output folder too, and "
               f"packages there are outputs (of this or an earlier run), not inputs")
    else:
        why = (f"leaving out the output folder {outdir} ({plural(len(left), 'model file')}), which is inside the "
               f"input folder {root}: outputs are not read back as inputs")
    return kept, left, why


@dataclass
class Plan:
    """What a folder run does: the jobs, the outputs kept (newer than their inputs), the files left
    out of the scan (outputs) and the inputs that share a name (and the output names they got)."""
    todo: list
    skipped: list
    left_out: list = field(default_factory=list)
    same_name: list = field(default_factory=list)      # [{"inputs": [...], "outputs": [...]}]
    notes: list = field(default_factory=list)          # one line each, said before the work


def make_plan(spec, outdir, compress=False, t=None, max_error=None, unit_cm=None, fps=None, force=False,
              units="m", up="y") -> Plan:
    outdir = _check_outdir(outdir)
    files, root = find_inputs(spec)
    files, left, why = _leave_out_outputs(files, root, outdir)
    notes = [why] if why else []
    if not files:
        raise UsageError(f"no input files: the {plural(len(left), 'model file')} found {'is' if len(left) == 1 else 'are'} "
                         f"in the output folder {outdir} (outputs are not read back as inputs)", str(spec))
    todo, skipped = [], []
    seen, groups = {}, {}
    for f in files:
        try:
            rel = f.relative_to(root)
        except ValueError:
            rel = Path(f.name)
        first = out = outdir / rel.with_suffix(".spu")
        if out in seen:                                  # walk.bvh and walk.fbx side by side
            out = outdir / rel.with_name(rel.name + ".spu")
            groups.setdefault(first, [(seen[first], first)]).append((f, out))
        seen[out] = f
        if not force and out.exists() and out.stat().st_mtime >= f.stat().st_mtime:
            skipped.append({"input": str(f), "output": str(out), "status": "skipped"})
            continue
        todo.append(BatchJob(str(f), str(out), compress or t is not None or max_error is not None, t, max_error,
                             unit_cm, fps, units, up))
    same = [{"inputs": [str(f) for f, _ in g], "outputs": [str(o) for _, o in g]} for g in groups.values()]
    for g in same:
        notes.append(f"{_and(g['inputs'])} share a name: they become {_and(g['outputs'])}")
    return Plan(todo, skipped, [str(f) for f in left], same, notes)


def _and(xs):
    return xs[0] if len(xs) == 1 else ", ".join(xs[:-1]) + " and " + xs[-1]


def plan(spec, outdir, compress=False, t=None, max_error=None, unit_cm=None, fps=None, force=False,
         units="m", up="y"):
    """(jobs to run, outputs skipped because they are newer than their inputs); :func:`make_plan`
    also gives the files left out of the scan and the inputs that share a name."""
    p = make_plan(spec, outdir, compress, t, max_error, unit_cm, fps, force, units, up)
    return p.todo, p.skipped


def process_one(job: BatchJob) -> dict:
    """Convert (and compress) one file; never raises: a failure is a result with ``status: failed``."""
    t0 = time.perf_counter()
    res = {"input": job.src, "output": job.out, "status": "ok"}
    import warnings
    with warnings.catch_warnings(record=True) as seen:    # said by the parent, with the file's name
        warnings.simplefilter("always")
        try:
            from .io import load
            from .package.assets import save_package
            from .units import normalize_asset
            asset = normalize_asset(load(job.src, fps=job.fps), job.units, job.up, job.unit_cm)
            clips = []
            if job.compress:
                from .compress import CompressionSettings, compress_asset
                # normalized above (--unit-cm told the file's unit): the asset knows its unit, errors in cm
                settings = CompressionSettings.from_cli(job.t, job.max_error, None, asset)
                asset, reports = compress_asset(asset, settings)
                clips = [{"clip": r["clip"], "frames": r["frames"], "raw_bytes": int(r["raw_bytes"]), "bytes": int(r["bytes"]),
                          "ratio": float(r["ratio"]), "max_cm": float(r["max_cm"]), "mean_cm": float(r["mean_cm"])}
                         for r in reports]
            else:
                clips = [{"clip": c.name, "frames": c.num_frames} for c in asset.clips]
            Path(job.out).parent.mkdir(parents=True, exist_ok=True)
            save_package(asset, job.out)                      # atomic: never a half-written package
            res.update(joints=asset.skeleton.num_joints, clips=clips, bytes=Path(job.out).stat().st_size)
        except SkelanimError as e:
            res.update(status="failed", error=str(e))
        except Exception as e:                                # a bug or an unexpected file: this file only
            res.update(status="failed", error=f"{job.src}: {type(e).__name__}: {e}")
    if seen:
        res["warnings"] = [str(w.message) for w in seen]
    res["seconds"] = time.perf_counter() - t0
    return res


def _pool_results(jobs, n_jobs):
    if n_jobs <= 1 or len(jobs) <= 1:
        for j in jobs:
            yield process_one(j)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    # spawn: workers start clean (no inherited threads or GL state); each imports skelanim once
    ex = ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn"))
    try:
        futs = [ex.submit(process_one, j) for j in jobs]
        for f in as_completed(futs):
            yield f.result()
    except BaseException:
        # Ctrl-C, SIGTERM or an error: stop now rather than finish every file first (`with` waits
        # for all of them). Files not started are cancelled; running workers are ended (a package
        # is written atomically, so an ended worker leaves no file behind)
        procs = list((getattr(ex, "_processes", None) or {}).values())     # (shutdown forgets them)
        ex.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            try:
                proc.terminate()
            except (OSError, ValueError):
                pass
        for proc in procs:
            proc.join(5)
        raise
    ex.shutdown(wait=True)


def _dask_results(jobs, address):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        from .errors import MissingDependencyError
        raise MissingDependencyError("--scheduler needs dask.distributed: pip install 'skelanim[dask]'") from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as e:
        raise UsageError(f"cannot reach the dask scheduler at {address!r}: {e}") from None
    try:
        futs = client.map(process_one, jobs, pure=False)
        for f in as_completed(futs):
            yield f.result()
    finally:
        client.close()


def run_batch(spec, outdir, compress=False, t=None, max_error=None, unit_cm=None, fps=None, jobs=None,
              scheduler=None, force=False, progress=True, units="m", up="y") -> dict:
    """Run a folder or glob; returns the summary (see :func:`summarize`), with every file's result.
    Each package is normalized to ``units`` / ``up`` (:func:`skelanim.units.normalize_asset`;
    "file" keeps the file's)."""
    from .console import Progress, say
    p = make_plan(spec, outdir, compress, t, max_error, unit_cm, fps, force, units, up)
    todo, skipped = p.todo, p.skipped
    n_jobs = int(jobs) if jobs else (os.cpu_count() or 1)
    if n_jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    n_jobs = min(n_jobs, max(len(todo), 1))
    for note in p.notes:
        say(f"skelanim: note: {note}")
    if scheduler is None:
        say(f"{plural(len(todo), 'file')} to do, {len(skipped)} up to date, {plural(n_jobs, 'process', 'processes')}")
        if any(j.compress for j in todo) and not _encoder_cached():
            # as the one-file compress says it (the workers' own notices do not reach the user)
            say("compiling the encoder's kernels: the first compression on this machine takes a minute or two "
                "(once; `skelanim warmup` compiles them ahead of time)")
    else:
        say(f"{plural(len(todo), 'file')} to do, {len(skipped)} up to date, on the dask cluster at {scheduler}")
    results = []
    t0 = time.perf_counter()
    it = _dask_results(todo, scheduler) if scheduler else _pool_results(todo, n_jobs)
    with Progress(len(todo) if progress else 0, "files", unit="file") as bar:
        for r in it:
            results.append(r)
            for w in r.get("warnings", []):
                bar.write(f"skelanim: warning: {w if r['input'] in w else r['input'] + ': ' + w}")
            if r["status"] == "failed":
                _error(bar, f"skelanim: error: {r['error']} (skipped)")
            bar.update()
    wall = time.perf_counter() - t0
    cores = _cluster_cores(scheduler) if scheduler else n_jobs
    s = summarize(results + skipped, wall, cores)
    s.update(left_out=p.left_out, same_name=p.same_name, notes=p.notes)
    return s


def _encoder_cached() -> bool:
    from .compress.codec import _encoder_cached as cached
    return cached()


def _error(bar, msg):
    """A file's error: on stderr even with -q (status lines and warnings are not), as a one-file
    command says its error, so that the closing "N of M files failed (each named above)" is true."""
    from . import console
    if console.level >= console.NORMAL:
        bar.write(msg)
    else:
        import sys
        print(msg, file=sys.stderr, flush=True)


def _cluster_cores(address):
    try:
        from dask.distributed import Client
        with Client(address, timeout=10) as c:
            return max(sum(c.nthreads().values()), 1)
    except Exception:
        return 1


def summarize(results, wall_s=0.0, cores=1) -> dict:
    """Files (ok, skipped, failed), clips, ratio statistics, the worst errors and the throughput."""
    import numpy as np
    ok = [r for r in results if r["status"] == "ok"]
    clips = [c for r in ok for c in r.get("clips", [])]
    ratios = np.array([c["ratio"] for c in clips if "ratio" in c], float)
    worst = sorted((dict(c, input=r["input"]) for r in ok for c in r.get("clips", []) if "max_cm" in c),
                   key=lambda c: -c["max_cm"])[:5]
    raw = sum(c.get("raw_bytes", 0) for c in clips)
    comp = sum(c.get("bytes", 0) for c in clips)
    s = {
        "files": len(results), "ok": len(ok),
        "skipped": sum(r["status"] == "skipped" for r in results),
        "failed": [{"input": r["input"], "error": r["error"]} for r in results if r["status"] == "failed"],
        "warnings": sum(len(r.get("warnings", [])) for r in results),
        "clips": len(clips),
        "wall_s": round(wall_s, 3), "cores": int(cores),
        "clips_per_s": round(len(clips) / wall_s, 3) if wall_s > 0 else None,
        "clips_per_s_per_core": round(len(clips) / wall_s / max(cores, 1), 3) if wall_s > 0 else None,
        "results": results,
    }
    if len(ratios):
        s["ratio"] = {"overall": round(raw / max(comp, 1), 3), "median": round(float(np.median(ratios)), 3),
                      "min": round(float(ratios.min()), 3), "max": round(float(ratios.max()), 3)}
        errs = np.array([c["max_cm"] for c in clips if "max_cm" in c], float)
        s["max_error_cm"] = {"max": round(float(errs.max()), 5), "median": round(float(np.median(errs)), 5)}
        s["worst"] = [{"input": c["input"], "clip": c["clip"], "max_cm": round(c["max_cm"], 5),
                       "ratio": round(c["ratio"], 3)} for c in worst]
    return s


def print_summary(s, out=None, verb="converted"):
    import sys
    out = out or sys.stdout
    w = lambda m: print(m, file=out)
    w(f"{plural(s['files'], 'file')}: {s['ok']} {verb}, {s['skipped']} up to date, {len(s['failed'])} failed; "
      f"{plural(s['clips'], 'clip')} in {s['wall_s']:.1f} s"
      + (f" ({s['clips_per_s']:.2f} clips/s, {s['clips_per_s_per_core']:.2f} per core on {s['cores']})"
         if s.get("clips_per_s") else ""))
    if "ratio" in s:
        r, e = s["ratio"], s["max_error_cm"]
        w(f"compression: {r['overall']:.2f}:1 over every clip (median {r['median']:.2f}, {r['min']:.2f} .. {r['max']:.2f}); "
          f"max error {e['max']:.4f} cm (median {e['median']:.4f} cm)")
        for c in s["worst"]:
            w(f"  worst: {c['max_cm']:.4f} cm  {c['ratio']:.2f}:1  {c['clip']!r} in {c['input']}")
    for f in s["failed"]:
        w(f"  failed: {f['error']}")


def plot_summary(s, path, size=(960, 360)):
    """Two histograms as a PNG: the clips' compression ratios and their max errors (cm)."""
    import numpy as np
    from PIL import Image, ImageDraw
    from .compress.report import Axes, COLORS
    from .files import atomic_write
    clips = [c for r in s["results"] if r["status"] == "ok" for c in r.get("clips", []) if "ratio" in c]
    if not clips:
        raise UsageError("--plot: no compressed clips to plot (use compress, -t or --max-error)", path)
    W, H = size
    im = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(im)
    half = W // 2
    for k, (key, label, unit) in enumerate((("ratio", "compression ratio (raw : compressed)", ":1"),
                                            ("max_cm", "max error per clip (cm)", "cm"))):
        v = np.array([c[key] for c in clips], float)
        lo, hi = float(v.min()), float(v.max())
        if hi <= lo:
            lo, hi = lo - 0.5 * max(abs(lo), 1e-3), hi + 0.5 * max(abs(hi), 1e-3)
        edges = np.linspace(lo, hi, min(20, max(len(v), 2)) + 1)
        counts, _ = np.histogram(v, edges)
        box = (k * half + 60, 40, (k + 1) * half - 20, H - 46)
        ax = Axes(d, box, (edges[0], edges[-1]), (0, max(int(counts.max()), 1) * 1.15), label, "clips",
                  f"{plural(len(v), 'clip')} from {plural(s['ok'], 'file')}" if k == 0 else "")
        ax.bars(edges, counts, COLORS[k], label=f"median {np.median(v):.3g} {unit}, max {v.max():.3g} {unit}")
        ax.legend()
    atomic_write(path, writer=lambda tmp: im.save(tmp, format="PNG"))
    return path
