"""One error hierarchy for everything skelanim rejects.

Every error carries the file it is about (``path``, may be ``None``) and a plain
sentence (``problem``). ``str(err)`` reads ``"<path>: <problem>"`` so the CLI can
print ``skelanim: error: <path>: <problem>`` and exit 2.
"""
from __future__ import annotations

import os

__all__ = [
    "SkelanimError", "FormatError", "ChecksumError", "ChunkNotFoundError", "HierarchyError",
    "DataError", "TimeError", "BackendError", "ImporterError", "MissingDependencyError",
    "CompressionError", "UsageError",
]


class SkelanimError(Exception):
    """Base class of every error skelanim raises on bad input or a missing capability."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.problem = problem
        self.path = None if path is None else os.fspath(path)
        super().__init__(f"{self.path}: {problem}" if self.path else problem)

    def with_path(self, path) -> "SkelanimError":
        """Return the same error naming ``path`` if it does not name a file yet."""
        if self.path is None:
            self.path = os.fspath(path)
            self.args = (f"{self.path}: {self.problem}",)
        return self


class FormatError(SkelanimError):
    """A file is truncated, has a wrong magic or version, or its layout is inconsistent."""


class ChecksumError(FormatError):
    """A chunk payload does not match its stored checksum."""


class ChunkNotFoundError(SkelanimError):
    """A package has no chunk of the requested type and name."""


class HierarchyError(SkelanimError):
    """A joint hierarchy has a cycle, an out-of-range parent or duplicate names."""


class DataError(SkelanimError):
    """Array data is malformed: NaN or inf, wrong shape, out-of-range index."""


class TimeError(SkelanimError):
    """A time, time step or speed is not finite or out of range."""


class BackendError(SkelanimError):
    """A requested backend (GPU, window) cannot be created here."""


class ImporterError(SkelanimError):
    """A source file (FBX, glTF, BVH) is corrupt or uses something unsupported."""


class MissingDependencyError(SkelanimError):
    """An optional dependency is not installed; the message says what to install."""


class CompressionError(SkelanimError):
    """Compression settings are invalid or a compressed track is damaged."""


class UsageError(SkelanimError):
    """A command-line or API argument is invalid."""
