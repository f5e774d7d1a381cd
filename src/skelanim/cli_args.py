"""Value types of the ``skelanim`` command line's arguments: each parses one option's text or
raises ``argparse.ArgumentTypeError`` with the reason (argparse then names the option)."""
from __future__ import annotations

import argparse

import numpy as np

from .errors import SkelanimError


def _floats(s):
    """``--times 0,0.5,1``: at least one finite number; an empty item (``1,,2``, ``""``) is refused,
    not skipped (a bake of no times, or of fewer than were typed, would be written without a word)."""
    items = s.split(",")
    if items and not items[-1].strip() and len(items) > 1:       # one trailing comma: "0,1,"
        items = items[:-1]
    try:
        v = [float(x) for x in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}")
    if not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {s!r}")
    return v


def _size(s):
    try:
        w, h = s.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {s!r}")
    if not (0 < w <= 16384 and 0 < h <= 16384):
        raise argparse.ArgumentTypeError(f"expected a width and height in 1..16384 pixels, got {s!r}")
    return w, h


def _folder(s):
    import os
    if not os.path.isdir(s):
        raise argparse.ArgumentTypeError(f"{s}: {'not a folder' if os.path.exists(s) else 'no such folder'}")
    return s


def _bytes(s):
    from .memory import parse_size
    try:
        return parse_size(s)
    except SkelanimError as e:
        raise argparse.ArgumentTypeError(e.problem)


def _positive(s):
    v = _number(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


def _unit_cm(s):
    """--unit-cm: centimetres per file unit, within units.MIN_UNIT_CM..MAX_UNIT_CM."""
    from .units import MAX_UNIT_CM, MIN_UNIT_CM
    v = _number(s)
    if not MIN_UNIT_CM <= v <= MAX_UNIT_CM:
        raise argparse.ArgumentTypeError(f"must be from {MIN_UNIT_CM:g} to {MAX_UNIT_CM:g} centimetres per file unit "
                                         f"(a micrometre to 10,000 km), got {s}")
    return v


def _nonneg(s):
    v = _number(s)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s}")
    return v


def _degrees(s):
    """``-t DEG``: a rotation threshold, 0..180 degrees (no two rotations are further apart)."""
    v = _number(s)
    if not 0 <= v <= 180:
        raise argparse.ArgumentTypeError(f"must be in 0..180 degrees, got {s}")
    return v


def _png(s):
    """``--plot F.png``: the plots are PNG images; another suffix would name a PNG wrongly."""
    from pathlib import Path
    if Path(s).suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"the plot is a PNG image: the file name must end in .png, got {s!r}")
    return s


def _order(s):
    """``--order``: a BVH rotation order, a permutation of XYZ (any case)."""
    v = s.upper()
    if sorted(v) != ["X", "Y", "Z"]:
        raise argparse.ArgumentTypeError(f"expected a permutation of XYZ (e.g. ZXY, XYZ), got {s!r}")
    return v


def _chunk_type(s):
    """``chunk --type``: exactly 4 printable ASCII characters, no space (the package format's own
    rule, ``package.format.check_type``: a reader refuses a type byte outside 0x21-0x7E, so a shorter
    type cannot be padded), said as an argument error."""
    from .package.format import check_type
    try:
        check_type(s)
    except SkelanimError:
        raise argparse.ArgumentTypeError(f"a chunk type is exactly 4 printable ASCII characters, no spaces "
                                         f"(e.g. USER, SKEL), got {s!r}") from None
    return s


def _file_or_stdout(s):
    """``extract -o -``: standard output (None: not a file, so not checked or written as one)."""
    return None if s == "-" else s


def _jobs(s):
    """A whole number >= 1 (`--jobs`, `--loops`)."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {s!r}")
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {s}")
    return v


def _number(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}")
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return v


class _BonesAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        if values not in (None, "all"):
            parser.error(f"argument --bones: expected nothing or 'all', got {values!r} (put INPUT before --bones)")
        namespace.show = "bones"
        namespace.all_bones = values == "all"
