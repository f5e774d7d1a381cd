"""What the command line says on stderr: status lines and progress bars, by verbosity.

``-q`` silences both, ``-v`` adds detail lines. A progress bar (tqdm) is drawn only when stderr is
a terminal, so pipes and logs get no bar characters; stdout (tables, ``--json``) is never touched.
"""
from __future__ import annotations

import sys

QUIET, NORMAL, VERBOSE = 0, 1, 2
level = NORMAL


def set_level(quiet: bool = False, verbose: int = 0) -> None:
    global level
    level = QUIET if quiet else (VERBOSE if verbose else NORMAL)


def say(msg: str) -> None:
    """A status line on stderr (not with ``-q``)."""
    if level >= NORMAL:
        print(msg, file=sys.stderr, flush=True)


def detail(msg: str) -> None:
    """A detail line on stderr (only with ``-v``)."""
    if level >= VERBOSE:
        print(msg, file=sys.stderr, flush=True)


def shown(name) -> str:
    """A name from a file as it may be printed: itself when every character is printable, else
    with control characters escaped as Python writes them (a joint or chunk name holding terminal
    escapes cleared the screen, or a newline forged a second ``skelanim: error:`` line)."""
    s = str(name)
    return s if s.isprintable() else s.encode("unicode_escape").decode("ascii")


def plural(n: int, word: str, words: str | None = None) -> str:
    """``1 clip``, ``2 clips`` (``words`` for an irregular plural: ``plural(2, "mesh", "meshes")``)."""
    return f"{n} {word if n == 1 else (words or word + 's')}"


def bar_enabled() -> bool:
    return level >= NORMAL and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


class Progress:
    """``with Progress(total, "render") as p: ... p.update(1)``: a tqdm bar on a terminal, silence elsewhere."""

    def __init__(self, total: int, desc: str = "", unit: str = "it"):
        self._bar = None
        if total and bar_enabled():
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                             dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def write(self, msg: str) -> None:
        """A status line that does not break the bar."""
        if self._bar is not None:
            self._bar.write(msg, file=sys.stderr)
        else:
            say(msg)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
