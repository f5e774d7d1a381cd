"""Motion datasets: a folder of motion files -> groups of clips that share one skeleton -> padded
arrays for training (rotations as quaternions or 6D, root trajectory, FK positions, mask, lengths).

    ds = skelanim.data.load_dir("mocap/", "**/*.bvh", fps=30, units="m", unit_cm=5.644)
    g = ds.largest()                       # the group with the most clips
    a = g.arrays(rotation="6d")            # dict of padded NumPy arrays, (C, F, J, ...)
    for batch in g.batches(64): ...        # streaming: decode/FK a batch at a time
    mm = g.to_memmap("cache/")             # .npy memory maps for sets larger than memory

Files are loaded with :func:`skelanim.load` (``fps`` resamples every format, any ratio) and
grouped by skeleton: identical joint names and parent table (``group_by="skeleton"``), the parent
table only (``"topology"``: same hierarchy, names may differ), or everything in one group
(``None``: the skeletons must then agree in names and parents). Bone offsets may differ inside a
group (different subjects): each clip keeps its own translations, and FK uses them.

With ``cache=False`` (streaming) only the skeletons and clip lengths stay in memory; a clip's keys
are loaded again when a batch needs them. Compressed ``.spu`` packages are memory-mapped and their
clips decoded only when sampled.
"""
from __future__ import annotations

import math
import numbers
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DataError, SkelanimError
from .math import quat_to_mat3

__all__ = ["load_dir", "MotionDataset", "MotionGroup", "UNITS_CM", "rotations_to_6d"]

UNITS_CM = {"cm": 1.0, "m": 100.0, "mm": 0.1, "in": 2.54, "inch": 2.54, "ft": 30.48}


def rotations_to_6d(q):
    """Unit quaternions (..., 4) x, y, z, w to the 6D representation (..., 6): the rotation
    matrix's first column, then its second (as ``skelanim.tensor.matrix_to_sixd``)."""
    m = quat_to_mat3(np.asarray(q, np.float64))
    return np.concatenate([m[..., :, 0], m[..., :, 1]], -1).astype(np.float32)


@dataclass
class _Item:
    path: Path
    clip: str                  # clip name inside the file
    num_frames: int
    fps: float


