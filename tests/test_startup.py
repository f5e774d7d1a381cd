"""Start-up, structurally (no timing asserts; timings are `skelanim bench` rows): what `info` imports,
where the compiled kernels are cached, that a second process or a reinstalled copy of the package
compiles nothing, that an edit in a kernel's dependency recompiles it, that Numba's set-up skips
SciPy, and that the background warm-up compiles everything a crowd's update then takes.

Every subprocess that compiles uses its own empty cache folder (SKELANIM_CACHE_DIR) and one small
kernel, so nothing here depends on the state of the user's cache.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import asset, patch_bench

SRC = Path(__file__).resolve().parents[1] / "src"

numba = pytest.importorskip("numba")

HEAVY = ("numba", "llvmlite", "scipy", "moderngl", "glfw", "tqdm", "ufbx", "PIL", "imageio", "torch")


def _run(code, pythonpath, cache=None, args=()):
    env = {k: v for k, v in os.environ.items() if k not in ("SKELANIM_CACHE_DIR", "NUMBA_CACHE_DIR")}
    env["PYTHONPATH"] = str(pythonpath)
    if cache is not None:
        env["SKELANIM_CACHE_DIR"] = str(cache)
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def _copy_package(dst):
    shutil.copytree(SRC / "skelanim", dst / "skelanim", ignore=shutil.ignore_patterns("__pycache__"))
    return dst


@pytest.mark.parametrize("rel", ["bvh/pybvh_bvh_test1.bvh", "gltf/RobotExpressive_raylib.glb"])
def test_info_imports_no_heavy_module(rel):
    path = asset(rel)
    out = _run("import sys, io, contextlib\n"
               "from skelanim.cli import main\n"
               "with contextlib.redirect_stdout(io.StringIO()) as f:\n"
               "    rc = main(['info', sys.argv[1]])\n"
               "assert rc == 0 and 'joints' in f.getvalue(), (rc, f.getvalue())\n"
               f"print([m for m in {HEAVY!r} if m in sys.modules])", SRC, args=[path])
    assert out.strip() == "[]", out


KERNEL = r"""
import json, sys, numpy as np
from skelanim import _jit
from skelanim.runtime import _numba_kernels as k
W = np.arange(12, dtype=np.float32).reshape(4, 3)
out = np.empty((2, 3), np.float32)
k.lerp_rows(W, np.array([0, 1]), np.array([1, 3]), np.array([0.5, 0.25], np.float32), out)
assert np.allclose(out, [[1.5, 2.5, 3.5], [4.5, 5.5, 6.5]]), out
W.flags.writeable = False                        # asset data is read-only: the same specialization
k.lerp_rows(W, np.array([0, 1]), np.array([1, 3]), np.array([0.5, 0.25], np.float32), out)
assert len(k.lerp_rows.signatures) == 1, k.lerp_rows.signatures
import skelanim.runtime._parallel_kernels, skelanim.compress._sampler, skelanim.compress.bits
keys = {m: _jit._key(m) for m in ("skelanim.runtime._numba_kernels", "skelanim.runtime._parallel_kernels",
                                  "skelanim.compress._sampler", "skelanim.compress.bits")}
st = k.lerp_rows.stats
print(json.dumps({"hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values()),
                  "cache": k.lerp_rows._cache.cache_path, "keys": keys}))
"""


def test_kernel_cache_is_outside_the_package_and_survives_a_reinstall(tmp_path):
    cache = tmp_path / "cache"
    a = _copy_package(tmp_path / "install_a")
    first = json.loads(_run(KERNEL, a, cache))
    assert first["misses"] >= 1 and first["hits"] == 0          # an empty cache: compiled
    assert Path(first["cache"]).is_relative_to(cache / "numba")
    assert list(Path(first["cache"]).glob("_numba_kernels.lerp_rows-*.nbi"))
    assert not list(a.rglob("*.nbi")) and not list(a.rglob("*.nbc"))   # nothing next to the sources
    second = json.loads(_run(KERNEL, a, cache))
    assert second["hits"] >= 1 and second["misses"] == 0        # a second process compiles nothing
    # the same sources installed at another path (a reinstall, another venv): still nothing to compile
    b = _copy_package(tmp_path / "install_b")
    moved = json.loads(_run(KERNEL, b, cache))
    assert moved["hits"] >= 1 and moved["misses"] == 0 and moved["keys"] == first["keys"]
    # an edit in _numba_kernels.py: its kernels and every kernel file using them (the multi-threaded
    # wrappers call them, the compressed sampler inlines its slerp) get a new key; others keep theirs
    nk = b / "skelanim" / "runtime" / "_numba_kernels.py"
    nk.write_text(nk.read_text() + "\n# edited\n")
    edited = json.loads(_run(KERNEL, b, cache))
    assert edited["misses"] >= 1 and edited["hits"] == 0
    k0, k1 = first["keys"], edited["keys"]
    for m in ("skelanim.runtime._numba_kernels", "skelanim.runtime._parallel_kernels", "skelanim.compress._sampler"):
        assert k0[m] != k1[m], m
    assert k0["skelanim.compress.bits"] == k1["skelanim.compress.bits"]


def test_numba_setup_skips_scipy_and_keeps_blas_flag(tmp_path):
    out = _run(r"""
