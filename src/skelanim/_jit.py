"""The project's Numba decorator: ``njit`` with an on-disk cache in the user's cache folder.

``numba.njit(cache=True)`` keeps compiled kernels in a ``__pycache__`` folder next to the sources:
lost on every reinstall (a new site-packages folder), unwritable in a read-only install, and keyed
on the source file alone, so a kernel that calls (or inlines) a kernel of another file keeps its
stale machine code when only that other file changes. :func:`njit` instead caches in

    <cache root>/skelanim/numba/<skelanim version>-py<X.Y>-numba<version>/<module>-<key>/

where the cache root is ``$SKELANIM_CACHE_DIR``, else ``$NUMBA_CACHE_DIR``, else the platform's
user cache folder (``~/.cache`` on Linux), and ``<key>`` hashes the contents of the kernel's file
and of every skelanim module it uses (the modules and kernels of other files in its globals,
transitively). The same sources find the same cache from any folder, install or checkout; a
reinstall of the same version compiles nothing; an edit anywhere a kernel depends on compiles it
again. Numba's own index checks the Numba version and the CPU inside each entry. When the folder
cannot be created or written, Numba's default locations are used.

:func:`prepare_numba` avoids Numba's 0.5 s import of ``scipy.linalg`` on the first compile or
cache load (it only probes BLAS for ``np.dot`` in ``np.convolve``/``np.correlate``, which no
skelanim kernel uses). :func:`load_cached` loads every signature a module's kernels were ever
compiled for from the cache (the background warm-up), compiling nothing.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import numba as nb

__all__ = ["njit", "cache_dir", "prepare_numba", "load_cached", "registered"]

_PKG_DIR = os.path.dirname(os.path.abspath(__file__))
_REGISTRY = []                 # every dispatcher made by njit, in definition order
_KEYS = {}                     # module name -> content key of it and its skelanim dependencies
_CHECKED = set()               # cache folders known to be writable


def _version():
    pkg = sys.modules.get(__package__)
    return getattr(pkg, "__version__", None) or "0"


def cache_dir() -> Path:
    """The folder holding this version's compiled kernels (one subfolder per kernel module)."""
    root = os.environ.get("SKELANIM_CACHE_DIR")
    if root:
        base = Path(root)
    else:
        from numba.core import config
        if config.CACHE_DIR:
            base = Path(config.CACHE_DIR) / "skelanim"
        else:
            from numba.misc.appdirs import AppDirs
            base = Path(AppDirs(appname="skelanim", appauthor=False).user_cache_dir)
    tag = f"{_version()}-py{sys.version_info[0]}.{sys.version_info[1]}-numba{nb.__version__}"
    return base / "numba" / tag


def _is_ours(path):
    return path is not None and os.path.abspath(path).startswith(_PKG_DIR + os.sep)


def _dependencies(mod_name, seen):
    """Source files of ``mod_name`` and of the skelanim modules / kernels its globals reach."""
    mod = sys.modules.get(mod_name)
    f = getattr(mod, "__file__", None)
    if mod is None or not _is_ours(f) or mod_name in seen or os.path.basename(f) == "__init__.py":
        return
    seen[mod_name] = f
    for v in list(vars(mod).values()):
        if isinstance(v, type(sys)):
            _dependencies(v.__name__, seen)
        else:
            py = getattr(v, "py_func", None)
            if py is not None and getattr(py, "__module__", None):
                _dependencies(py.__module__, seen)


def _key(mod_name):
    key = _KEYS.get(mod_name)
    if key is None:
        seen = {}
        _dependencies(mod_name, seen)
        h = hashlib.sha256()
        for name in sorted(seen):
            with open(seen[name], "rb") as fh:
                h.update(name.encode() + b"\0" + hashlib.sha256(fh.read()).digest())
        key = _KEYS[mod_name] = h.hexdigest()[:20]
    return key


def _module_folder(module_name) -> Path:
    """The cache folder of an (imported) kernel module's kernels at its current sources."""
    return cache_dir() / f"{module_name}-{_key(module_name)}"


def cached(module_name) -> bool:
    """Whether the on-disk cache holds kernels of ``module_name`` (imported) for its current sources
    (:func:`_key`): False means its first call in this process compiles them (seconds each)."""
    try:
        folder = _module_folder(module_name)
        return folder.is_dir() and any(folder.glob("*.nbi"))
    except OSError:
        return False


def _cache_classes():
    from numba.core import caching

    class SkelanimLocator(caching._CacheLocator):
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._key = _key(py_func.__module__)
            self._path = str(_module_folder(py_func.__module__))

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            return self._key

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if not (os.path.isfile(py_file) and _is_ours(py_file) and py_func.__module__ in sys.modules):
                return None
            self = cls(py_func, py_file)
            if self._path not in _CHECKED:
                try:
                    self.ensure_cache_path()
                except OSError:
                    return None
                _CHECKED.add(self._path)
            return self

    class SkelanimCacheImpl(caching.CompileResultCacheImpl):
        _locator_classes = [SkelanimLocator, *caching.CompileResultCacheImpl._locator_classes]

    class SkelanimFunctionCache(caching.FunctionCache):
        _impl_class = SkelanimCacheImpl

    return SkelanimFunctionCache


