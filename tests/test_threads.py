"""Thread count option and the multi-threaded kernels (issue 16).

Every threaded kernel is checked against the NumPy reference path (independent code: vectorized
trigonometric slerp, matmul chains, einsum skinning), with the block split forced to 3 blocks so the
partition is exercised whatever the core count, and the public calls at 1 and at 2 threads.
"""
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import skelanim
from skelanim.errors import DataError
from skelanim.threads import packs_wakeups
from skelanim.bench import synthetic_skeleton, synthetic_clips
from skelanim.clip import ClipBank
from skelanim.runtime import blend2, pose_to_world, skinning_matrices, skin_lbs, skin_dqs, Pose
from skelanim.runtime import _kernels
from skelanim.runtime.blending import blend_layers
from skelanim.skeleton import Skeleton

pytestmark = pytest.mark.skipif(not _kernels.available(), reason="numba missing: only the NumPy path exists")
N = 40          # characters: split into blocks by the threads2 fixture and the forced-block test


@pytest.fixture(scope="module")
def crowd():
    sk = synthetic_skeleton(J=13)
    bank = ClipBank(synthetic_clips(sk, frames=12))
    rng = np.random.default_rng(5)
    ta, tb = rng.uniform(0, bank.durations[0], N), rng.uniform(0, bank.durations[1], N)
    ca = bank.frame_coords(np.zeros(N, np.int64), ta)
    A = bank.sample(np.zeros(N, np.int64), ta)
    B = bank.sample(np.ones(N, np.int64), tb)
    f = rng.uniform(0, 1, N).astype(np.float32)
    return sk, bank, ca, A, B, f


def _close(a, b, tol=2e-6):
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, atol=tol)


def _qclose(a, b, tol=2e-6):
    d = np.abs(np.sum(np.asarray(a, np.float64) * b, -1))      # q and -q: one rotation
    assert (1 - d).max() < tol


def test_forced_blocks_match_numpy_reference(crowd):
    from skelanim.runtime import _parallel_kernels as P
    sk, bank, (f0, f1, al), A, B, f = crowd
    arrs = (bank.translations, bank.rotations, bank.scales)
    out = [np.empty_like(x) for x in A]
    P._sample_par(*arrs, f0, f1, al, *out, 3)
    ref = skelanim.runtime.sample_frames(*arrs, f0, f1, al, backend="numpy")
    _close((out[0], out[2]), (ref[0], ref[2]))
    _qclose(out[1], ref[1])
    P._blend_par(*A, *B, f, *out, 3)
    ref = blend2(A, B, f, backend="numpy")
    _close((out[0], out[2]), (ref[0], ref[2]))
    _qclose(out[1], ref[1])
    P._blend_nlerp_par(*A, *B, f, *out, 3)
    ref = blend2(A, B, f, backend="numpy", rotation="nlerp")
    _close(out, ref)
    w = np.empty((N, sk.num_joints, 4, 4), np.float32)
    P._pose_to_world_par(*A, sk.parents, w, 3)
    np.testing.assert_allclose(w, pose_to_world(sk, A, backend="numpy"), atol=1e-5)
    m = np.empty_like(w)
    P._affine_mul_par(w, sk.inverse_bind, m, 3)
    np.testing.assert_allclose(m, np.matmul(w, sk.inverse_bind), atol=1e-5)


def test_threaded_calls_match_reference_and_one_thread(crowd, threads2):
    sk, bank, ca, A, B, f = crowd
    two = [bank.sample(np.zeros(N, np.int64), np.linspace(0, 0.3, N)), blend2(A, B, f),
           blend2(A, B, f, rotation="nlerp"), pose_to_world(sk, A)]
    skelanim.set_threads(1)
    one = [bank.sample(np.zeros(N, np.int64), np.linspace(0, 0.3, N)), blend2(A, B, f),
           blend2(A, B, f, rotation="nlerp"), pose_to_world(sk, A)]
    for x, y in zip(two, one):                 # the same code per character: bit for bit
        for a, b in zip(x if isinstance(x, tuple) else (x,), y if isinstance(y, tuple) else (y,)):
            assert np.array_equal(a, b)
    np.testing.assert_allclose(two[3], pose_to_world(sk, A, backend="numpy"), atol=1e-5)


