#!/usr/bin/env python3
"""Fuzz every skelanim command on mutated files, under a memory cap and a timeout.

    nice python tools/fuzz.py --minutes 30 [--seed 1] [--mem-mb 1024] [--cpu 60] [--timeout 600] [--out DIR] [--json]

Seeds: a tiny synthetic glTF / GLB / BVH / .spu (dense and compressed), plus small shared assets when
present (SimpleSkin, RiggedSimple, Fox, pybvh test1, the FBX feature files). Each run picks a seed, a
mutation (structure-aware JSON edits for glTF / GLB, token edits for BVH, header / TOC / payload edits
for .spu with the CRCs fixed up or not, byte edits for GLB containers and FBX) and a command (info
--json, convert, compress, bake, ls --verify, extract, render), and runs ``skelanim.cli.main`` in a
forked child (the parent imported skelanim once: runs are cheap) with RLIMIT_AS = its current size +
--mem-mb and RLIMIT_CPU = --cpu seconds (a wall --timeout catches runs that block). Outcomes:

  ok                exit 0 and the result checks out (outputs open, verify and load; --json parses)
  clean error       exit 2 and one ``skelanim: error: <file>: <problem>`` line
  traceback         any other exception (an uncaught one, or main's "internal error", exit 3)
  crash             killed by a signal (SIGSEGV, SIGABRT...)
  hang              past --cpu CPU seconds or --timeout wall seconds (killed)
  memory            "out of memory" under the cap: a size from the file was not checked
  garbage accepted  exit 0 on a file that must be refused, or an output that does not check out

Every non-clean case is kept under --out (input, command, stderr) to reproduce with
``python -m skelanim.cli --debug <command>``. Exit status 1 when any such case was found.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import random
import resource
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "tests")]

OUTCOMES = ("ok", "clean error", "traceback", "crash", "hang", "memory", "garbage accepted")
BAD = ("traceback", "crash", "hang", "memory", "garbage accepted")
ASSETS = Path(os.environ.get("SKELANIM_ASSETS", ROOT / ".." / "shared" / "assets")).resolve()


# ---------------------------------------------------------------------------------------- seeds
def make_seeds(work: Path):
    """[(kind, name, payload)]: kind gltf / glb (payload (doc, bin)), bvh (text), spu / fbx (bytes)."""
    import warnings
    from _hostile_files import tiny_gltf, gltf_bytes, tiny_bvh
    from skelanim.io import load
    from skelanim.package.assets import save_package
    seeds = []
    doc, data = tiny_gltf()
    seeds += [("gltf", "tiny", (doc, data)), ("glb", "tiny", (doc, data)), ("bvh", "tiny", tiny_bvh())]
    from skelanim.offline.gltf_checks import check_gltf
    for name in ("gltf/SimpleSkin.gltf", "gltf/RiggedSimple.gltf", "gltf/Fox.glb"):
        p = ASSETS / name
        if p.exists():
            g = check_gltf(p)
            if len(g.buffers) == 1:
                d = json.loads(json.dumps(g.doc))
                for b in d.get("buffers", []):
                    b.pop("uri", None)
                seeds.append(("glb" if name.endswith(".glb") else "gltf", p.stem, (d, bytes(g.buffers[0]))))
    p = ASSETS / "bvh" / "pybvh_bvh_test1.bvh"
    if p.exists():
        seeds.append(("bvh", p.stem, p.read_text()))
    src = work / "seed.gltf"
    src.write_bytes(gltf_bytes(doc, data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        asset = load(src)
        save_package(asset, work / "seed.spu")
        seeds.append(("spu", "tiny", (work / "seed.spu").read_bytes()))
        try:
            from skelanim.compress import CompressionSettings, compress_asset
            z, _ = compress_asset(asset, CompressionSettings.from_cli(1.0, None, None, asset), progress=lambda m: None)
            save_package(z, work / "seedz.spu")
            seeds.append(("spu", "tiny-compressed", (work / "seedz.spu").read_bytes()))
        except Exception as e:  # noqa: BLE001 - the compressed seed is optional
            print(f"(no compressed seed: {e})", file=sys.stderr)
    fdir = ASSETS / "features" / "fbx"
    if fdir.exists():
        for f in sorted(fdir.glob("*.fbx"))[:4]:
            seeds.append(("fbx", f.stem, f.read_bytes()))
    return seeds


# ---------------------------------------------------------------------------------------- cases
def make_case(seeds, rnd, d: Path):
    """(input path, mutation name, must_fail) for one run, written under ``d``."""
    from _hostile_files import (gltf_bytes, glb_bytes, mutate_json, mutate_bytes, mutate_bvh, mutate_spu)
    weights = {"gltf": 3, "glb": 3, "bvh": 3, "spu": 3, "fbx": 0.3}
    kind, name, payload = rnd.choices(seeds, [weights[s[0]] for s in seeds])[0]
    must_fail = False
    if kind in ("gltf", "glb"):
        doc, data = payload
        r = rnd.random()
        if kind == "glb" and r < 0.25:
            blob = mutate_bytes(glb_bytes(doc, data), rnd, hot=28)
            mut = "glb-bytes"
        elif kind == "glb" and r < 0.3:
            blob = bytearray(glb_bytes(doc, data))
            struct.pack_into("<I", blob, 4, rnd.choice([0, 1, 3, 0xFFFFFFFF]))
            blob, mut, must_fail = bytes(blob), "glb-version", True
        else:
            m = mutate_json(doc, rnd)
            try:
                blob = glb_bytes(m, data) if kind == "glb" else gltf_bytes(m, data)
            except (TypeError, ValueError):
                blob = gltf_bytes(doc, data)
            mut = "json"
        p = d / f"in.{kind}"
        p.write_bytes(blob)
    elif kind == "bvh":
        p = d / "in.bvh"
        p.write_text(mutate_bvh(payload, rnd))
        mut = "bvh-tokens"
    elif kind == "spu":
        p = d / "in.spu"
        if rnd.random() < 0.15:                  # one byte of a payload changed, CRC not fixed: must fail --verify
            b = bytearray(payload)
            count = struct.unpack_from("<I", b, 12)[0]
            pos, spans = 32, []
            for _ in range(count):
                t, nlen, off, length, crc, flags = struct.unpack_from("<4sIQQII", b, pos)
                if length:
                    spans.append((off, length))
                pos += 32 + nlen + (-nlen) % 8
            off, length = rnd.choice(spans)
            b[off + rnd.randrange(length)] ^= 1 << rnd.randrange(8)
            p.write_bytes(bytes(b))
            mut, must_fail = "spu-payload-crc", "ls"
        else:
            blob, _ = mutate_spu(payload, rnd)
            p.write_bytes(blob)
            mut = "spu-struct"
    else:
        p = d / "in.fbx"
        p.write_bytes(mutate_bytes(payload, rnd, hot=256))
        mut = "fbx-bytes"
    return p, f"{kind}:{name}:{mut}", must_fail


def pick_command(p: Path, rnd, d: Path):
    spu = p.suffix == ".spu"
    choices = [(["info", "--json", str(p)], 4), (["convert", str(p), "-o", str(d / "out.spu")], 3),
               (["bake", str(p), "-o", str(d / "out.npz"), "--duration", "0.2", "--fps", "10"], 0.6),
               (["compress", str(p), "-o", str(d / "outz.spu"), "-t", "1"], 0.4),
               (["render", str(p), "-o", str(d / "out.png"), "--size", "64x48"], 0.15)]
    if spu:
        choices += [(["ls", "--verify", str(p)], 3), (["ls", "--json", str(p)], 1),
                    (["extract", str(p), "--type", "META", "--name", "asset", "-o", str(d / "meta.json")], 1)]
    return rnd.choices([c for c, _ in choices], [w for _, w in choices])[0]


# ---------------------------------------------------------------------------------------- running
def _vm_bytes():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def run_child(args, d: Path, mem_bytes: int, timeout: float, cpu_limit: float):
    """Fork, run cli.main(args) with the memory and CPU-time caps; returns (how, code, stdout, stderr, seconds)."""
    out_f, err_f = d / "stdout", d / "stderr"
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:                                   # child
        code = 98
        try:
            limit = _vm_bytes() + mem_bytes
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            # a runaway loop is caught by CPU time (SIGXCPU), not wall time: the machine may be shared
            used = resource.getrusage(resource.RUSAGE_SELF)
            cpu = int(used.ru_utime + used.ru_stime + cpu_limit) + 1
            resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 5))
            fo = os.open(out_f, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            fe = os.open(err_f, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fo, 1)
            os.dup2(fe, 2)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            from skelanim.cli import main
            code = main(args) or 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 2
        except BaseException:                      # noqa: BLE001 - an uncaught exception: a traceback
            traceback.print_exc()
            code = 99
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            except BaseException:                  # noqa: BLE001
                pass
            os._exit(code)
    how, code = None, None
    sleep = 0.002
    while True:
        wpid, status = os.waitpid(pid, os.WNOHANG)
        if wpid:
            if os.WIFSIGNALED(status):
                how, code = "signal", os.WTERMSIG(status)
                if code in (signal.SIGXCPU, signal.SIGKILL):       # past RLIMIT_CPU: a runaway
                    how = "timeout"
            else:
                how, code = "exit", os.WEXITSTATUS(status)
            break
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            how = "timeout"
            break
        time.sleep(sleep)
        sleep = min(sleep * 1.5, 0.05)
    secs = time.monotonic() - t0
    rd = lambda f: f.read_text(errors="replace") if f.exists() else ""
    return how, code, rd(out_f), rd(err_f), secs


def _output_checks(args, d: Path):
    """For exit 0: the problem with the command's result, or None when it checks out."""
    import warnings
    import numpy as np
    cmd = args[0]
    try:
        if cmd == "info":
            json.loads((d / "stdout").read_text())
        elif cmd in ("convert", "compress"):
            from skelanim.io import load
            from skelanim.package.format import Package
            out = Path(args[args.index("-o") + 1])
            with Package.open(out) as pkg:
                pkg.verify()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                a = load(out)
            for c in a.clips:
                if not hasattr(c, "translations"):       # a compressed clip: verified by its chunk CRC
                    continue
                if not (np.isfinite(c.translations).all() and np.isfinite(c.rotations).all()):
                    return "output clip has NaN or inf"
        elif cmd == "bake":
            z = np.load(args[args.index("-o") + 1])
            if not all(np.isfinite(z[k]).all() for k in z.files if z[k].dtype.kind == "f"):
                return "baked NaN or inf"
    except Exception as e:  # noqa: BLE001
        return f"result does not check out: {type(e).__name__}: {e}"
    return None


