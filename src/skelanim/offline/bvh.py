"""BVH (Biovision hierarchy) mocap: HIERARCHY of ROOT/JOINT/End Site with OFFSET and CHANNELS,
then MOTION with one row of channel values per frame.

Any rotation order per joint (the order of its rotation channels: R = R_c1 · R_c2 · R_c3), 3 or
6 channels. Position channels give the joint's position, or its offset from the OFFSET where the
file was written so (:func:`_adds_to_offset`; ``meta["offset_plus_channels"]`` names those
joints). End Sites are not joints by default (their offsets
are kept in ``meta["end_sites"]``); ``end_sites=True`` adds each as a joint named ``<parent>_End``
without channels (toe tips and head tops, for contact detection). A frame count that disagrees with
the data rows is tolerated with a warning.

Frame rate: the written ``Frame Time`` is rounded (``0.0083333`` is 120.00048 fps); the rate is
snapped to the whole (or NTSC) rate whose frame time rounds to the written digits
(:func:`skelanim.resample.snap_frame_rate`), and ``meta["frame_time"]`` keeps the written value.
``fps`` resamples the clip to that rate (any ratio).
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..asset import Asset
from ..clip import Clip
from ..errors import ImporterError
from ..math import quat_from_euler
from ..resample import resample_clip, snap_frame_rate
from ..skeleton import Skeleton

_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}
_F32_MAX = float(np.finfo(np.float32).max)
MAX_BVH_BYTES = 1 << 30          # documented cap (docs/reliability.md): larger files are refused unread


# ---- validation (hostile input, docs/reliability.md): checked before anything is allocated
def _check_channel_count(n, joint, fail):
    """A joint has 0..6 channels (3 positions, 3 rotations); anything else is refused at once."""
    if joint is None:
        raise fail("CHANNELS outside a joint (or inside an End Site)")
    if not 0 <= n <= 6:
        raise fail(f"joint {joint!r}: CHANNELS {n}: a joint has 0 to 6 channels")


def _check_channels(ch, joint, fail, before=None):
    if before:
        raise fail(f"joint {joint!r} has a second CHANNELS line")
    if len(set(ch)) != len(ch):
        raise fail(f"joint {joint!r}: a channel is listed twice in CHANNELS {' '.join(ch)}")


def load_bvh(path, fps=None, end_sites=False) -> Asset:
    """Import a BVH file: one clip, joints parent-first, offsets in the file's unit (``meta['unit_cm']``).

    ``fps`` resamples the clip (frames per second); ``end_sites`` keeps End Sites as leaf joints.
    Rotations follow each joint's channel order; raises ImporterError naming the file."""
    from ..files import read_input
    path = Path(path)
    text = read_input(path, MAX_BVH_BYTES).decode("utf-8", errors="replace")
    return parse_bvh(text, path, fps=fps, end_sites=end_sites)


def _word(tok) -> str:
    """A token of the file as a message quotes it: repr, at most 24 characters."""
    return repr(tok if len(tok) <= 24 else tok[:21] + "...")


def _channel_problem(joint, n, raw):
    """Why ``CHANNELS n raw...`` is refused: a name that is no channel (a keyword where the count
    said more names: the count is wrong)."""
    known = "Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation"
    k = next((k for k, t in enumerate(raw) if t.lower() not in _ROT and t.lower() not in _POS), None)
    if k is None:
        return f"joint {joint!r}: HIERARCHY ends inside CHANNELS {n}"
    bad = raw[k]
    if bad.upper() in ("JOINT", "END", "OFFSET", "CHANNELS", "ROOT", "{", "}", "MOTION"):
        return f"joint {joint!r}: CHANNELS {n} is followed by {k} channel names, then {_word(bad)}"
    return f"joint {joint!r}: unknown channel {_word(bad)} in CHANNELS (expected {known})"