import importlib.util, sys, numpy as np
from skelanim.runtime import _kernels
assert _kernels.available()
W = np.ones((2, 2), np.float32); o = np.empty((1, 2), np.float32)
_kernels.lerp_rows(W, np.array([0]), np.array([1]), np.array([0.5], np.float32), o)
from numba.np import arraymath, linalg
print("scipy.linalg" in sys.modules, arraymath._HAVE_BLAS == (importlib.util.find_spec("scipy.linalg") is not None),
      arraymath.ensure_blas is linalg.ensure_blas)
""", SRC, tmp_path / "cache")
    assert out.split() == ["False", "True", "True"], out


def test_background_warmup_compiles_what_the_update_takes(tmp_path):
    """On an empty cache, the warm-up of a crowd compiles what its updates on the compiled path then
    take (it ran the same code path, at the same size class): they compile nothing more."""
    out = _run(r"""
import json, numpy as np, skelanim
from skelanim import _jit
from skelanim.runtime import _kernels
from skelanim.bench import synthetic_skeleton, synthetic_clips
sk = synthetic_skeleton(12)
clips = synthetic_clips(sk, 2, 10)
crowd = skelanim.Crowd(sk, clips, 40, clip=np.arange(40) % 2)
crowd.crossfade_to(np.arange(40) % 2 == 0, duration=1.0)
w0 = crowd.update(1 / 60).world.copy()           # the NumPy path while the kernels load
assert _kernels.wait()
ds = _jit.registered("skelanim.runtime.")
before = sum(sum(d.stats.cache_misses.values()) for d in ds)
crowd.update(0.0)
f1 = crowd.evaluate()
w1 = f1.world
# the general path's world and skinning kernels: an update that begins while the warm-up is still
# loading takes that path, and compiled them uncached once the warm-up ended mid-update
from skelanim.runtime import pose_to_world, skinning_matrices
skinning_matrices(sk, pose_to_world(sk, f1.pose))
after = sum(sum(d.stats.cache_misses.values()) for d in ds)
print(json.dumps({"new_compiles": after - before, "warm_compiles": before, "diff": float(np.abs(w1 - w0).max())}))
""", SRC, tmp_path / "cache")
    d = json.loads(out)
    assert d["warm_compiles"] >= 3 and d["new_compiles"] == 0 and d["diff"] < 1e-4, d


def test_cold_start_rows_use_a_fresh_cache_then_the_same_one(monkeypatch):
    """The cold_start row's process gets an empty SKELANIM_CACHE_DIR, the warm_start row's the one
    the cold run filled, and the folder is removed after (the real script compiles for minutes:
    stood in for by one that reports what it finds in the folder, then adds a file)."""
    from skelanim import bench
    patch_bench(monkeypatch, "_CROWD_START", r"""