class MotionGroup:
    """Clips that share one skeleton (``skeleton``: the first file's, in the dataset's units)."""

    def __init__(self, dataset, skeleton, items):
        self.dataset = dataset
        self.skeleton = skeleton
        self.items = items

    def __len__(self):
        return len(self.items)

    def __repr__(self):
        return (f"MotionGroup({len(self)} clips, {self.skeleton.num_joints} joints, "
                f"{int(self.lengths.sum())} frames, root {self.skeleton.names[0]!r})")

    @property
    def lengths(self) -> np.ndarray:
        """Frames per clip (C,) int64."""
        return np.array([it.num_frames for it in self.items], np.int64)

    @property
    def names(self) -> list:
        """``"<file>:<clip>"`` per clip."""
        return [f"{it.path.name}:{it.clip}" for it in self.items]

    def clip(self, i):
        """Clip i (resampled and in the dataset's units): a dense Clip, or a compressed clip that
        decodes on access."""
        it = self.items[i]
        return self.dataset._clip(it)

    def arrays(self, indices=None, rotation="quat", positions=True, max_frames=None):
        """Padded arrays of the clips ``indices`` (default: all), a dict of NumPy arrays:

        - ``rotations`` (C, F, J, 4) unit quaternions x, y, z, w (identity where padded), or
          (C, F, J, 6) with ``rotation="6d"``
        - ``translations`` (C, F, J, 3) local translations; ``scales`` (C, F, J, 3)
        - ``root`` (C, F, 3) the root joint's trajectory (world position of joint 0)
        - ``positions`` (C, F, J, 3) FK world joint positions (skipped with ``positions=False``)
        - ``mask`` (C, F) bool, True on real frames; ``lengths`` (C,) int64; ``fps`` (C,) float64

        F = the longest clip (or ``max_frames``: longer clips are cut). Units: the dataset's.
        """
        from .runtime import Pose, pose_to_world
        idx = range(len(self)) if indices is None else [int(i) for i in np.atleast_1d(indices)]
        idx = list(idx)
        if rotation not in ("quat", "6d"):
            raise DataError(f"rotation must be 'quat' or '6d', got {rotation!r}")
        n = len(self.items)
        for i in idx:
            if not -n <= i < n:
                raise DataError(f"arrays: clip index {i} is out of range: the group has {n} clips (0..{n - 1})")
        lens = np.array([self.items[i].num_frames for i in idx], np.int64)
        if max_frames is not None and (isinstance(max_frames, bool) or not float(max_frames).is_integer()
                                       or max_frames < 1):
            raise DataError(f"arrays: max_frames must be a whole number >= 1 (frames per clip), got {max_frames!r}")
        F = int(lens.max(initial=0)) if max_frames is None else int(max_frames)
        lens = np.minimum(lens, F)
        C, J = len(idx), self.skeleton.num_joints
        from .memory import check_fits
        per = 4 * (3 + 4 + 3 + (3 if positions else 0)) + (24 if rotation == "6d" else 0)
        check_fits(float(C) * F * J * per, f"{C} clips x {F:,} frames x {J} joints", "pass max_frames= or fewer indices",
                   option=False)
        T = np.zeros((C, F, J, 3), np.float32)
        R = np.zeros((C, F, J, 4), np.float32)
        R[..., 3] = 1
        S = np.ones((C, F, J, 3), np.float32)
        fps = np.zeros(C, np.float64)
        for k, i in enumerate(idx):              # one loop over clips (not frames or joints)
            c = self.clip(i)
            n = int(lens[k])
            t, r, s = _keys(c)
            T[k, :n], R[k, :n], S[k, :n] = t[:n], r[:n], s[:n]
            fps[k] = c.fps
        mask = np.arange(F)[None, :] < lens[:, None]
        out = {"translations": T, "scales": S, "mask": mask, "lengths": lens, "fps": fps}
        if positions:
            w = pose_to_world(self.skeleton, Pose(T, R, S))           # (C, F, J, 4, 4), one batched pass
            out["positions"] = np.where(mask[..., None, None], w[..., :3, 3], 0).astype(np.float32)
            out["root"] = out["positions"][:, :, 0].copy()
        else:
            out["root"] = T[:, :, 0].copy()
        out["rotations"] = rotations_to_6d(R) if rotation == "6d" else R
        if rotation == "6d":
            out["rotations"][~mask] = rotations_to_6d(np.array([0, 0, 0, 1.0]))
        return out

    def batches(self, batch_size=32, shuffle=False, seed=0, **kw):
        """Yield ``(indices, arrays)`` for consecutive (or shuffled) batches of clips; each batch is
        padded to its own longest clip. Memory: one batch at a time."""
        order = np.arange(len(self))
        if shuffle:
            np.random.default_rng(seed).shuffle(order)
        for s in range(0, len(order), batch_size):
            b = order[s:s + batch_size]
            yield b, self.arrays(b, **kw)

    def to_memmap(self, directory, rotation="quat", batch_size=32):
        """Write every padded array as ``<directory>/<name>.npy`` batch by batch (never the whole set
        in memory) and return them opened as read-only memory maps (a dict like :meth:`arrays`)."""
        from numpy.lib.format import open_memmap
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        C, J, F = len(self), self.skeleton.num_joints, int(self.lengths.max(initial=0))
        shapes = {"rotations": ((C, F, J, 6 if rotation == "6d" else 4), np.float32),
                  "translations": ((C, F, J, 3), np.float32), "scales": ((C, F, J, 3), np.float32),
                  "positions": ((C, F, J, 3), np.float32), "root": ((C, F, 3), np.float32),
                  "mask": ((C, F), np.bool_), "lengths": ((C,), np.int64), "fps": ((C,), np.float64)}
        tmp = {k: d / f".{k}.tmp.npy" for k in shapes}
        mms = {k: open_memmap(tmp[k], mode="w+", dtype=dt, shape=sh) for k, (sh, dt) in shapes.items()}
        for b, arr in self.batches(batch_size, rotation=rotation, max_frames=F):
            for k, m in mms.items():
                m[b] = arr[k]
        for k, m in mms.items():
            m.flush()
            del m
            tmp[k].replace(d / f"{k}.npy")
        mms.clear()
        return {k: np.load(d / f"{k}.npy", mmap_mode="r") for k in shapes}


