"""Thread count of the compiled kernels: ``set_threads(n)`` / ``SKELANIM_THREADS``, default all cores.

With more than one thread, the per-character kernels (sampling, blending, layer stacks,
local-to-world, skinning matrices) split the characters of a call, and skinning splits
characters × vertices, over Numba's thread pool. Results do not depend on the thread count (each
character is computed by exactly the same code in one thread; skinning agrees to float rounding).
"""
from __future__ import annotations

import os
import threading

from .errors import DataError

_threads: int | None = None


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _pool_max() -> int:
    try:
        import numba
        return int(numba.config.NUMBA_NUM_THREADS)
    except Exception:
        return 1


# How idle worker threads wait between kernel calls (OpenMP layer; measured on a 2-core KVM guest,
# docs/performance.md "Threads"):
#   "sleep": a worker sleeps as soon as a call ends. The safest on a shared or oversubscribed
#     machine, but a VM wakes a sleeping core slowly (55-90 us per call here), so short calls
#     (blend, 0.3 ms for 1000 characters) gain little or nothing from a second core.
#   "brief" (default): a worker spins ~0.13 ms (GOMP_SPINCOUNT 10000, ~13 ns a spin here) and then
#     sleeps: the calls of one frame (sample, blend, local-to-world, skinning) follow each other
#     within that window and find the workers awake (back-to-back scaling as with "spin"), while
#     between frames they sleep. Beside busy processes a call can take up to ~3x as long as on one
#     thread (a worker spinning on a core another thread needs). No thread is bound, except where
#     the kernel packs woken threads onto busy vCPUs (``/proc/sys/kernel/sched_vcpu_pack`` non-zero,
#     as on the Firecracker guests this project is measured on): there a worker woken after a
#     game's 16 ms sleep landed on the caller's vCPU and the call ran serially (paced frames 0.9x),
#     so the workers (not the calling threads) are bound one per core (1.5-1.7x; back-to-back calls
#     and calls beside a busy process as unbound: docs/performance.md "Paced frames and vCPU packing").
#   "spin": a worker spins ~0.4 ms before it sleeps, and each worker is bound to its own core (else
#     the wake-up after a frame's sleep may put it on the caller's core and the call runs serially).
#     For a machine the program has to itself (a game, a workstation); when other processes compete
#     for the cores, a bound worker waits for its core and a call can take 6x as long as on one thread.
# libgomp binds each thread that starts a parallel region (the first time it does) to place 0: every
# such thread gets its CPU mask back at once, so threads the program starts later keep the full mask.
# OpenMP variables the user set win over every mode.
_OMP_KEYS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_PROC_BIND", "OMP_PLACES")
_WAIT_MODES = {"sleep": {"OMP_WAIT_POLICY": "passive"},
               "brief": {"GOMP_SPINCOUNT": "10000"},
               "spin": {"GOMP_SPINCOUNT": "30000", "OMP_PROC_BIND": "spread"}}
DEFAULT_WAIT = "brief"      # measured on the quiet 2-core guest: docs/performance.md "Threads"
_MODES_TEXT = ", ".join(map(repr, list(_WAIT_MODES)[:-1])) + f" or {list(_WAIT_MODES)[-1]!r}"   # 'sleep', 'brief' or 'spin'
_wait: str | None = None          # the mode the loaded OpenMP runtime was configured with
_bind: bool | None = None         # whether skelanim bound the workers (spin; brief on a packing kernel)
PACK_KNOB = "/proc/sys/kernel/sched_vcpu_pack"
_layer_done = False
_unbind_mask = None               # bound workers: the mask every calling thread gets back (libgomp binds
_bound = threading.local()        # each thread that starts a parallel region to place 0 the first time)


def thread_wait() -> str:
    """How idle kernel threads wait: ``"sleep"``, ``"brief"`` or ``"spin"`` (``SKELANIM_THREAD_WAIT``,
    :func:`set_thread_wait`, default :data:`DEFAULT_WAIT`); ``"user"`` when the OpenMP environment variables were set by hand,
    ``"default"`` when OpenMP was loaded by other code before skelanim configured it."""
    if _wait is not None:
        return _wait
    if any(os.environ.get(k) for k in _OMP_KEYS):
        return "user"
    mode = os.environ.get("SKELANIM_THREAD_WAIT", "").strip().lower() or DEFAULT_WAIT
    if mode not in _WAIT_MODES:
        raise DataError(f"SKELANIM_THREAD_WAIT={mode!r}: expected {_MODES_TEXT}")
    return mode


def set_thread_wait(mode: str) -> str:
    """Choose how idle kernel threads wait: ``"sleep"`` (the safest when other processes share the
    cores), ``"brief"`` (the default: workers spin ~0.1 ms after a call, then sleep; the calls of one
    frame find them awake; bound one per core where :func:`packs_wakeups`) or ``"spin"`` (fastest on
    a machine the program has to itself; workers are bound one per core). The OpenMP runtime reads
    this once, so call it before the first threaded kernel runs (or set ``SKELANIM_THREAD_WAIT``);
    later calls with another mode raise :class:`DataError`."""
    if mode not in _WAIT_MODES:
        raise DataError(f"set_thread_wait: expected {_MODES_TEXT}, got {mode!r}")
    if _layer_done or _omp_loaded():
        if thread_wait() != mode:
            raise DataError(f"set_thread_wait({mode!r}): the thread pool already runs with {thread_wait()!r}; "
                            f"set SKELANIM_THREAD_WAIT={mode} before the first threaded call")
        return mode
    os.environ["SKELANIM_THREAD_WAIT"] = mode
    return mode


