"""Seam to the compiled (Numba) kernels; everything falls back to NumPy when Numba is missing.

Set ``SKELANIM_NO_NUMBA=1`` to force the NumPy reference path.

Loading Numba and its cached kernels costs a few tenths of a second per process (Numba's own
start-up; the kernels themselves come from the on-disk cache, ``cache=True``). ``warm_async()``
(called by ``Crowd`` and ``Animator``) does that in a background thread; until it has finished,
:func:`available` answers False and callers take the NumPy reference path (same results to float32
rounding), so a first ``update`` does not wait for Numba. Without a warm-up the first call loads
the kernels synchronously, as before.
"""
from __future__ import annotations

import atexit
import os
import threading

_mod = None
_tried = False
_thread = None
_here = threading.local()
_lock = threading.Lock()


def _disabled() -> bool:
    return os.environ.get("SKELANIM_NO_NUMBA", "") not in ("", "0")


def _load():
    global _mod, _tried
    with _lock:
        if not _tried:
            try:
                from . import _numba_kernels as m
                mod = m
            except Exception:  # numba missing or broken: NumPy path
                mod = None
            _mod = mod
            _tried = True
    return _mod


def available() -> bool:
    if _mod is not None:
        return True
    if _tried or _disabled():
        return False
    t = _thread
    if t is not None and t.is_alive() and not getattr(_here, "warming", False):
        return False          # kernels loading in the background: the NumPy path meanwhile
    return _load() is not None


def warm_async() -> None:
    """Load Numba and the kernels' cached machine code in a background thread (once per process)."""
    global _thread
    if _tried or _thread is not None or _disabled():
        return
    _thread = threading.Thread(target=_warm, name="skelanim-numba-warmup", daemon=True)
    _thread.start()
    atexit.register(_thread.join, 60)   # never stop the interpreter while LLVM is mid-load


def wait() -> bool:
    """Block until a background warm-up (if any) is done; returns :func:`available`."""
    t = _thread
    if t is not None:
        t.join()
    return available()


def _warm():
    _here.warming = True
    try:
        m = _load()
        if m is None:
            return
        # one call per kernel with the argument types the wrappers pass: each loads its cached
        # overload (or compiles it once, then caches it on disk)
        import numpy as np
        f32, i64 = np.float32, np.int64
        N, J, V = 1, 2, 3
        T, S = np.zeros((N, J, 3), f32), np.ones((N, J, 3), f32)
        R = np.zeros((N, J, 4), f32); R[..., 3] = 1
        idx, a = np.zeros(N, i64), np.zeros(N, f32)
        oT, oR, oS = np.empty_like(T), np.empty_like(R), np.empty_like(S)
        m.sample(T, R, S, idx, idx, a, oT, oR, oS)
        m.blend(T, R, S, T, R, S, a, oT, oR, oS)
        parents = np.array([-1, 0], i64)
        world = np.empty((N, J, 4, 4), f32)
        m.pose_to_world(T, R, S, parents, world)
        m.pose_to_world_ssc(T, R, S, parents, np.zeros(J, bool), world)
        m.local_to_world(world.copy(), parents, world)
        out = np.empty_like(world)
        m.affine_mul(world, np.zeros((J, 4, 4), f32), out)
        from . import _skin_kernels as sk
        pos = np.zeros((1, V, 3), f32)
        w = np.zeros((V, 4), f32)
        sk.lbs(out, pos, pos, np.zeros((V, 4), np.uint16), w, np.empty((N, V, 3), f32), np.empty((N, V, 3), f32),
               True, sk.trailing_zeros(w), 0, N * V)
    except Exception:   # a warm-up must never break the caller: the first real call reports problems
        pass


# kernels with a multi-threaded wrapper in _parallel_kernels (used when skelanim.threads > 1)
_PARALLEL = frozenset({"sample", "blend", "blend_nlerp", "pose_to_world", "pose_to_world_inherit",
                       "affine_mul", "blend_layers"})


def __getattr__(name):
    if available():
        if name in _PARALLEL:
            from . import _parallel_kernels
            return getattr(_parallel_kernels, name)
        return getattr(_mod, name)
    raise AttributeError(name)