_cache_class = None


def _enable_cache(disp):
    global _cache_class
    try:
        if _cache_class is None:
            _cache_class = _cache_classes()
        disp._cache = _cache_class(disp.py_func)
    except Exception:          # an internal Numba API moved: Numba's own cache next to the sources
        disp.enable_caching()


def _writable_typeof(typeof_pyval):
    """Type read-only arrays as writable ones: one specialization per kernel instead of one per
    combination of read-only inputs (asset data is read-only, scratch arrays are not: that doubled
    the compiled signatures of most kernels). skelanim's kernels write only to their output
    arguments, which callers allocate writable."""
    from numba.core import types

    def typeof(val):
        ty = typeof_pyval(val)
        if isinstance(ty, types.Array) and not ty.mutable:
            ty = ty.copy(readonly=False)
        return ty
    return typeof


def njit(*signatures, cache=True, refcounts=True, **options):
    """``numba.njit(*signatures, **options)`` whose machine code is cached as the module describes,
    and which takes read-only arrays as writable ones (one compiled signature for both; a kernel
    must not write into its inputs).

    Use as ``_jit = njit(fastmath=True, nogil=True)`` then ``@_jit``. With explicit signatures the
    kernel is compiled (or loaded from the cache) for exactly those at decoration time.

    ``refcounts=False`` compiles the kernel without Numba's reference counting (its ``_nrt=False``),
    for kernels that allocate no array. With reference counting, every array handed to an inlined
    helper (``inline="always"``) inside a loop can keep an atomic increment and decrement per call
    that Numba's pruning does not remove (``pose_to_world_f64``: 2 per joint, 25 of its 42 ns per
    joint; in a parallel kernel the threads also contend for the array's counter). A kernel that
    allocates (``np.empty``, ``np.ones``, a returned array) does not compile without it: Numba says
    so at its first call. Machine code without atomics is what this buys, nothing else changes.
    """
    if not refcounts:
        options["_nrt"] = False

    def decorate(fn):
        disp = nb.njit(**options)(fn)
        if not isinstance(disp, nb.core.dispatcher.Dispatcher):   # NUMBA_DISABLE_JIT: the plain function
            return disp
        disp.typeof_pyval = _writable_typeof(disp.typeof_pyval)
        if cache:
            _enable_cache(disp)
        _REGISTRY.append(disp)
        for sig in signatures:
            disp.compile(sig)
        if signatures:
            disp.disable_compile()
        return disp
    return decorate


def registered(module_prefix=""):
    """The dispatchers made by :func:`njit` whose module name starts with ``module_prefix``."""
    return [d for d in _REGISTRY if d.py_func.__module__.startswith(module_prefix)]


def load_cached(dispatchers) -> int:
    """Load, for each dispatcher, every signature its cache index holds for this CPU, as a first
    call would (counted in ``dispatcher.stats.cache_hits``), but never compile: a signature whose
    cached code is missing is left for its first call. Returns how many overloads were loaded."""
    from numba.core import sigutils
    from numba.core.compiler_lock import global_compiler_lock
    n = 0
    for d in dispatchers:
        try:
            cache = d._cache
            index = cache._cache_file._load_index()
            magic = d.targetctx.codegen().magic_tuple()
        except Exception:        # no cache, or an internal Numba API moved
            continue
        for key in list(index):
            sig, mt = key[0], key[1]
            if mt != magic:
                continue
            try:
                with global_compiler_lock:
                    args, _ = sigutils.normalize_signature(sig)
                    if tuple(args) in d.overloads:
                        continue
                    cres = cache.load_overload(sig, d.targetctx)
                    if cres is None:
                        continue
                    d._cache_hits[sig] += 1
                    if not cres.objectmode:
                        d.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
                    d.add_overload(cres)
                    n += 1
            except Exception:    # a stale or unreadable entry: the first call compiles it
                continue
    return n


_prepared = False


def prepare_numba() -> None:
    """Initialise Numba's CPU target (done once per process on the first compile or cache load)
    without importing ``scipy.linalg`` (0.5 s): Numba imports it only to set
    ``numba.np.arraymath._HAVE_BLAS``, which is set here from whether SciPy is installed, so a
    user's own ``np.correlate`` in Numba behaves as before (``np.dot`` still imports SciPy itself)."""
    global _prepared
    if _prepared:
        return
    _prepared = True
    try:
        if "numba.np.arraymath" not in sys.modules and "scipy.linalg" not in sys.modules:
            import importlib.util
            from numba.np import linalg
            orig = linalg.ensure_blas

            def no_blas_probe():
                raise ImportError("skelanim: BLAS probe skipped")
            linalg.ensure_blas = no_blas_probe
            try:
                from numba.np import arraymath
            finally:
                linalg.ensure_blas = orig
            arraymath.ensure_blas = orig
            try:
                arraymath._HAVE_BLAS = importlib.util.find_spec("scipy.linalg") is not None
            except (ImportError, ValueError):
                arraymath._HAVE_BLAS = False
        from numba.core.registry import cpu_target
        cpu_target.target_context.refresh()
    except Exception:           # Numba's internals moved: it initialises itself on the first call
        pass