def packs_wakeups(path=None) -> bool:
    """Whether this kernel packs woken threads onto busy vCPUs (:data:`PACK_KNOB` non-zero): then
    the ``brief`` mode binds the workers too."""
    try:
        with open(path or PACK_KNOB) as f:
            return int(f.read().strip() or 0) > 0
    except (OSError, ValueError):
        return False


def workers_bound() -> bool | None:
    """Whether skelanim bound the OpenMP workers one per core (``spin``, and ``brief`` where
    :func:`packs_wakeups`); None before the threading layer is configured or when the user's
    OpenMP settings or another library's decide."""
    return _bind


def _omp_loaded() -> bool:
    import sys
    return "numba.np.ufunc.omppool" in sys.modules


def _configure_layer():
    """Prefer a thread-safe layer (OpenMP, TBB) so that kernels called from several Python threads
    at once stay safe, configured for the wait mode; NUMBA_THREADING_LAYER set by the user wins."""
    global _wait, _layer_done, _unbind_mask, _bind
    if _layer_done:
        return
    _layer_done = True
    if os.environ.get("NUMBA_THREADING_LAYER"):
        return
    mode = thread_wait()
    ours = {} if mode == "user" or _omp_loaded() else dict(_WAIT_MODES[mode])
    if mode == "brief" and ours and packs_wakeups():
        ours["OMP_PROC_BIND"] = "spread"
    try:
        mask = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        mask = None
    os.environ.update(ours)            # read once, when libgomp loads (the import below)
    try:
        import numba
        from numba.np.ufunc import omppool  # noqa: F401  (raises when OpenMP is missing)
        numba.config.THREADING_LAYER = "threadsafe"
    except Exception:
        pass
    finally:
        for k in ours:                 # libraries loaded later see the user's environment
            os.environ.pop(k, None)
        if mask is not None and "OMP_PROC_BIND" in ours:
            try:
                os.sched_setaffinity(0, mask)     # libgomp bound the calling thread to place 0
                _unbind_mask = mask
                _bound.done = True                # libgomp's initial thread: bound once, at load
            except OSError:
                pass
        _wait = mode if ours or mode == "user" else "default"   # OpenMP was loaded before us: its own defaults
        _bind = ("OMP_PROC_BIND" in ours) if ours else None


def get_threads() -> int:
    """The number of threads the kernels use (≥ 1)."""
    global _threads
    if _threads is None:
        env = os.environ.get("SKELANIM_THREADS", "").strip()
        n = _cores()
        if env:
            try:
                n = int(env)
            except ValueError:
                raise DataError(f"SKELANIM_THREADS={env!r}: expected a positive integer") from None
            if n < 1:
                raise DataError(f"SKELANIM_THREADS={env!r}: expected a positive integer")
        _apply(n)
    if (_unbind_mask is not None and _threads > 1 and not getattr(_bound, "done", False)
            and getattr(_mine, "n", None) is None):     # a job beside runs its kernels at one thread: no region to bind
        _unbind_this_thread()
    return _threads


_held = 0                         # cores held by work running beside the caller (:func:`beside`)
_held_lock = threading.Lock()
_mine = threading.local()         # a thread running work beside: its kernels' thread count


def kernel_threads() -> int:
    """The threads a kernel called now, from this thread, may use: :func:`get_threads`, less a core
    for each job running :func:`beside` the caller; one in such a job. (Two Python threads that each
    started a 2-thread kernel would run four OS threads on two cores: each thread that starts a
    parallel region gets an OpenMP team of its own, whose idle workers spin on the cores the others
    need. Measured on the 2-core guest, compressing cmu_01_01 with the README settings at 2
    threads, interleaved, 25 rounds: median 105 -> 97 ms, 90th percentile 147 -> 124 ms.)"""
    n = get_threads()
    own = getattr(_mine, "n", None)
    if own is not None:
        return min(own, n)
    return max(1, n - _held)


def beside(fn, *args):
    """Start ``fn(*args)`` in a thread of its own, holding one core until it returns: its kernels
    run at one thread, those of the other threads at one fewer (:func:`kernel_threads`). Returns
    its ``concurrent.futures.Future``. The threads are kept between jobs (:func:`_beside_pool`):
    starting one per job made the caller wait for the new thread to take the interpreter, about
    2 ms of each 2-thread compression."""
    global _held

    def job():
        global _held
        _mine.n = 1
        try:
            return fn(*args)
        finally:
            _mine.n = None
            with _held_lock:
                _held -= 1
    with _held_lock:
        _held += 1
    try:
        return _beside_pool().submit(job)
    except BaseException:
        with _held_lock:
            _held -= 1
        raise