@pytest.mark.parametrize("rotation", ["slerp", "nlerp"])
def test_dynamic_chunks_cover_every_character_once(crowd, rotation):
    """The threaded blend hands out chunks of characters from an atomic counter: with more chunks
    than threads (here 40 characters in chunks of 8 over 1, 2 and 3 blocks) every character is
    written, and exactly as the one-thread kernel writes it (outputs start as NaN, so a skipped
    chunk shows)."""
    from skelanim.runtime import _parallel_kernels as P
    from skelanim.runtime import _numba_kernels as K
    sk, bank, ca, A, B, f = crowd
    serial = [np.full_like(x, np.nan) for x in A]
    assert (K.blend if rotation == "slerp" else K.blend_nlerp)(*A, *B, f, *serial)
    ref = blend2(A, B, f, backend="numpy", rotation=rotation)
    _close((serial[0], serial[2]), (ref[0], ref[2]))
    _qclose(serial[1], ref[1])
    par = P._blend_par if rotation == "slerp" else P._blend_nlerp_par
    for blocks in (1, 2, 3):
        out = [np.full_like(x, np.nan) for x in A]
        assert par(*A, *B, f, *out, blocks)
        for x, y in zip(out, serial):
            assert np.array_equal(x, y)


def test_guided_home_ranges_cover_every_character_once_in_shrinking_chunks():
    """The per-character kernels' scheduler (``_span`` / ``_bounds``): thread b's home range is its
    share of the characters in whole groups of q; it is handed out in chunks that halve as they go,
    down to MIN_CHUNK characters (bar a range's last). Replayed in one thread: a thread alone takes
    its own range in order and then every other range in turn (the others, late, find nothing
    left); threads taking turns take exactly their own ranges. Every character is handed out
    exactly once, and every chunk but a range's last starts and ends on a group boundary."""
    from numba import njit
    from skelanim.runtime._parallel_kernels import LINE, MIN_CHUNK, _span

    @njit
    def alone(nb_, N, q, first):
        counters = np.zeros(nb_ * LINE, np.int64)
        got = []
        for b in [first] + [x for x in range(nb_) if x != first]:
            lo, hi, k = _span(counters, b, 0, nb_, N, q)
            while lo < hi:
                got.append((b, lo, hi))
                lo, hi, k = _span(counters, b, k, nb_, N, q)
        return got

    @njit
    def turns(nb_, N, q):
        counters = np.zeros(nb_ * LINE, np.int64)
        got = []
        ks = np.zeros(nb_, np.int64)
        done = np.zeros(nb_, np.bool_)
        while not done.all():
            for b in range(nb_):
                if done[b]:
                    continue
                lo, hi, ks[b] = _span(counters, b, ks[b], nb_, N, q)
                if lo >= hi:
                    done[b] = True
                else:
                    got.append((b, lo, hi))
        return got

    for nb_, N, q in ((2, 1000, 1), (2, 1000, 4), (3, 1001, 4), (4, 130, 1), (2, 7, 4), (2, 1, 1)):
        U = -(-N // q)
        home = [(b * U // nb_ * q, min((b + 1) * U // nb_ * q, N)) for b in range(nb_)]
        for first in range(nb_):
            got = alone(nb_, N, q, first)
            assert {b for b, _, _ in got} <= {first}
            spans = [(lo, hi) for _, lo, hi in got]
            owner = [next(v for v in range(nb_) if home[v][0] <= lo < home[v][1]) for lo, _ in spans]
            ranges = [v for n, v in enumerate(owner) if n == 0 or owner[n - 1] != v]
            assert ranges == [v for v in ((first + k) % nb_ for k in range(nb_)) if home[v][0] < home[v][1]]
            for v in ranges:                         # each range in turn, tiled in order by its chunks
                mine = [sp for sp, o in zip(spans, owner) if o == v]
                assert mine[0][0] == home[v][0] and mine[-1][1] == home[v][1]
                assert all(a[1] == c[0] for a, c in zip(mine, mine[1:]))
                sizes = [hi - lo for lo, hi in mine]
                assert all(x >= y for x, y in zip(sizes, sizes[1:-1]))      # halving, bar the last
                assert all(x >= MIN_CHUNK for x in sizes[:-1])
                assert all(lo % q == 0 for lo, _ in mine)
            covered = np.zeros(N, np.int64)
            for lo, hi in spans:
                covered[lo:hi] += 1
            assert (covered == 1).all()
        got = turns(nb_, N, q)
        covered = np.zeros(N, np.int64)
        for _, lo, hi in got:
            covered[lo:hi] += 1
        assert (covered == 1).all()
        if N % (nb_ * q) == 0:          # even ranges: each thread takes exactly its own (an uneven
            for b in range(nb_):        # range's last chunk may go to a thread done first)
                assert sorted((lo, hi) for x, lo, hi in got if x == b)[0][0] == home[b][0]
                assert sum(hi - lo for x, lo, hi in got if x == b) == home[b][1] - home[b][0]

@pytest.mark.parametrize("threads", [1, 2])
def test_blend_rejects_non_finite_factors_and_writes_nothing(crowd, threads2, threads):
    """A NaN or inf factor raises DataError on the compiled path too (checked inside the kernel, as
    bits, since fastmath code may assume no NaN) and leaves ``out`` as it was, strided or not."""
    sk, bank, ca, A, B, f = crowd
    skelanim.set_threads(threads)
    for bad in (np.nan, np.inf, -np.inf):
        g = f.copy()
        g[N // 2 + 3] = bad
        for strided in (False, True):
            out = Pose(*(np.full(x.shape + (2,), 7.0, np.float32)[..., 0] if strided else np.full_like(x, 7.0) for x in A))
            for rotation in ("slerp", "nlerp"):
                with pytest.raises(DataError, match="NaN or inf"):
                    blend2(A, B, g, out=out, rotation=rotation)
                assert all((x == 7.0).all() for x in out)
        with pytest.raises(DataError, match="NaN or inf"):
            blend2(A, B, bad)                                     # a scalar factor
    # a scalar, a float64 list and a strided factor take the same kernel as the (N,) float32 array
    full = blend2(A, B, np.full(N, 0.25, np.float32))
    for fac in (0.25, [0.25] * N, np.full(2 * N, 0.25, np.float32)[::2]):
        assert all(np.array_equal(x, y) for x, y in zip(blend2(A, B, fac), full))


def test_threaded_inherit_and_layers_match_reference(crowd, threads2):
    sk, bank, ca, A, B, f = crowd
    J = sk.num_joints
    mode = np.zeros(J, np.uint8)
    mode[3::4] = 1                                   # ufbx "ignore parent scale" on some joints
    sk2 = Skeleton.build(list(sk.names), sk.parents, sk.rest_translations, sk.rest_rotations,
                         inherit_mode=mode)[0]
    scaled = Pose(A.translations, A.rotations, np.random.default_rng(1).uniform(0.5, 2, A.scales.shape).astype(np.float32))
    np.testing.assert_allclose(pose_to_world(sk2, scaled), pose_to_world(sk2, scaled, backend="numpy"), atol=2e-5)
    layers = Pose(*(np.stack([a, b]) for a, b in zip(A, B)))
    rows = np.tile(np.arange(N)[:, None], (1, 2))
    w = np.stack([np.ones(N), f], 1).astype(np.float32)
    masks = np.ones((1, J), np.float32)
    rest = Pose(sk.rest_translations, sk.rest_rotations, np.ones((J, 3), np.float32))
    args = (layers, rows, w, masks, np.zeros((N, 2), np.int64), np.zeros((N, 2), np.int8), rest)
    got, ref = blend_layers(*args), blend_layers(*args, backend="numpy")
    _close((got[0], got[2]), (ref[0], ref[2]), 1e-5)
    _qclose(got[1], ref[1], 1e-5)


@pytest.mark.parametrize("each", [False, True])
def test_threaded_skinning_out_matches_reference(threads2, each):
    from skelanim.builtin import character
    ch = character()
    sk, mesh, skin = ch.skeleton, ch.meshes[0], ch.skins[0]
    n = 3
    mats = skinning_matrices(sk, pose_to_world(sk, ch.clips[1].sample(np.linspace(0, 0.7, n))))
    pos = mesh.positions if not each else mesh.positions[None] + np.random.default_rng(2).normal(0, 0.01, (n,) + mesh.positions.shape).astype(np.float32)
    out, onrm = np.full((n, mesh.num_vertices, 3), np.nan, np.float32), np.empty((n, mesh.num_vertices, 3), np.float32)
    p, nn = skin_lbs(mats, pos, skin.joints, skin.weights, mesh.normals, out=out, out_normals=onrm)
    assert p is out and nn is onrm
    rp, rn = skin_lbs(mats, pos, skin.joints, skin.weights, mesh.normals, backend="numpy")
    np.testing.assert_allclose(out, rp, atol=2e-5)
    np.testing.assert_allclose(onrm, rn, atol=2e-5)
    dq = np.empty_like(out)
    assert skin_dqs(mats, pos, skin.joints, skin.weights, out=dq) is dq
    np.testing.assert_allclose(dq, skin_dqs(mats, pos, skin.joints, skin.weights), atol=1e-6)
    with pytest.raises(DataError, match="out must be"):
        skin_lbs(mats, pos, skin.joints, skin.weights, out=np.empty((n, 5, 3), np.float32))


def test_nlerp_blend_is_the_closed_form_and_its_error_is_bounded():
    """nlerp of rotations θ apart at factor f lies on the arc at angle atan2(f sinθ, 1 - f + f cosθ)
    (closed form); its deviation from the exact slerp angle f·θ stays under 0.92° up to θ = 90°
    (the figure documented in docs/performance.md)."""
    th = np.radians(np.linspace(1, 90, 30))
    fs = np.linspace(0, 1, 21)
    TH, F = (x.ravel() for x in np.meshgrid(th, fs))
    n = len(TH)
    a = np.tile([0, 0, 0, 1.0], (n, 1)).astype(np.float32)
    b = np.stack([np.zeros(n), np.zeros(n), np.sin(TH / 2), np.cos(TH / 2)], 1).astype(np.float32)
    pa = Pose(np.zeros((n, 1, 3), np.float32), a[:, None], np.ones((n, 1, 3), np.float32))
    pb = Pose(np.ones((n, 1, 3), np.float32), -b[:, None], np.ones((n, 1, 3), np.float32))   # other hemisphere
    r = blend2(pa, pb, F, rotation="nlerp").rotations[:, 0]
    got = 2 * np.arctan2(np.abs(r[:, 2]), np.abs(r[:, 3]))
    half = np.arctan2(F * np.sin(TH / 2), 1 - F + F * np.cos(TH / 2))
    np.testing.assert_allclose(got, 2 * half, atol=2e-6)
    assert np.degrees(np.abs(2 * half - F * TH)).max() < 0.92


def test_set_threads_and_env():
    prev = skelanim.get_threads()
    try:
        assert skelanim.set_threads(1) == 1 and skelanim.get_threads() == 1
        assert skelanim.set_threads() >= 1
    finally:
        skelanim.set_threads(prev)
    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(DataError, match="positive integer"):
            skelanim.set_threads(bad)
    code = "import skelanim; print(skelanim.get_threads())"
    env = dict(os.environ, SKELANIM_THREADS="1")
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == "1"
    env["SKELANIM_THREADS"] = "lots"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert "SKELANIM_THREADS='lots'" in r.stderr


def test_bench_rows_carry_threads():
    from skelanim import bench
    rows = bench._rows_threads("noop", 10, 5, 0, lambda: None, (1, 2))
    assert [r["threads"] for r in rows] == [1, 2] and all(r["ms_per_frame"] >= 0 for r in rows)
    assert "threads" in bench.format_table(rows).splitlines()[0]


def _tiny_clip(J=2, F=40):
    from skelanim.clip import Clip
    from skelanim.math import qnormalize
    rng = np.random.default_rng(J)
    sk, _ = Skeleton.build([f"j{i}" for i in range(J)], [-1] + list(range(J - 1)),
                           rng.normal(0, .1, (J, 3)).astype(np.float32), qnormalize(rng.normal(size=(J, 4))).astype(np.float32))
    ph = np.linspace(0, 2 * np.pi, F)[:, None, None]
    r = qnormalize(sk.rest_rotations[None] + 0.2 * np.sin(ph + rng.uniform(0, 6, (1, J, 4)))).astype(np.float32)
    t = (sk.rest_translations[None] + 0.01 * np.cos(ph + np.zeros((1, J, 3)))).astype(np.float32)
    return sk, Clip("tiny", 29.97, t, r, np.ones((F, J, 3), np.float32))


def test_clpz_header_is_small_and_reads_version_1():
    """Issue 16: a 2-joint clip's CLPZ header is ~50 bytes (was 256: a JSON description); payloads
    written by version 1 (JSON header through package.arrays) still read, to the same clip."""
    from skelanim.compress import CompressionSettings, compress_clip
    from skelanim.compress.clip import CompressedClip
    from skelanim.compress.layout import pack_sections
    from skelanim.errors import FormatError
    from skelanim.package import arrays
    sk, c = _tiny_clip()
    cc, _ = compress_clip(sk, c, CompressionSettings())
    blob, sizes = pack_sections(cc._stored())
    kind, name, pl = cc.to_chunk()
    assert len(pl) - len(blob) <= 64
    v1 = arrays.encode("compressed_clip", {"packed": blob}, {"fps": cc.fps, "num_frames": cc.num_frames,
                                                              "num_joints": cc.num_joints, **cc.meta, "sizes": sizes})
    assert len(v1) - len(blob) >= 240
    t = np.random.default_rng(0).uniform(0, c.duration, 50)
    ref = cc.sample(t)
    for payload in (pl, v1):
        back = CompressedClip.from_payload("tiny", payload)
        assert back.fps == cc.fps == 29.97 and back.meta == cc.meta and back.num_frames == c.num_frames
        for x, y in zip(back.sample(t), ref):
            assert np.array_equal(x, y)
    for bad in (pl[:7], pl[:14], pl[:-8], pl[:5] + b"\x80" + pl[6:]):
        with pytest.raises(FormatError, match="tiny|section"):
            CompressedClip.from_payload("tiny", bad)


_WAIT_PROBE = r"""
import os, sys, numpy as np, skelanim
if os.environ.get("PROBE_PACK_KNOB"):             # the kernel knob read as another kernel's
    import skelanim.threads
    skelanim.threads.PACK_KNOB = os.environ["PROBE_PACK_KNOB"]
from skelanim.bench import synthetic_skeleton, synthetic_clips
from skelanim.clip import ClipBank
from skelanim.runtime import pose_to_world
mask = sorted(os.sched_getaffinity(0))
skelanim.set_threads(2)
sk = synthetic_skeleton(J=9)
bank = ClipBank(synthetic_clips(sk, frames=8))
n = 400                                           # above the one-thread cut-off: the pool starts
pose = bank.sample(np.zeros(n, np.int64), np.linspace(0, bank.durations[0], n))
w = pose_to_world(sk, pose)
import threading
other = []                         # a second Python thread's first threaded call (libgomp binds it)
def run_other():
    pose_to_world(sk, pose)
    other.append(sorted(os.sched_getaffinity(0)) == mask)
th = threading.Thread(target=run_other); th.start(); th.join()
late = []                          # a thread started afterwards inherits the caller's mask
th = threading.Thread(target=lambda: late.append(sorted(os.sched_getaffinity(0)) == mask)); th.start(); th.join()
kept = sorted(os.sched_getaffinity(0)) == mask and other[0] and late[0]
from skelanim.threads import beside          # a job beside runs its kernels at one thread: no team of its own
n0 = len(os.listdir("/proc/self/task"))
job = beside(lambda: (pose_to_world(sk, pose), sorted(os.sched_getaffinity(0)) == mask,
                      len(os.listdir("/proc/self/task")))).result()
lone = job[1] and job[2] <= n0 + 1           # its own thread only (no OpenMP workers started for it)
def allowed(t):
    try:
        return open(f"/proc/self/task/{t}/status").read().split("Cpus_allowed_list:")[1].split()[0]
    except OSError:                # the thread ended meanwhile (e.g. the background warm-up): ENOENT,
        return None                # or ESRCH when it ends between the open and the read
tasks = [a for a in map(allowed, os.listdir("/proc/self/task")) if a is not None]
left = [k for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_PROC_BIND") if k in os.environ]
print(skelanim.thread_wait(), kept, ",".join(tasks), ",".join(left) or "-", lone)
np.save(sys.argv[1], w)
"""


def _probe(tmp_path, name, **env):
    e = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_PROC_BIND",
                                                          "OMP_PLACES", "SKELANIM_THREAD_WAIT", "SKELANIM_THREADS")}
    e.update(env)
    out = tmp_path / f"{name}.npy"
    r = subprocess.run([sys.executable, "-c", _WAIT_PROBE, str(out)], env=e, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    mode, mask_kept, tasks, left, lone = r.stdout.strip().split(" ")
    assert lone == "True", "a job beside must keep its CPU mask and start no OpenMP team of its own"
    return mode, mask_kept == "True", tasks.split(","), "" if left == "-" else left, np.load(out)


def test_thread_wait_modes_bind_workers_only_and_leave_the_environment(tmp_path):
    """spin binds each OpenMP worker to one core but gives the calling thread its CPU mask back and
    leaves no OpenMP variable behind; sleep binds nothing; brief binds like spin where the kernel
    packs woken threads onto busy vCPUs (the knob read as 15) and nothing elsewhere (read as 0); the
    user's OpenMP settings win. (One core, or no OpenMP layer: there is nothing to bind, and the
    rest still holds.)"""
    binds = _omp_available() and len(os.sched_getaffinity(0)) >= 2 and sys.platform.startswith("linux")
    spin, kept, tasks, left, w_spin = _probe(tmp_path, "spin", SKELANIM_THREAD_WAIT="spin")
    assert spin == "spin" and kept, "every calling thread (and the threads started later) must keep its CPU mask"
    assert left == "", f"OpenMP variables left in the environment: {left}"
    if binds:
        assert any("-" not in t and "," not in t for t in tasks), f"no worker bound to one core: {tasks}"
    sleep, kept, tasks, left, w_sleep = _probe(tmp_path, "sleep", SKELANIM_THREAD_WAIT="sleep")
    assert sleep == "sleep" and kept and left == ""
    if binds:
        assert all("-" in t or "," in t for t in tasks), f"sleep mode binds no thread: {tasks}"
    np.testing.assert_array_equal(w_spin, w_sleep)          # same kernels, same bits
    brief, kept, tasks, left, w_brief = _probe(tmp_path, "brief")                   # the default
    assert brief == "brief" and kept and left == ""
    np.testing.assert_array_equal(w_brief, w_sleep)
    for packs in (False, True):             # a kernel that packs woken threads onto busy vCPUs: bound
        (tmp_path / "knob").write_text("15" if packs else "0")
        brief, kept, tasks, left, w_brief = _probe(tmp_path, "brief", PROBE_PACK_KNOB=str(tmp_path / "knob"))
        assert brief == "brief" and kept and left == ""
        if binds and packs:
            assert any("-" not in t and "," not in t for t in tasks), f"no worker bound to one core: {tasks}"
        elif binds:
            assert all("-" in t or "," in t for t in tasks), f"brief mode binds no thread here: {tasks}"
        np.testing.assert_array_equal(w_brief, w_sleep)
    user, *_ = _probe(tmp_path, "user", OMP_WAIT_POLICY="active", SKELANIM_THREAD_WAIT="spin")
    assert user == "user"                                     # the user's OpenMP settings win


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="libgomp's OMP_DISPLAY_ENV output (Linux)")
def test_thread_wait_modes_reach_the_openmp_runtime():
    """What libgomp itself says it runs with (OMP_DISPLAY_ENV, printed when it loads): sleep never
    spins, brief spins 10,000 times (~0.13 ms here) unbound (bound one per core where the kernel
    packs woken threads onto busy vCPUs), spin 30,000 times bound one per core, and the default is
    DEFAULT_WAIT's."""
    if not _omp_available():
        pytest.skip("no OpenMP threading layer in this Numba")
    from skelanim.threads import DEFAULT_WAIT
    code = "import skelanim; skelanim.set_threads(2); print(skelanim.thread_wait())"
    base = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_PROC_BIND",
                                                             "OMP_PLACES", "SKELANIM_THREAD_WAIT", "NUMBA_THREADING_LAYER")}
    seen = {}
    for mode in ("sleep", "brief", "spin", None):
        env = dict(base, OMP_DISPLAY_ENV="VERBOSE", **({"SKELANIM_THREAD_WAIT": mode} if mode else {}))
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        icv = dict(re.findall(r"^\s*(GOMP_SPINCOUNT|OMP_PROC_BIND) = '([^']*)'", r.stderr, re.M))
        seen[mode] = (r.stdout.strip(), icv.get("GOMP_SPINCOUNT"), icv.get("OMP_PROC_BIND"))
    assert seen["sleep"] == ("sleep", "0", "FALSE")
    assert seen["brief"] == ("brief", "10000", "SPREAD" if packs_wakeups() else "FALSE")
    assert seen["spin"] == ("spin", "30000", "SPREAD")
    assert seen[None] == seen[DEFAULT_WAIT], seen