def _keys(c):
    """Frame arrays T, R, S of a clip at its own uniform keys (compressed clips decode here)."""
    if hasattr(c, "translations") and getattr(c, "uniform", True):
        return c.translations, c.rotations, c.scales
    return c.sample(c.frame_times(), loop=False)


class MotionDataset:
    """Groups of clips (:class:`MotionGroup`) loaded from a folder by :func:`load_dir`."""

    def __init__(self, groups, files, fps, units, unit_cm, end_sites, cache, skipped):
        self.groups = groups
        self.files = files
        self.fps = fps
        self.units = units
        self.unit_cm = unit_cm
        self.end_sites = end_sites
        self.cache = cache
        self.skipped = skipped            # [(path, message)] files that could not be loaded
        self._lru = OrderedDict()

    def __len__(self):
        return len(self.groups)

    def __getitem__(self, i) -> MotionGroup:
        return self.groups[i]

    def __iter__(self):
        return iter(self.groups)

    def __repr__(self):
        return f"MotionDataset({len(self.files)} files, {len(self.groups)} skeleton groups: {[len(g) for g in self.groups]} clips)"

    def largest(self) -> MotionGroup:
        """The group with the most clips (ties: the most frames)."""
        if not self.groups:
            raise DataError("the dataset has no clips")
        return max(self.groups, key=lambda g: (len(g), int(g.lengths.sum())))

    # -- loading
    def _scale(self, asset):
        if self.units is None:
            return 1.0
        from .units import asset_units
        own = float(asset.meta.get("unit_cm", 1.0) or 1.0)
        src = self.unit_cm if self.unit_cm is not None and asset_units(asset)["assumed"] else own
        return src / UNITS_CM[self.units]

    def _load(self, path):
        from .io import load
        a = self._lru.get(path)
        if a is not None:
            self._lru.move_to_end(path)
            return a
        a = load(path, end_sites=self.end_sites if path.suffix.lower() == ".bvh" else False)
        if self.fps is not None:        # frames 1/fps apart (no shorter last interval to the clip's end)
            from .asset import Asset
            from .resample import resample_clip
            a = Asset(a.skeleton, [resample_clip(c, self.fps, keep_end=False) for c in a.clips], a.meshes,
                      a.skins, a.source, dict(a.meta))
        a = _scaled(a, self._scale(a))
        self._lru[path] = a
        keep = 1 << 30 if self.cache else 4
        while len(self._lru) > keep:
            self._lru.popitem(last=False)
        return a

    def _clip(self, it):
        return self._load(it.path).clip(it.clip)


def _scaled(asset, s):
    """The asset with every length multiplied by s (skeleton rest pose, inverse binds, clips)."""
    if s == 1.0:
        return asset
    from .asset import Asset
    from .clip import Clip
    from .skeleton import Skeleton
    sk = asset.skeleton
    ib = sk.inverse_bind.copy()
    ib[:, :3, 3] *= s
    # every field but the lengths kept: the inheritance modes too (a componentwise-scale rig lost them,
    # and with them its FK, only when a unit conversion was asked for)
    sk2 = Skeleton(sk.names, sk.parents, sk.rest_translations * s, sk.rest_rotations, sk.rest_scales, ib,
                   sk.scale_compensate, sk.inherit_mode)
    clips = []
    for c in asset.clips:
        d = c.to_dense()
        clips.append(Clip(d.name, d.fps, d.translations * s, d.rotations, d.scales, d.times, d.morph_weights))
    return Asset(sk2, clips, [], [], asset.source, dict(asset.meta, unit_cm=float(asset.meta.get("unit_cm", 1.0)) / s))