def classify(args, how, code, stdout, stderr, must_fail, d):
    if how == "timeout":
        return "hang"
    if how == "signal":
        return "crash"
    if code == 0:
        if must_fail is True or (must_fail == "ls" and args[0] == "ls" and "--verify" in args):
            return "garbage accepted"
        return "garbage accepted" if _output_checks(args, d) else "ok"
    if "out of memory" in stderr or "MemoryError" in stderr:
        return "memory"
    if code == 2:
        lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith(("  ", "warning", "Warning"))
                 and "Warning" not in ln]
        errs = [ln for ln in lines if ln.startswith("skelanim: error: ")]
        if errs and "Traceback" not in stderr:
            return "clean error"
    return "traceback"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--runs", type=int, default=0, help="stop after this many runs (0: only the time limit)")
    ap.add_argument("--seed", type=int, default=int(time.time()))
    ap.add_argument("--mem-mb", type=int, default=1024, help="address space a run may add (RLIMIT_AS)")
    ap.add_argument("--cpu", type=float, default=60.0, help="CPU seconds before a run counts as a hang (RLIMIT_CPU)")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="wall seconds before a run counts as a hang (blocked, not computing)")
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "skelanim-fuzz"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rnd = random.Random(a.seed)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="skelanim-fuzz-"))
    import skelanim.cli  # noqa: F401 - warm imports before forking
    seeds = make_seeds(work)
    counts = collections.Counter()
    per = collections.defaultdict(collections.Counter)
    kept = collections.Counter()
    t_end = time.monotonic() + 60 * a.minutes
    t0 = time.monotonic()
    n = 0
    while time.monotonic() < t_end and (not a.runs or n < a.runs):
        n += 1
        d = work / "run"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir()
        p, mut, must_fail = make_case(seeds, rnd, d)
        args = pick_command(p, rnd, d)
        how, code, so, se, secs = run_child(args, d, a.mem_mb << 20, a.timeout, a.cpu)
        o = classify(args, how, code, so, se, must_fail, d)
        counts[o] += 1
        per[f"{args[0]} {mut.split(':')[0]}"][o] += 1
        if o in BAD:
            key = (o, args[0], mut)
            kept[key] += 1
            if kept[key] <= 3:                    # keep a few of each kind
                case = out / f"{o.replace(' ', '_')}-{n:06d}"
                case.mkdir(parents=True, exist_ok=True)
                shutil.copy(p, case / p.name)
                (case / "command").write_text(" ".join(["skelanim", *[x.replace(str(d), str(case)) for x in args]]) + "\n")
                (case / "stderr").write_text(f"[{how} {code}, {secs:.1f} s, mutation {mut}]\n{se}")
        if n % 200 == 0:
            el = time.monotonic() - t0
            print(f"  {n} runs, {n / el:.1f}/s: " + ", ".join(f"{k} {counts[k]}" for k in OUTCOMES if counts[k]),
                  file=sys.stderr, flush=True)
    el = time.monotonic() - t0
    shutil.rmtree(work, ignore_errors=True)
    summary = {"runs": n, "seconds": round(el, 1), "seed": a.seed, "mem_mb": a.mem_mb, "cpu_s": a.cpu,
               "timeout_s": a.timeout,
               "outcomes": {k: counts[k] for k in OUTCOMES},
               "by_command_and_format": {k: dict(v) for k, v in sorted(per.items())},
               "findings": {f"{k[0]} | {k[1]} | {k[2]}": v for k, v in sorted(kept.items())},
               "kept_in": str(out)}
    if a.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"skelanim fuzz: {n} runs in {el / 60:.1f} min (seed {a.seed}, cap +{a.mem_mb} MiB, "
              f"{a.cpu:g} CPU s, {a.timeout:g} wall s)")
        for k in OUTCOMES:
            print(f"  {k:17} {counts[k]:7d}")
        print("  by command and format:")
        for k, v in sorted(per.items()):
            print(f"    {k:16} " + ", ".join(f"{o} {v[o]}" for o in OUTCOMES if v[o]))
        for k, v in sorted(kept.items()):
            print(f"  FOUND {v}x {k[0]}: {k[1]} on {k[2]} (see {out})")
    return 1 if any(counts[k] for k in BAD) else 0


if __name__ == "__main__":
    sys.exit(main())
