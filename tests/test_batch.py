"""Whole folders: convert / compress DIR_OR_GLOB -o OUTDIR, a process pool or a dask cluster, failures
reported and skipped, re-runs that skip up-to-date outputs, a summary (text, JSON, plot)."""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from skelanim import batch
from skelanim.io import load
from skelanim.runtime import pose_to_world


def _bvh(path, frames=24, phase=0.0):
    """A 3-joint BVH (hips -> spine -> head) with a swaying spine: the file's own numbers are the reference."""
    t = np.arange(frames) / 30.0
    lines = ["HIERARCHY", "ROOT Hips", "{", " OFFSET 0 0 0", " CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
             " JOINT Spine", " {", "  OFFSET 0 10 0", "  CHANNELS 3 Zrotation Xrotation Yrotation",
             "  JOINT Head", "  {", "   OFFSET 0 10 0", "   CHANNELS 3 Zrotation Xrotation Yrotation",
             "   End Site", "   {", "    OFFSET 0 5 0", "   }", "  }", " }", "}",
             "MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    for x in t:
        a = 30 * np.sin(2 * np.pi * x + phase)
        lines.append(f"{x * 10:.4f} 90 0 0 0 0 {a:.4f} 0 0 {a / 2:.4f} 0 {a / 3:.4f}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture()
def library(tmp_path):
    lib = tmp_path / "lib"
    _bvh(lib / "a.bvh")
    _bvh(lib / "deep" / "b.bvh", frames=40, phase=1.0)
    (lib / "deep" / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    (lib / "notes.txt").write_text("not a model")
    return lib


def test_compress_folder_pool_json_failures_and_reruns(library, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "skelanim.cli", "compress", str(library), "-o", str(out), "--max-error", "0.05",
           "--jobs", "2", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr                      # one file failed: said, and the others were done
    s = json.loads(r.stdout)                                # stdout: the JSON summary only
    assert (s["files"], s["ok"], s["skipped"], s["clips"]) == (3, 2, 0, 2)
    assert [f["input"] for f in s["failed"]] == [str(library / "deep" / "broken.bvh")]
    assert "broken.bvh" in r.stderr and "skipped" in r.stderr and "\r" not in r.stderr   # no bar in a pipe
    assert s["clips_per_s_per_core"] > 0 and s["cores"] == 2
    pa, pb = out / "a.spu", out / "deep" / "b.spu"
    assert pa.exists() and pb.exists() and not (out / "deep" / "broken.spu").exists()
    assert not list(out.rglob(".*tmp*"))
    # each package against its source file: joint positions within the reported error bound
    for src, pkg in ((library / "a.bvh", pa), (library / "deep" / "b.bvh", pb)):
        ref, got = load(src), load(pkg)
        rep = next(c for res in s["results"] if res["input"] == str(src) for c in res["clips"])
        c0, c1 = ref.clips[0], got.clips[0].to_dense()
        t = np.random.default_rng(0).uniform(0, c0.duration, 50)
        # packages are in metres (BVH: 1 cm per unit assumed, with a warning): the file's own joint
        # positions, in cm, against the package's, in m
        assert got.meta["unit_cm"] == 100.0 and ref.meta["unit_cm"] == 1.0
        res = next(res for res in s["results"] if res["input"] == str(src))
        assert any("assuming 1 cm per unit" in w for w in res.get("warnings", [])), res
        w0 = pose_to_world(ref.skeleton, c0.sample(t))[..., :3, 3]
        w1 = pose_to_world(got.skeleton, c1.sample(t))[..., :3, 3] * 100.0
        err_cm = float(np.linalg.norm(w0 - w1, axis=-1).max())
        assert err_cm <= rep["max_cm"] * 1.05 + 1e-4, (err_cm, rep["max_cm"])
        assert rep["ratio"] > 1
    # a re-run skips both up-to-date outputs; a touched input is redone (in-process, one job)
    kw = dict(compress=True, max_error=0.05, jobs=1, progress=False)
    s = batch.run_batch(str(library), out, **kw)
    assert (s["ok"], s["skipped"], len(s["failed"])) == (0, 2, 1)
    later = time.time() + 5
    os.utime(library / "a.bvh", (later, later))
    s = batch.run_batch(str(library), out, **kw)
    assert (s["ok"], s["skipped"]) == (1, 1) and s["results"][0]["input"] == str(library / "a.bvh")
    assert batch.run_batch(str(library), out, force=True, **kw)["ok"] == 2


def test_convert_glob_and_plot(library, tmp_path, capsys):
    from skelanim.cli import main
    out = tmp_path / "o"
    assert main(["-q", "convert", str(library / "**" / "?.bvh"), "-o", str(out), "--jobs", "1"]) == 0
    assert (out / "a.spu").exists() and (out / "deep" / "b.spu").exists()
    text = capsys.readouterr().out
    assert "2 files: 2 converted" in text and "(s)" not in text
    png = tmp_path / "dist.png"
    assert main(["compress", str(library / "*.bvh"), "-o", str(tmp_path / "z"), "-t", "1", "--plot", str(png)]) == 0
    assert f"wrote plot {png}" in capsys.readouterr().err
    from PIL import Image
    assert Image.open(png).size == (960, 360)
    with pytest.raises(Exception):
        batch.find_inputs(str(tmp_path / "nothing" / "*.bvh"))


def test_dask_local_cluster(library, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is in the test extra")
    # an in-process worker (processes=False) keeps the test short; the job goes through the scheduler,
    # Client.map and as_completed exactly as on a remote cluster
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        s = batch.run_batch(str(library), tmp_path / "d", compress=True, t=1.0, scheduler=cl.scheduler_address)
    assert (s["files"], s["ok"], len(s["failed"])) == (3, 2, 1)
    ref = batch.run_batch(str(library), tmp_path / "p", compress=True, t=1.0, jobs=1)
    key = lambda s: sorted((os.path.basename(r["input"]), tuple(c["bytes"] for c in r["clips"]))
                           for r in s["results"] if r["status"] == "ok")
    assert key(s) == key(ref)                         # same packages as the local pool
    assert (tmp_path / "d" / "deep" / "b.spu").exists()


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def test_outputs_in_the_input_folder_are_not_read_back(tmp_path, capsys):
    """-o the input folder (or a folder inside it): re-runs, with or without --force, never take their
    own (or an earlier run's) packages as inputs; a .spu outside the output folder is still an input."""
    from skelanim.cli import main
    sub = tmp_path / "mix" / "sub"
    _bvh(sub / "x.bvh")
    for argv in ([], [], ["--force"], []):
        assert main(["convert", str(sub), "-o", str(sub), "--jobs", "1", *argv]) == 0
        assert _tree(sub) == ["x.bvh", "x.spu"]
    err = capsys.readouterr().err
    assert "leaving out 1 .spu file in" in err and "x.spu.spu" not in err
    assert main(["compress", str(sub), "-o", str(sub), "-t", "1", "--jobs", "1", "--force"]) == 0
    assert main(["compress", str(sub), "-o", str(sub), "-t", "1", "--jobs", "1"]) == 0
    assert _tree(sub) == ["x.bvh", "x.spu"]
    # the output folder inside the input folder: left out as a whole (said once a run); mix/pkg.spu,
    # a package outside it, is an input like any other
    mix = tmp_path / "mix"
    (mix / "pkg.spu").write_bytes((sub / "x.spu").read_bytes())
    (sub / "x.spu").unlink()
    out = mix / "sub" / "out"
    capsys.readouterr()
    for argv in ([], ["--force"]):
        s = batch.run_batch(str(mix), out, jobs=1, progress=False, **({"force": True} if argv else {}))
        assert sorted(os.path.basename(r["input"]) for r in s["results"]) == ["pkg.spu", "x.bvh"]
    assert _tree(out) == ["pkg.spu", "sub/x.spu"]
    capsys.readouterr()
    s = batch.run_batch(str(mix), out, jobs=1, force=True)
    assert s["left_out"] == [str(out / "pkg.spu"), str(out / "sub" / "x.spu")]
    assert capsys.readouterr().err.count(f"leaving out the output folder {out} (2 model files)") == 1
    # the same by another spelling of the folders (relative, with ..) and for a glob
    s = batch.run_batch(str(sub / ".." / "sub"), os.path.relpath(sub), jobs=1, progress=False)
    assert [os.path.basename(r["input"]) for r in s["results"]] == ["x.bvh"]
    (sub / "x.spu").unlink()                  # (that run's output: outside `out`, it would be an input)
    s = batch.run_batch(str(mix / "**" / "*"), out, jobs=1, progress=False)
    assert sorted(os.path.basename(r["input"]) for r in s["results"]) == ["pkg.spu", "x.bvh"]
    # a half-written package of a killed run (atomic_write's temp name) is never an input
    (mix / ".pkg.99999-0.tmp.spu").write_bytes(b"SPU")
    s = batch.run_batch(str(mix), out, jobs=1, force=True, progress=False)
    assert sorted(os.path.basename(r["input"]) for r in s["results"]) == ["pkg.spu", "x.bvh"]
    assert not s["failed"]
    # nothing left to read: said, not an empty run
    with pytest.raises(batch.UsageError, match="no input files: the 2 model files found are in the output folder"):
        batch.run_batch(str(out), out, jobs=1)


def test_folder_input_with_a_package_name_as_output_is_refused(tmp_path):
    """convert DIR -o new.spu: refused (exit 2, one line, no folder made), not a folder named new.spu."""
    library = tmp_path / "lib"
    _bvh(library / "a.bvh")
    _bvh(library / "deep" / "b.bvh", frames=40)
    for name in ("new.spu", "new.glb"):
        r = subprocess.run([sys.executable, "-m", "skelanim.cli", "convert", str(library), "-o", str(tmp_path / name)],
                           capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        line, = r.stderr.strip().splitlines()
        assert line.startswith(f"skelanim: error: {tmp_path / name}: ") and "output folder" in line, line
        assert "Traceback" not in r.stderr and not (tmp_path / name).exists()
    # a folder of that name that exists, or a name typed as a folder (trailing /), is a folder
    (tmp_path / "old.spu").mkdir()
    assert batch.run_batch(str(library), tmp_path / "old.spu", jobs=1, progress=False)["ok"] == 2
    assert batch.run_batch(str(library), str(tmp_path / "new.spu") + os.sep, jobs=1, progress=False)["ok"] == 2
    assert (tmp_path / "new.spu" / "a.spu").exists()


def test_inputs_that_share_a_name_are_said_and_mapped(tmp_path, capsys):
    from skelanim.cli import main
    coll, elsewhere = tmp_path / "coll", tmp_path / "pkg"
    _bvh(coll / "walk.bvh")
    assert batch.run_batch(str(coll), elsewhere, jobs=1, progress=False)["ok"] == 1
    (elsewhere / "walk.spu").rename(coll / "walk.spu")              # a package as an input beside it
    out = tmp_path / "out"
    assert main(["convert", str(coll), "-o", str(out), "--jobs", "1", "--json"]) == 0
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    pair = {"inputs": [str(coll / "walk.bvh"), str(coll / "walk.spu")],
            "outputs": [str(out / "walk.spu"), str(out / "walk.spu.spu")]}
    assert s["same_name"] == [pair]
    assert {r["input"]: r["output"] for r in s["results"]} == dict(zip(pair["inputs"], pair["outputs"]))
    note = (f"skelanim: note: {coll / 'walk.bvh'} and {coll / 'walk.spu'} share a name: "
            f"they become {out / 'walk.spu'} and {out / 'walk.spu.spu'}")
    assert cap.err.count(note) == 1, cap.err
    assert main(["-q", "convert", str(coll), "-o", str(out), "--jobs", "1"]) == 0
    assert capsys.readouterr().err == ""                         # -q: no note


def test_compile_notice_and_each_files_warnings(library, tmp_path, capsys, monkeypatch):
    """The workers' notices reach the user: the encoder's compile notice once before the work (when
    its kernels are not cached), each file's warnings named by file; counted in the JSON; -q silent."""
    from skelanim.cli import main
    monkeypatch.setattr(batch, "_encoder_cached", lambda: False, raising=False)
    assert main(["compress", str(library), "-o", str(tmp_path / "o"), "-t", "1", "--jobs", "1", "--json"]) == 2
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    notice = [i for i, l in enumerate(lines) if l.startswith("compiling the encoder's kernels")]
    assert len(notice) == 1 and lines[notice[0] - 1].startswith("3 files to do"), cap.err
    for name in (library / "a.bvh", library / "deep" / "b.bvh"):
        assert sum(l.startswith(f"skelanim: warning: {name}: BVH has no unit") for l in lines) == 1, cap.err
    s = json.loads(cap.out)
    assert s["warnings"] == 2
    # convert needs no encoder: no notice; the kernels cached: no notice
    assert main(["convert", str(library), "-o", str(tmp_path / "c"), "--jobs", "1"]) == 2
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(batch, "_encoder_cached", lambda: True)
    assert main(["compress", str(library), "-o", str(tmp_path / "o2"), "-t", "1", "--jobs", "1"]) == 2
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(batch, "_encoder_cached", lambda: False)
    assert main(["-q", "compress", str(library), "-o", str(tmp_path / "o3"), "-t", "1", "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert "compiling" not in err and "warning" not in err


def test_quiet_failures_are_named(library, tmp_path, capfd):
    """-q --json with a failed file: the closing 'each named above' is true (the failure is named on
    stderr, as a one-file command names its error); stdout is the JSON alone."""
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "-q", "convert", str(library), "-o", str(tmp_path / "o"),
                        "--jobs", "1", "--json"], capture_output=True, text=True)
    assert r.returncode == 2
    assert json.loads(r.stdout)["failed"][0]["input"] == str(library / "deep" / "broken.bvh")
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2, r.stderr
    assert lines[0].startswith(f"skelanim: error: {library / 'deep' / 'broken.bvh'}: ") and lines[0].endswith("(skipped)")
    assert lines[1] == f"skelanim: error: {library}: 1 of 3 files failed (each named above)"
