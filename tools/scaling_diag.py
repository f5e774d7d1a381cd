"""Where a 2-thread call's time goes: per thread, the chunks it took and when it started and
finished (cycle counter, relative to the call's start), for copies of two kernels of
runtime._parallel_kernels (sample, blend) with their scheduler (guided chunks of home ranges: ``_span``)
and timing added, on the bench's inputs (1000 synthetic-67 characters), plus an empty parallel
call (the wake-up).

    PYTHONPATH=src python tools/scaling_diag.py [rounds]
"""
import sys
import time

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from skelanim import set_threads
from skelanim.clip import ClipBank
from skelanim.runtime import _numba_kernels as _nk
from skelanim.runtime._parallel_kernels import LINE, _span
from skelanim.runtime._scratch import stack_zeros
from skelanim.synthetic import synthetic_clips, synthetic_skeleton


@intrinsic
def _rdtsc(typingctx):
    def codegen(context, builder, sig, args):
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
        return builder.call(fn, [])
    return types.int64(), codegen


@nb.njit(parallel=True, _nrt=False, fastmath=True, nogil=True)
def blend_diag(aT, aR, aS, bT, bR, bS, f, oT, oR, oS, nb_, log):
    N = f.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)
    t0 = _rdtsc()
    for b in nb.prange(nb_):
        log[b, 0] = _rdtsc() - t0
        k = 0
        lo, hi, r = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.blend(aT[lo:hi], aR[lo:hi], aS[lo:hi], bT[lo:hi], bR[lo:hi], bS[lo:hi], f[lo:hi],
                      oT[lo:hi], oR[lo:hi], oS[lo:hi])
            k += 1
            lo, hi, r = _span(counters, b, r, nb_, N, 1)
        log[b, 1] = _rdtsc() - t0
        log[b, 2] = k


@nb.njit(parallel=True, _nrt=False, fastmath=True, nogil=True)
def sample_diag(T, R, S, f0, f1, alpha, oT, oR, oS, nb_, log):
    N = f0.shape[0]
    counters = stack_zeros(nb_ * LINE, np.int64)
    t0 = _rdtsc()
    for b in nb.prange(nb_):
        log[b, 0] = _rdtsc() - t0
        k = 0
        lo, hi, r = _span(counters, b, 0, nb_, N, 1)
        while lo < hi:
            _nk.sample(T, R, S, f0[lo:hi], f1[lo:hi], alpha[lo:hi], oT[lo:hi], oR[lo:hi], oS[lo:hi])
            k += 1
            lo, hi, r = _span(counters, b, r, nb_, N, 1)
        log[b, 1] = _rdtsc() - t0
        log[b, 2] = k


@nb.njit(parallel=True, _nrt=False)
def empty_par(nb_, log):
    t0 = _rdtsc()
    for b in nb.prange(nb_):
        log[b, 0] = _rdtsc() - t0


def main(rounds):
    sk = synthetic_skeleton()
    bank = ClipBank(synthetic_clips(sk)[:2])
    n = 1000
    rng = np.random.default_rng(n)
    ta, tb = rng.uniform(0, bank.durations[0], n), rng.uniform(0, bank.durations[1], n)
    f = rng.uniform(0, 1, n).astype(np.float32)
    ids = np.zeros(n, np.int64)
    A, B, out = bank.sample(ids, ta), bank.sample(ids + 1, tb), bank.sample(ids, ta)
    ca = bank.frame_coords(ids, ta)
    arrs = (bank.translations, bank.rotations, bank.scales)
    # cycles per µs
    c0, w0 = _tsc(), time.perf_counter()
    time.sleep(0.05)
    ghz = (_tsc() - c0) / (time.perf_counter() - w0) / 1e9
    set_threads(2)
    calls = {"empty": lambda log: empty_par(2, log),
             "sample": lambda log: sample_diag(*arrs, *ca, *out, 2, log),
             "blend": lambda log: blend_diag(*A, *B, f, *out, 2, log)}
    for name, fn in calls.items():
        log = np.zeros((2, 3), np.int64)
        fn(log)
        rows = []
        for _ in range(rounds):
            fn(log)
            w = time.perf_counter()
            fn(log)
            wall = time.perf_counter() - w
            rows.append((wall * 1e6, *(log[:, :2].ravel() / ghz / 1e3), *log[:, 2]))
        a = np.array(rows)
        med = np.median(a, axis=0)
        late = np.mean(a[:, 3] > 50)
        print(f"{name:6s} wall {med[0]:7.1f} µs | it0 start {med[1]:6.1f} end {med[2]:6.1f} | "
              f"it1 start {med[3]:6.1f} (p90 {np.percentile(a[:, 3], 90):6.1f}, >50 µs in {late:.0%}) "
              f"end {med[4]:6.1f} | chunks it0/it1 {med[5]:.0f}/{med[6]:.0f} "
              f"(it1 share p10 {np.percentile(a[:, 6] / np.maximum(a[:, 5] + a[:, 6], 1), 10):.2f})")


@nb.njit
def _tsc_k():
    return _rdtsc()


def _tsc():
    return _tsc_k()


if __name__ == "__main__":
    import os
    print(f"load {os.getloadavg()[0]:.2f}")
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
