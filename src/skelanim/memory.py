"""Memory budgets: how much a job may hold, and refusing one that would not fit before it starts.

A bake of a long clip at a high rate, or of a dense mesh, holds ``times x (joints + vertices)``
arrays; past the machine's memory it swaps or is killed without a word. :func:`check_fits` refuses
it first, with the estimate and how to change the limit. The limit: the ``max_memory`` argument
(``--max-memory``), else ``$SKELANIM_MAX_MEMORY``, else half of the memory available now.
"""
from __future__ import annotations

import os
import re

from .errors import UsageError

ENV_MAX_MEMORY = "SKELANIM_MAX_MEMORY"
DEFAULT_FRACTION = 0.5          # of the memory available when the job starts
_UNITS = {"": 1, "b": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_size(text) -> float:
    """Bytes of a size written ``123``, ``512M``, ``1.5G``, ``2GiB`` or ``8GB`` (binary units); ``none``,
    ``off`` or ``0``: no limit (``inf``). Raises UsageError on anything else."""
    if isinstance(text, (int, float)):
        v = float(text)
    else:
        s = str(text).strip().lower()
        if s in ("none", "off", "unlimited", "inf"):
            return float("inf")
        m = re.fullmatch(r"([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([kmgt]?)(?:i?b)?", s)
        if not m:
            raise UsageError(f"expected a size such as 512M, 8G or none, got {text!r}")
        v = float(m.group(1)) * _UNITS[m.group(2)]
    if not v >= 0:
        raise UsageError(f"expected a size >= 0, got {text!r}")
    return float("inf") if v == 0 else v


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation now (Linux ``MemAvailable``; elsewhere the
    physical memory), or None where neither can be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def memory_limit(max_memory=None) -> tuple[float, str]:
    """The byte limit and where it comes from (for the message): ``max_memory`` if given, else
    ``$SKELANIM_MAX_MEMORY``, else :data:`DEFAULT_FRACTION` of :func:`available_memory`."""
    if max_memory is not None:
        return parse_size(max_memory), "--max-memory"
    env = os.environ.get(ENV_MAX_MEMORY, "").strip()
    if env:
        try:
            return parse_size(env), f"${ENV_MAX_MEMORY}"
        except UsageError as e:
            raise UsageError(f"${ENV_MAX_MEMORY}: {e.problem}") from None
    avail = available_memory()
    if avail is None:
        return float("inf"), "no limit (available memory unknown)"
    return DEFAULT_FRACTION * avail, f"half of the {format_bytes(avail)} available"


def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``320 MiB``, ``12 KiB``, ``100 B``."""
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check_fits(nbytes: float, what: str, fix: str, max_memory=None, path=None, option: bool = True) -> None:
    """Raise UsageError when a job estimated to hold ``nbytes`` is over :func:`memory_limit`.
    ``what`` describes the job's size (``"2,000,000 times x 67 joints"``), ``fix`` how to make it
    smaller; the message also says how to raise the limit (``option``: the command has
    ``--max-memory``; else only the environment variable is named)."""
    limit, source = memory_limit(max_memory)
    if nbytes > limit:
        how = f"--max-memory SIZE or ${ENV_MAX_MEMORY}" if option else f"${ENV_MAX_MEMORY}=SIZE"
        raise UsageError(f"{what} would need about {format_bytes(nbytes)} of memory, over the limit of "
                         f"{format_bytes(limit)} ({source}); {fix}, or raise the limit with {how} "
                         f"(e.g. 16G; none: no limit)", path)