class Lane:
    """Jobs run one at a time beside the caller, in the order given, on one core held while any
    runs (:func:`beside`); a job not begun when its result is wanted runs in the caller instead
    (``.result()``), so work queued behind a long job never waits while the caller could do it,
    and work is never run early in the caller just because the core beside was busy. With no core
    to spare (:func:`kernel_threads` < 2 when a job is given) the job runs at once, in the caller."""

    def __init__(self):
        self._queue = []                 # tasks not begun, in order
        self._lock = threading.Lock()
        self._draining = False

    def submit(self, fn, *args):
        task = _Task(self, fn, args)
        if kernel_threads() < 2 and not self._draining:
            task.run()
            return task
        with self._lock:
            self._queue.append(task)
            start = not self._draining
            self._draining = True
        if start:
            try:
                beside(self._drain)
            except BaseException:
                with self._lock:
                    self._draining = False
                raise
        return task

    def _take(self, task=None):
        """The next task to run (``task``: that one, if not begun), marked begun; None if none."""
        with self._lock:
            if task is not None:
                if task in self._queue:
                    self._queue.remove(task)
                    task.begun = True
                    return task
                return None
            if not self._queue:
                self._draining = False
                return None
            task = self._queue.pop(0)
            task.begun = True
            return task

    def _drain(self):
        while True:
            task = self._take()
            if task is None:
                return
            task.run()


class _Task:
    def __init__(self, lane, fn, args):
        self.lane, self.fn, self.args = lane, fn, args
        self.begun = False
        self._done = threading.Event()
        self._value = self._error = None

    def run(self):
        self.begun = True
        try:
            self._value = self.fn(*self.args)
        except BaseException as e:  # noqa: BLE001 - raised again in .result()
            self._error = e
        finally:
            self._done.set()

    def cancel(self) -> bool:
        """Drop the task if it has not begun (True: its ``result()`` then raises CancelledError);
        a begun one runs to its end (False)."""
        if self.lane._take(self) is not self:
            return False
        from concurrent.futures import CancelledError
        self._error = CancelledError("the job was cancelled before it began")
        self._done.set()
        return True

    def result(self, timeout=None):
        """The job's value (its error raised again); a job not begun runs here, now."""
        if not self._done.is_set() and self.lane._take(self) is self:
            self.run()
        if not self._done.wait(timeout):
            raise TimeoutError(f"a job beside did not finish within {timeout} s")
        if self._error is not None:
            raise self._error
        return self._value


_pool = None                       # (pid, executor) of the jobs beside
_POOL_THREADS = 32                 # started only as jobs overlap: a job beside may start one of its own


def _beside_pool():
    """The threads of :func:`beside`, started as needed and kept idle between jobs; a new set in a
    forked child (whose copy of the parent's executor has no threads behind it)."""
    global _pool
    pid = os.getpid()
    if _pool is None or _pool[0] != pid:
        from concurrent.futures import ThreadPoolExecutor
        with _held_lock:
            if _pool is None or _pool[0] != pid:
                _pool = (pid, ThreadPoolExecutor(_POOL_THREADS, thread_name_prefix="skelanim-beside"))
    return _pool[1]


def _unbind_this_thread():
    """Bound workers (spin; brief where packs_wakeups): libgomp binds a thread to place 0 at its first
    parallel region (and never again). Start that region here, on a tiny kernel, then give the
    thread its CPU mask back, so that the threads of a program stay free (and the threads they start
    are not confined to one core)."""
    _bound.done = True
    try:
        import numpy as np
        _touch_pool()(np.zeros(2))
        os.sched_setaffinity(0, _unbind_mask)
    except Exception:
        pass


_touch = None


def prepare_unbind() -> None:
    """Compile (or load from the kernel cache) the tiny kernel :func:`_unbind_this_thread` runs,
    where the workers are bound: the background warm-up calls it, so that the first threaded call
    of the main thread does not compile it there (~0.23 s on a cold cache)."""
    if _unbind_mask is not None:
        _touch_pool().compile("(float64[::1],)")


def _touch_pool():
    global _touch
    if _touch is None:
        import numba as nb
        from ._jit import njit

        @njit(parallel=True, nogil=True)
        def touch(x):
            for i in nb.prange(x.shape[0]):
                x[i] += 1.0
        _touch = touch
    return _touch


def set_threads(n: int | None = None) -> int:
    """Use ``n`` threads in the compiled kernels (None: all cores). Capped at Numba's pool size
    (``NUMBA_NUM_THREADS``, the core count unless set). Returns the count now in use."""
    if n is None:
        n = _cores()
    import numpy as np
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
        raise DataError(f"set_threads: expected a positive integer, got {n!r}")
    n = int(n)
    _apply(n)
    return _threads


def _apply(n: int):
    global _threads
    n = max(1, min(int(n), _pool_max()))
    if n > 1:
        _configure_layer()
        try:
            import numba
            numba.set_num_threads(n)
        except Exception:
            n = 1
    _threads = n