import os
d = os.environ["SKELANIM_CACHE_DIR"]
n = len(os.listdir(d))
open(os.path.join(d, "entry"), "w").close()
print(n, 0.001, 0.002, 0.003, 0.004)
""")
    import tempfile
    made = []
    real = tempfile.mkdtemp
    monkeypatch.setattr(tempfile, "mkdtemp", lambda **kw: made.append(real(**kw)) or made[-1])
    rows = bench.cold_start_rows()
    assert len(made) == 1 and not os.path.exists(made[0])
    assert [r["stage"] for r in rows] == ["cold_start", "warm_start"]
    assert rows[0]["import_setup_ms"] == 0 and rows[1]["import_setup_ms"] == 1000
    for r in rows:
        assert r["ms_per_frame"] == 1.0 and r["numba_ready_ms"] == 3.0 and r["process_ms"] > 0
        assert r["process_cpu_ms"] > 0


def test_first_compression_says_it_compiles(tmp_path, monkeypatch):
    """``compress_asset`` with a progress callback says, before the first clip, that the encoder's
    kernels compile now when the on-disk cache holds none for their current sources
    (``_jit.cached``: the module's key folder with an index file), and says nothing once it does."""
    from skelanim import _jit
    from skelanim.builtin import character
    from skelanim.compress import CompressionSettings, _reach, _refine_kernels, _trial_kernels, codec
    monkeypatch.setenv("SKELANIM_CACHE_DIR", str(tmp_path))
    assert not _jit.cached(_trial_kernels.__name__) and not codec._encoder_cached()
    monkeypatch.setattr(codec, "compress_clip", lambda sk, c, st: (c, {}))       # the notice, not the work
    said = []
    codec.compress_asset(character(), CompressionSettings(), progress=said.append)
    assert "compiling the encoder's kernels" in said[0] and "skelanim warmup" in said[0]
    assert said[1].startswith("compressing clip 1/")
    for mod in (_trial_kernels, _refine_kernels, _reach):
        folder = _jit.cache_dir() / f"{mod.__name__}-{_jit._key(mod.__name__)}"
        folder.mkdir(parents=True)
        (folder / "kernel.nbi").write_bytes(b"")
    assert codec._encoder_cached()
    said.clear()
    codec.compress_asset(character(), CompressionSettings(), progress=said.append)
    assert said and all(s.startswith("compressing clip") for s in said)


def test_a_warmup_still_compiling_at_exit_is_said_not_silent():
    """At exit the interpreter waits for a background warm-up still compiling (never stopped
    mid-compile); a wait longer than EXIT_NOTICE_S says why on stderr instead of looking like a hang;
    a short one (or none) says nothing."""
    import io
    import threading
    import time
    from skelanim.runtime import _kernels
    out = io.StringIO()
    t = threading.Thread(target=time.sleep, args=(0.3,))
    t.start()
    _kernels._join_at_exit(t, out, notice_s=0.05)
    assert not t.is_alive() and "finishing the one-time compilation" in out.getvalue()
    quick = io.StringIO()
    t = threading.Thread(target=time.sleep, args=(0.01,))
    t.start()
    _kernels._join_at_exit(t, quick, notice_s=1.0)
    assert not t.is_alive() and quick.getvalue() == ""
    _kernels._join_at_exit(t, quick)            # a finished thread: nothing
    assert quick.getvalue() == ""


def test_warmup_compiles_the_meshopt_decoders(tmp_path):
    """``skelanim warmup`` compiles the EXT_meshopt_compression kernels too: on an empty cache, after
    its meshopt step, decoding other streams (8-byte vertices, 16-bit triangles, a longer index
    sequence) compiles nothing more, and a new process loads them from the cache."""
    code = r"""
import json, sys
from skelanim import _jit
from skelanim.offline import _meshopt_kernels
from skelanim.offline.meshopt import decode_buffer_view
from skelanim.warmup import _exercise_meshopt
ds = _jit.registered("skelanim.offline._meshopt_kernels")
miss = lambda: sum(sum(d.stats.cache_misses.values()) for d in ds)
hits = lambda: sum(sum(d.stats.cache_hits.values()) for d in ds)
_exercise_meshopt()
warm = miss()
decode_buffer_view(bytes([0xa0]) + bytes(8) + bytes(24) + bytes(range(1, 9)), 2, 8, "ATTRIBUTES")
decode_buffer_view(bytes([0xe1, 0xf0, 0x00, 0xf0, 0x00]) + bytes(16), 12, 2, "TRIANGLES")
decode_buffer_view(bytes([0xd1]) + bytes(40) + bytes(4), 40, 2, "INDICES")
print(json.dumps({"warm": warm, "more": miss() - warm, "hits": hits()}))
"""
    first = json.loads(_run(code, SRC, tmp_path / "cache"))
    assert first["warm"] >= 3 and first["more"] == 0 and first["hits"] == 0, first
    again = json.loads(_run(code, SRC, tmp_path / "cache"))
    assert again["warm"] == 0 and again["more"] == 0 and again["hits"] >= 3, again


def test_full_warmup_runs_every_exercise(monkeypatch):
    """``warmup()`` runs the crowd, the rest (skinning, morphs, compressed clips), the encoder and
    the meshopt decoders; ``warmup(full=False)`` the crowd only (each stood in for by a recorder)."""
    from skelanim import warmup as w
    from skelanim.playback import layers
    calls = []
    monkeypatch.setattr(layers, "exercise_crowd", lambda n: calls.append(f"crowd {n}"))
    for name in ("_exercise_rest", "_exercise_encoder", "_exercise_meshopt"):
        monkeypatch.setattr(w, name, lambda name=name: calls.append(name))
    from skelanim import _jit
    monkeypatch.setattr(_jit, "load_cached", lambda ds: None)
    w.warmup()
    assert calls == ["crowd 2", "crowd 1000000", "_exercise_rest", "_exercise_encoder", "_exercise_meshopt"]
    calls.clear()
    w.warmup(full=False)
    assert calls == ["crowd 2", "crowd 1000000"]


def test_wait_for_kernels_blocks_until_the_compiled_path_serves():
    """A game's first frames after making a crowd took the NumPy path for the ~0.3 s the cached
    kernels load in the background (10-100 ms an update for 100 characters): ``wait_for_kernels``
    blocks until they are in; the updates then run compiled."""
    out = _run(r"""
import json, skelanim
from skelanim.builtin import character
from skelanim.runtime import _kernels
b = character()
cr = skelanim.Crowd(b.skeleton, b.clips, 100, clip="walk")
before = _kernels.ready()
ok = skelanim.wait_for_kernels()
print(json.dumps({"before": before, "ok": ok, "after": _kernels.ready()}))
""", SRC)
    d = json.loads(out)
    assert d["ok"] is True and d["after"] is True, d
    assert "wait_for_kernels" in __import__("skelanim").__all__
