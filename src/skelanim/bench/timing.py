"""Timing helpers of the bench: best-of and interleaved medians, one row per measurement."""
from __future__ import annotations

import time

import numpy as np

from ..threads import get_threads, set_threads


def _best(fn, budget_s=0.25, min_reps=3, max_reps=2000):
    fn()  # warm up (JIT, caches)
    times = []
    t_end = time.perf_counter() + budget_s
    while len(times) < min_reps or (time.perf_counter() < t_end and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _row(stage, backend, n, J, V, sec, threads=None):
    ms = sec * 1e3
    return {"stage": stage, "backend": backend, "characters": n, "joints": J, "vertices": V,
            "ms_per_frame": round(ms, 4), "ns_per_joint": round(sec * 1e9 / (n * J), 2) if J else None,
            "ns_per_vertex": round(sec * 1e9 / (n * V), 2) if V else None,
            "threads": get_threads() if threads is None else threads}


def _thread_counts():
    """(1, all threads) — or (1,) on a one-core machine."""
    from ..threads import _cores
    return (1,) if _cores() <= 1 else (1, _cores())


_ROUNDS = {"rounds": 7, "budget_s": 0.3}      # run(quick=True) lowers these


def _interleaved(fn, counts, rounds=None, budget_s=None, block=4, pause_s=0.0):
    """Median seconds of fn at each thread count, the counts alternating in one run (so that load
    from other processes hits every count alike) in blocks of ``block`` timed calls, each block
    after one untimed call at its count. A call right after one at another thread count finds its
    data in the other core's cache (a 1-thread call after a 2-thread one pulls half its inputs
    and outputs across: measured 13.5-19.4 instead of 10.6 ns/joint on compressed sampling), which a
    program that keeps its thread count never pays; ``block=1`` alternates call by call, untimed
    calls left out (for calls of a second, where the cache does not matter). ``pause_s``: an
    untimed sleep before each call (a game's frame: the workers go idle between calls)."""
    rounds = rounds or _ROUNDS["rounds"]
    budget_s = _ROUNDS["budget_s"] if budget_s is None else budget_s
    prev = get_threads()
    try:
        for c in counts:                       # warm up (JIT of the threaded and serial kernels)
            set_threads(c)
            fn()
        times = {c: [] for c in counts}
        t_end = time.perf_counter() + budget_s * len(counts)
        while (min(len(v) for v in times.values()) < rounds * block
               or (time.perf_counter() < t_end and len(times[counts[0]]) < 500)):
            for c in counts:
                set_threads(c)
                if block > 1 and len(counts) > 1:
                    fn()                       # settle: this count's threads own the data again
                for _ in range(block):
                    if pause_s:
                        time.sleep(pause_s)
                    t0 = time.perf_counter()
                    fn()
                    times[c].append(time.perf_counter() - t0)
    finally:
        set_threads(prev)
    return {c: float(np.median(v)) for c, v in times.items()}


def _rows_threads(stage, n, J, V, fn, counts, **kw):
    return [_row(stage, "cpu", n, J, V, sec, c) for c, sec in _interleaved(fn, counts, **kw).items()]


class _Frames:
    """The next of a cycle of time arrays, one per call."""

    def __init__(self, frames):
        self.frames, self.k = frames, 0

    def __call__(self):
        self.k = (self.k + 1) % len(self.frames)
        return self.frames[self.k]