def parse_bvh(text: str, path="<bvh>", fps=None, end_sites=False) -> Asset:
    fail = lambda msg: ImporterError(msg, path)
    if text.startswith("\ufeff"):        # a UTF-8 byte-order mark (Windows editors write one)
        text = text[1:]
    m = re.search(r"^[ \t]*MOTION[ \t\r]*$", text, re.M)   # [ \t], not \s: linear in the text size
    if not text.lstrip().upper().startswith("HIERARCHY"):
        raise fail("not a BVH file (no HIERARCHY at the start)")
    if m is None:
        raise fail("no MOTION section")
    tokens = text[:m.start()].split()
    names, parents, offsets, channels = [], [], [], []
    end_sites_meta = {}
    end_list = []                  # (enclosing joint, offset) of every End Site, in file order
    stack = []
    i = 1
    pending = None
    try:
        while i < len(tokens):
            tok = tokens[i]
            up = tok.upper()
            if up in ("ROOT", "JOINT"):
                name = tokens[i + 1]
                pending = ("joint", name)
                i += 2
            elif up == "END":
                pending = ("end", None)
                i += 2  # "End Site"
            elif tok == "{":
                if pending is None:
                    raise fail("unexpected '{' (not after ROOT name, JOINT name or End Site)")
                kind, name = pending
                pending = None
                if kind == "joint":
                    parents.append(stack[-1] if stack and stack[-1] >= 0 else (-1 if not stack else stack[-1]))
                    if stack and stack[-1] == -2:
                        raise fail("a joint inside an End Site")
                    names.append(name)
                    offsets.append(None)
                    channels.append([])
                    stack.append(len(names) - 1)
                else:
                    stack.append(-2)
                i += 1
            elif tok == "}":
                if not stack:
                    raise fail("unbalanced '}'")
                stack.pop()
                i += 1
            elif up == "OFFSET":
                raw = tokens[i + 1:i + 4]
                if len(raw) < 3 or not all(map(_is_number, raw)):
                    who = (f"joint {names[stack[-1]]!r}" if stack and stack[-1] >= 0 else
                           f"the End Site of {names[[x for x in stack if x >= 0][-1]]!r}" if stack else "HIERARCHY")
                    bad = next((x for x in raw if not _is_number(x)), None)
                    raise fail(f"{who}: OFFSET needs 3 numbers" + (f", got {_word(bad)}" if bad else ""))
                vals = [float(x) for x in raw]
                if stack and stack[-1] == -2:
                    owner = [s for s in stack if s >= 0][-1]
                    end_sites_meta.setdefault(names[owner], vals)
                    end_list.append((owner, vals))
                else:
                    if offsets[stack[-1]] is not None:
                        raise fail(f"joint {names[stack[-1]]!r} has a second OFFSET")
                    offsets[stack[-1]] = vals
                i += 4
            elif up == "CHANNELS":
                n = int(tokens[i + 1])
                _check_channel_count(n, names[stack[-1]] if stack and stack[-1] >= 0 else None, fail)
                raw = tokens[i + 2:i + 2 + n]
                ch = [c.lower() for c in raw]
                if len(ch) != n or any(c not in _ROT and c not in _POS for c in ch):
                    raise fail(_channel_problem(names[stack[-1]], n, raw))
                _check_channels(ch, names[stack[-1]], fail, channels[stack[-1]])
                channels[stack[-1]] = ch
                i += 2 + n
            else:
                raise fail(f"unexpected token {tok!r} in HIERARCHY")
    except (IndexError, ValueError) as e:
        if isinstance(e, ImporterError):
            raise
        raise fail("HIERARCHY is truncated or malformed") from None
    if stack:
        raise fail("HIERARCHY is truncated (unclosed '{')")
    if not names:
        raise fail("HIERARCHY has no joints")
    if any(o is None for o in offsets):
        raise fail(f"joint {names[offsets.index(None)]!r} has no OFFSET")
    for j, o in enumerate(offsets):                  # said here, by joint (float32 holds the rest pose)
        if not all(abs(v) <= _F32_MAX for v in o):
            raise fail(f"joint {names[j]!r}: OFFSET {' '.join(f'{v:g}' for v in o)} is not finite or "
                       "beyond the float32 range")
    # parents: the stack held the enclosing joint index; roots have -1
    parents = [p if p >= 0 else -1 for p in parents]
    if end_sites:
        _add_end_sites(names, parents, offsets, channels, end_list)

    motion = text[m.end():].splitlines()
    hdr = {}
    rows_start = 0
    for k, line in enumerate(motion):
        s = line.strip()
        if not s:
            continue
        low = s.lower()
        if low.startswith("frames:"):
            hdr["frames"] = s.split(":", 1)[1]
        elif low.startswith("frame time:"):
            hdr["frame_time"] = s.split(":", 1)[1]
        else:
            rows_start = k
            break
    else:
        rows_start = len(motion)
    try:
        n_header = int(hdr["frames"])
        frame_time = float(hdr["frame_time"])
    except (KeyError, ValueError):
        raise fail("MOTION lacks a valid 'Frames:' or 'Frame Time:' line") from None
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise fail(f"frame time {frame_time} is not a positive number")
    from ..clip import MAX_FPS, MIN_FPS
    if not 1 / MAX_FPS <= frame_time <= 1 / MIN_FPS:
        raise fail(f"frame time {frame_time:g} s is outside {1 / MAX_FPS:g} to {1 / MIN_FPS:g} s")
    n_ch = sum(len(c) for c in channels)
    if n_ch == 0:
        raise fail("HIERARCHY declares no CHANNELS: there is no motion to read")
    rows = [ln for ln in motion[rows_start:] if ln.strip()]
    if not rows:
        raise fail(f"MOTION has no frames (the header says {n_header})")
    parsed = []
    for k, r in enumerate(rows):
        try:
            parsed.append(np.array(r.split(), np.float64))
        except ValueError:
            if k == len(rows) - 1 and k > 0:    # the last line cut short mid-number ("... -21.9 -")
                parsed.append(np.zeros(sum(map(_is_number, r.split()))))   # the values before the cut
                break
            bad = next(x for x in r.split() if not _is_number(x))
            raise fail(f"MOTION row {k + 1} has a non-numeric value {bad!r}") from None
    if len(parsed) > 1 and len(parsed[-1]) < n_ch and len(parsed) <= n_header:
        # the file ends inside a row, short of the frames its header counts: a truncated copy (a
        # cut download, a full disk), not a header typo (complete rows short of the count: a warning)
        raise fail(f"truncated: the header says {n_header} frames, the file ends inside frame "
                   f"{len(parsed)} (row {len(parsed)} has {len(parsed[-1])} of the {n_ch} values)")
    data = np.array(parsed, dtype=object)
    good = [r for r in data if len(r) == n_ch]
    if len(good) != len(data):
        bad = len(data) - len(good)
        if len(good) == 0:
            raise fail(f"no MOTION row has the {n_ch} values the HIERARCHY declares")
        which = [k + 1 for k, r in enumerate(data) if len(r) != n_ch]
        if which[0] < len(data):    # a damaged row inside: skipping it would move every later frame
            k = which[0]
            raise fail(f"MOTION row {k} has {len(data[k - 1])} values, the HIERARCHY declares {n_ch}: a damaged "
                       f"row (skipping it would move the {len(data) - k} frames after it one frame earlier)")
        where = ", ".join(map(str, which[:5])) + (", ..." if len(which) > 5 else "")
        warnings.warn(f"{path}: {bad} MOTION row{'s do' if bad > 1 else ' does'} not have {n_ch} values "
                      f"(row{'s' if bad > 1 else ''} {where}); skipped", stacklevel=2)
    values = np.array(good, np.float64).reshape(-1, n_ch)
    if len(values) != n_header:
        warnings.warn(f"{path}: header says {n_header} frames, data has {len(values)}; using the data", stacklevel=2)
    if not np.isfinite(values).all():
        r, c = np.argwhere(~np.isfinite(values))[0]
        raise fail(f"MOTION contains NaN or inf (row {r + 1}, value {c + 1}: {values[r, c]})")
    if (np.abs(values) > _F32_MAX).any():            # finite here, inf once stored as float32
        r, c = np.argwhere(np.abs(values) > _F32_MAX)[0]
        raise fail(f"MOTION row {r + 1}, value {c + 1}: {values[r, c]:g} is beyond the float32 range")
    F, J = len(values), len(names)
    T = np.broadcast_to(np.asarray(offsets, np.float64), (F, J, 3)).copy()
    R = np.zeros((F, J, 4))
    col = 0
    added = []                                       # joints whose position channels add to the OFFSET
    for j, ch in enumerate(channels):
        rot_cols = [col + k for k, c in enumerate(ch) if c in _ROT]
        order = "".join(_ROT[c] for c in ch if c in _ROT)
        pos = {_POS[c]: col + k for k, c in enumerate(ch) if c in _POS}
        add = pos and _adds_to_offset(offsets[j], values, pos)
        if add:
            added.append(names[j])
        for axis, c in pos.items():
            T[:, j, axis] = values[:, c] + (offsets[j][axis] if add else 0.0)
        if order:
            R[:, j] = quat_from_euler(values[:, rot_cols], order)
        else:
            R[:, j, 3] = 1
        col += len(ch)
    rest_t = np.asarray(offsets, np.float32)
    rest_r = np.tile(np.array([0, 0, 0, 1], np.float32), (J, 1))
    sk, order = Skeleton.build(names, parents, rest_t, rest_r, path=path)
    rate = snap_frame_rate(frame_time, hdr["frame_time"])
    clip = Clip(Path(str(path)).stem, rate, T[:, order].astype(np.float32), R[:, order].astype(np.float32),
                np.ones((F, J, 3), np.float32))
    if fps is not None:
        clip = resample_clip(clip, fps)
    return Asset(sk, [clip], [], [], source=str(path),
                 meta={"format": "bvh", "unit_cm": 1.0, "frame_time": frame_time,
                       "rotation_orders": sorted({"".join(_ROT[c] for c in ch if c in _ROT) for ch in channels} - {""}),
                       "end_sites": end_sites_meta, "end_site_joints": bool(end_sites),
                       **({"offset_plus_channels": added} if added else {})})


def _adds_to_offset(offset, values, pos):
    """Whether a joint's position channels are offsets from its OFFSET (position = OFFSET + channels,
    the reading of Meredith & Maddock's BVH description: iClone's exports put the hips' height in
    the OFFSET and its motion in the channels) rather than the position itself (OFFSET = the rest or
    first frame's position, channels absolute, as most writers and readers take them). Told apart
    on the vertical (Y, else the first position channel): the channels' median is nearer 0 than the
    OFFSET. The same either way for an OFFSET of 0 (CMU's)."""
    axis = 1 if 1 in pos else next(iter(pos))
    m = float(np.median(values[:, pos[axis]]))
    return offset[axis] != 0 and abs(m) < abs(m - offset[axis])


def _add_end_sites(names, parents, offsets, channels, end_list):
    """Append every End Site as a joint ``<parent>_End`` (``_End2``... on a clash), no channels."""
    taken = set(names)
    for owner, off in end_list:
        base = f"{names[owner]}_End"
        name, k = base, 2
        while name in taken:
            name, k = f"{base}{k}", k + 1
        taken.add(name)
        names.append(name)
        parents.append(owner)
        offsets.append(list(off))
        channels.append([])


def _is_number(text) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
