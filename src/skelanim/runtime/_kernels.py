"""Seam to the compiled (Numba) kernels; everything falls back to NumPy when Numba is missing.

Set ``SKELANIM_NO_NUMBA=1`` to force the NumPy reference path.

Loading Numba and its cached kernels costs a few tenths of a second per process (Numba's own
start-up; the kernels come from the on-disk cache of :mod:`skelanim._jit`, in the user's cache
folder). ``warm_async(n)`` (called by ``Crowd`` and ``Animator``) does that in a background thread:
it loads the kernels a crowd of ``n`` characters takes or, on a cold cache, compiles them
(the caller passes what to run: the layer stack passes :func:`skelanim.playback.layers.exercise_crowd`, so this
seam never imports the layers above it). Until it has finished, :func:`available` answers False
outside that thread and callers take the NumPy reference path (same results to float32 rounding),
so a first ``update`` waits neither for Numba nor for a compile. Without a warm-up the first call
loads the kernels synchronously. ``skelanim warmup`` compiles everything ahead of time.
"""
from __future__ import annotations

import atexit
import os
import sys
import threading

_mod = None
_tried = False
_thread = None
_here = threading.local()
_lock = threading.Lock()
_warm_n = 2
_exercise = None


def _disabled() -> bool:
    return os.environ.get("SKELANIM_NO_NUMBA", "") not in ("", "0")


def _load():
    global _mod, _tried
    with _lock:
        if not _tried:
            try:
                from . import _numba_kernels as m
                from .._jit import prepare_numba
                prepare_numba()      # Numba's target set up without importing scipy.linalg (0.5 s)
                mod = m
            except Exception:  # numba missing or broken: NumPy path
                mod = None
            _mod = mod
            _tried = True
    return _mod


def available() -> bool:
    t = _thread
    if t is not None and t.is_alive() and not getattr(_here, "warming", False):
        return False          # kernels loading (or compiling) in the background: the NumPy path meanwhile
    if _mod is not None:
        return True
    if _tried or _disabled():
        return False
    return _load() is not None


def ready() -> bool:
    """:func:`available` without loading Numba: True once the kernels are loaded (and no background
    warm-up is running). For optional fast paths that must not make a light program import Numba
    (``Clip``'s checks)."""
    t = _thread
    if t is not None and t.is_alive() and not getattr(_here, "warming", False):
        return False
    return _mod is not None


def warm_async(n: int = 2, exercise=None) -> None:
    """Load Numba and the kernels' cached machine code in a background thread (once per process);
    on a cold cache, compile there what ``exercise(n)`` runs (the update of a crowd of ``n``
    characters, for ``Crowd``), through the real code path."""
    global _thread, _warm_n, _exercise
    if _tried or _thread is not None or _disabled():
        return
    _warm_n, _exercise = int(n), exercise
    _thread = threading.Thread(target=_warm, name="skelanim-numba-warmup", daemon=True)
    _thread.start()
    atexit.register(_join_at_exit)      # never stop the interpreter while LLVM is mid-compile


EXIT_NOTICE_S = 1.0     # a warm-up still running this long after the program's end is said on stderr


def _join_at_exit(t=None, stream=None, notice_s=None):
    """At exit, wait for a background warm-up still compiling (on a cold kernel cache a program of a
    second can end while it runs: 15-40 s on 2 cores). Said on stderr when it takes longer than
    ``EXIT_NOTICE_S``, so that the wait does not look like a hang."""
    t = _thread if t is None else t
    if t is None or not t.is_alive():
        return
    t.join(EXIT_NOTICE_S if notice_s is None else notice_s)
    if t.is_alive():
        try:
            print("skelanim: finishing the one-time compilation of its kernels before exiting (cached for every "
                  "later run; `skelanim warmup` does it ahead of time)", file=stream or sys.stderr, flush=True)
        except (OSError, ValueError):
            pass
        t.join(600)


def wait() -> bool:
    """Block until a background warm-up (if any) is done; returns :func:`available`."""
    t = _thread
    if t is not None:
        t.join()
    return available()


def _warm():
    _here.warming = True
    try:
        if _load() is None:
            return
        # one update of a tiny crowd of the same size class: loads from the on-disk cache
        # (skelanim._jit) exactly the kernels and signatures a crowd's update takes, or compiles
        # them on a cold cache (the real code path: no list of kernels to keep in sync)
        if _exercise is not None:
            _exercise(_warm_n)
        from .. import threads
        threads.prepare_unbind()      # bound workers: the main thread's first threaded call unbinds it
    except Exception:   # a warm-up must never break the caller: the first real call reports problems
        pass


# kernels with a multi-threaded wrapper in _parallel_kernels (used when skelanim.threads > 1)
_PARALLEL = frozenset({"sample", "blend", "blend_nlerp", "blend2", "pose_to_world", "pose_to_world_f64",
                       "pose_to_world_inherit",
                       "affine_mul", "blend_layers", "frame"})


def __getattr__(name):
    if available():
        if name in _PARALLEL:
            from . import _parallel_kernels
            return getattr(_parallel_kernels, name)
        return getattr(_mod, name)
    raise AttributeError(name)
