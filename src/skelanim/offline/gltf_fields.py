"""Typed reads of glTF JSON fields for the checks (:mod:`.gltf_checks`): each failure is a
:class:`_Fail` carrying the JSON pointer of the offending value and a plain problem sentence."""
from __future__ import annotations

import math


class _Fail(Exception):
    def __init__(self, pointer, problem):
        super().__init__(pointer, problem)
        self.pointer, self.problem = pointer, problem


def _short(v, n=60):
    s = repr(v)
    return s if len(s) <= n else s[:n - 3] + "..."


# ---------------------------------------------------------------------------------------- fields
def _arr(doc, key):
    v = doc.get(key, [])
    if not isinstance(v, list):
        raise _Fail(f"/{key}", f"must be an array, got {type(v).__name__}")
    for i, x in enumerate(v):
        if not isinstance(x, dict):
            raise _Fail(f"/{key}/{i}", f"must be an object, got {type(x).__name__}")
    return v


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _int(obj, key, ptr, required=False, minimum=0, maximum=None, default=None):
    if key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}" if ptr is not None else key, "is required")
        return default
    v = obj[key]
    p = f"{ptr}/{key}"
    if not _is_int(v):
        raise _Fail(p, f"must be an integer, got {_short(v)}")
    if v < minimum or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise _Fail(p, f"must be an integer {rng}, got {v}")
    return v


def _index(obj, key, ptr, n, what, required=False):
    """An index into a top-level array of length ``n`` (``what`` names it), or None when absent."""
    if isinstance(obj, list):
        v = obj[key]
    elif key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}", "is required")
        return None
    else:
        v = obj[key]
    p = f"{ptr}/{key}"
    if not _is_int(v):
        raise _Fail(p, f"must be an index (integer), got {_short(v)}")
    if not 0 <= v < n:
        raise _Fail(p, f"index {v} out of range: the file has {n} {what}")
    return v


def _numbers(obj, key, ptr, n):
    v = obj.get(key)
    p = f"{ptr}/{key}"
    if not isinstance(v, list) or len(v) != n:
        raise _Fail(p, f"must be an array of {n} numbers")
    for i, x in enumerate(v):
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
            raise _Fail(f"{p}/{i}", f"must be a finite number, got {_short(x)}")
    return v


def _string(obj, key, ptr, required=False):
    if key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}", "is required")
        return None
    v = obj[key]
    if not isinstance(v, str):
        raise _Fail(f"{ptr}/{key}", f"must be a string, got {_short(v)}")
    return v