def test_packs_wakeups_reads_the_kernel_knob(tmp_path):
    from skelanim.threads import packs_wakeups
    for text, want in (("15\n", True), ("0\n", False), ("", False), ("x", False)):
        (tmp_path / "knob").write_text(text)
        assert packs_wakeups(tmp_path / "knob") is want
    assert packs_wakeups(tmp_path / "missing") is False


def _omp_available():
    try:
        from numba.np.ufunc import omppool  # noqa: F401
        return True
    except Exception:
        return False


def test_thread_wait_rejects_bad_modes_and_late_changes():
    with pytest.raises(DataError, match="'sleep', 'brief' or 'spin'"):
        skelanim.set_thread_wait("fast")
    code = "import skelanim; skelanim.set_threads(2); print(skelanim.thread_wait())"
    env = dict(os.environ, SKELANIM_THREAD_WAIT="nap")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode != 0 and "SKELANIM_THREAD_WAIT='nap'" in r.stderr
    code = ("import skelanim, numpy as np\nskelanim.set_threads(2)\nfrom skelanim.threads import _configure_layer\n"
            "_configure_layer()\nm = skelanim.thread_wait()\nother = 'spin' if m == 'sleep' else 'sleep'\n"
            "assert skelanim.set_thread_wait(m) == m\n"
            "try:\n    skelanim.set_thread_wait(other)\nexcept skelanim.SkelanimError as e:\n    print('refused', e)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "SKELANIM_THREAD_WAIT")}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "refused" in r.stdout and "before the first threaded call" in r.stdout, r.stdout + r.stderr


def test_the_background_warm_up_prepares_the_unbinding_kernel(monkeypatch):
    """Where the workers are bound, a thread's first threaded call runs a tiny kernel to unbind the
    thread: the background warm-up compiles it (on a cold cache the main thread's first update
    compiled it: 0.23 s), and prepare_unbind does so only when there is a mask to give back."""
    from skelanim import threads
    from skelanim.runtime import _kernels
    if not _kernels.available():
        pytest.skip("numba missing")
    calls = []
    monkeypatch.setattr(threads, "prepare_unbind", lambda: calls.append(1))
    monkeypatch.setattr(_kernels, "_exercise", None)
    _kernels._warm()
    assert calls == [1]
    monkeypatch.undo()
    monkeypatch.setattr(threads, "_unbind_mask", None)
    monkeypatch.setattr(threads, "_touch", None)
    threads.prepare_unbind()
    assert threads._touch is None                      # nothing bound: nothing to compile
    monkeypatch.setattr(threads, "_unbind_mask", os.sched_getaffinity(0))
    threads.prepare_unbind()
    assert threads._touch is not None and threads._touch.signatures