def load_dir(path, pattern="*.bvh", fps=None, units=None, unit_cm=None, group_by="skeleton",
             end_sites=False, cache=True, on_error="raise") -> MotionDataset:
    """Load every file under ``path`` matching ``pattern`` (a glob; ``"**/*.bvh"`` recurses; any
    format :func:`skelanim.load` reads, ``.spu`` packages included) into a :class:`MotionDataset`.

    - ``fps``: resample every clip to this uniform rate (any ratio; frames exactly 1/fps apart, so
      the last is the last grid time at or before the clip's end, unlike ``load(fps=)``, which adds
      a key at the end; None keeps each clip's rate, BVH rates snapped as
      :func:`skelanim.resample.snap_frame_rate` says).
    - ``units``: ``"m"``, ``"cm"``, ``"mm"``, ``"in"`` or ``"ft"`` to convert every length into;
      None keeps the files' units. The source unit is each file's own (``asset.meta["unit_cm"]``:
      glTF 100, FBX from the file), and for files that state none (BVH) ``unit_cm`` (centimetres
      per file unit, e.g. 5.644 for CMU's cgspeed BVH), else 1 cm assumed, with a warning.
    - ``group_by``: ``"skeleton"`` (joint names and parents), ``"topology"`` (parents) or None
      (one group: every file must have the same skeleton, else an error naming the first that differs).
    - ``end_sites``: BVH End Sites as joints (toe tips, head top).
    - ``cache``: keep loaded clips in memory; False streams (reloads a file when its clips are needed).
    - ``on_error``: ``"raise"`` or ``"skip"`` (unreadable files go to ``dataset.skipped``).
    """
    root = Path(path)
    if not root.is_dir():
        raise SkelanimError("not a directory", root)
    if units is not None and units not in UNITS_CM:
        raise DataError(f"units must be one of {', '.join(UNITS_CM)} or None, got {units!r}")
    if unit_cm is not None:
        from .units import check_unit_cm
        unit_cm = check_unit_cm(unit_cm, "load_dir: unit_cm")
    if group_by not in ("skeleton", "topology", None):
        raise DataError(f"group_by must be 'skeleton', 'topology' or None, got {group_by!r}")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, numbers.Real)
                            or not (math.isfinite(fps) and fps > 0)):     # said once, not as the first file's
        raise DataError(f"fps must be a positive number, got {fps!r}")
    files = sorted(p for p in root.glob(pattern) if p.is_file())
    if not files:                    # a typo in the pattern: said now, not as "no clips" later
        import warnings
        warnings.warn(f"{root}: no file matches {pattern!r}; the dataset is empty", stacklevel=2)
    ds = MotionDataset([], files, fps, units, unit_cm, end_sites, cache, [])
    by_key = {}
    assumed = []            # files whose unit is assumed (BVH), when converting without unit_cm
    for f in files:
        try:
            a = ds._load(f)
        except SkelanimError as e:
            if on_error != "skip":
                raise
            ds.skipped.append((f, str(e)))
            continue
        sig = a.skeleton.signature
        key = sig if group_by == "skeleton" else sig[1] if group_by == "topology" else 0
        g = by_key.get(key)
        if g is None:
            g = by_key[key] = MotionGroup(ds, a.skeleton, [])
            ds.groups.append(g)
        elif group_by is None and g.skeleton.signature != sig:
            from .skeleton import signature_mismatch
            raise DataError(f"skeleton differs from {g.items[0].path.name}'s ({signature_mismatch(sig, g.skeleton.signature)}); "
                            f"use group_by='skeleton'", f)
        for c in a.clips:
            g.items.append(_Item(f, c.name, int(c.num_frames), float(c.fps)))
        if units is not None and unit_cm is None:
            from .units import asset_units
            if asset_units(a)["assumed"]:
                assumed.append(f)
        if not cache:
            ds._lru.pop(f, None)
    if assumed:
        import warnings
        warnings.warn(f"{root}: {len(assumed)} file(s) state no unit (BVH: {assumed[0].name}"
                      f"{', ...' if len(assumed) > 1 else ''}); assuming 1 cm per unit (pass unit_cm= to say otherwise: "
                      f"5.644 for CMU's cgspeed files)", stacklevel=2)
    return ds
