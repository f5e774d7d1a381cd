"""Immutable skeleton: joint names, parent table (parent-first), bind pose and inverse bind matrices."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import HierarchyError, DataError
from .math import trs_to_mat, invert_affine

__all__ = ["Skeleton", "sort_parent_first", "depth_levels", "signature_mismatch", "INHERIT_NORMAL",
           "INHERIT_IGNORE_PARENT_SCALE", "INHERIT_COMPONENTWISE_SCALE"]


def signature_mismatch(a, b) -> str | None:
    """Why two skeleton signatures (``Skeleton.signature``) differ, or None when they are equal."""
    if a is None or b is None or a == b:
        return None
    (na, pa), (nb, pb) = a, b
    if len(na) != len(nb):
        return f"{len(na)} joints vs {len(nb)}"
    for j, (x, y) in enumerate(zip(na, nb)):
        if x != y:
            return f"joint {j} is {x!r} vs {y!r}"
    j = next(j for j, (x, y) in enumerate(zip(pa, pb)) if x != y)
    return f"joint {na[j]!r} has parent {pa[j]} vs {pb[j]}"

# How a joint inherits its parent's transform (ufbx's ``ufbx_inherit_mode``, same numbers)
INHERIT_NORMAL = 0                 # world = parent_world · T · R · S
INHERIT_IGNORE_PARENT_SCALE = 1    # Maya segment scale compensation (FBX InheritType 2, "Rrs")
INHERIT_COMPONENTWISE_SCALE = 2    # MotionBuilder / FBX InheritType 0 ("RrSs"): parent scale after child rotation


def inherit_sources(parents, modes) -> np.ndarray:
    """Per joint, the joint whose inherited scale multiplies its own (-1: none), as ufbx's
    ``inherit_scale_node``: the parent for componentwise joints; for ignore-parent-scale joints the
    parent's source when the parent is not normal, else none."""
    src = np.full(len(parents), -1, np.int32)
    for j, p in enumerate(np.asarray(parents).tolist()):
        if p < 0:
            continue
        if modes[j] == INHERIT_COMPONENTWISE_SCALE:
            src[j] = p
        elif modes[j] == INHERIT_IGNORE_PARENT_SCALE and modes[p] != INHERIT_NORMAL:
            src[j] = src[p]
    return src


def _integers(values, what, path=None) -> np.ndarray:
    """``values`` as int64, or a DataError where one is not a whole number (0.5 was taken as 0)."""
    a = np.asarray(values)
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    try:
        f = a.astype(np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{what} must be whole numbers, got {values!r:.60}", path) from None
    if not (np.isfinite(f).all() and (f == np.round(f)).all()) or a.dtype == np.bool_:
        raise DataError(f"{what} must be whole numbers, got {values!r:.60}", path)
    return f.astype(np.int64)


def sort_parent_first(parents, names=None, path=None) -> np.ndarray:
    """Return ``order`` (new index -> old index) listing every parent before its children.

    Depth-first pre-order, children in their original order, so chains stay contiguous.
    Raises HierarchyError on cycles and out-of-range parents.
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    label = (lambda j: repr(names[j]) if names is not None else f"#{j}")
    bad = np.nonzero((parents < -1) | (parents >= n))[0]
    if len(bad):
        j = int(bad[0])
        raise HierarchyError(f"joint {label(j)} has parent index {int(parents[j])}, out of range [-1, {n})", path)
    children = [[] for _ in range(n)]
    for j, p in enumerate(parents.tolist()):
        if p == j:
            raise HierarchyError(f"joint {label(j)} is its own parent (cycle)", path)
        if p >= 0:
            children[p].append(j)
    order = []
    stack = [j for j in range(n - 1, -1, -1) if parents[j] < 0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    if len(order) != n:
        missing = sorted(set(range(n)) - set(order))
        raise HierarchyError(f"hierarchy has a cycle through joint {label(missing[0])} "
                             f"({len(missing)} joints unreachable from any root)", path)
    return np.asarray(order, dtype=np.int64)


def depth_levels(parents) -> list[np.ndarray]:
    """Group joints by depth; level k's parents all lie in level k-1 (roots in level 0)."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), np.int64)
    for j, p in enumerate(parents.tolist()):
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.nonzero(depth == d)[0] for d in range(int(depth.max(initial=-1)) + 1)]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy sorted parent-first (``parents[j] < j``; -1 for roots).

    ``rest_*`` hold the rest pose as local TRS: the pose the file gives the skeleton (a glTF node's
    TRS, an FBX model's local transform, a BVH's offsets), which is often but not always the bind
    pose; ``inverse_bind`` (J, 4, 4) maps model space to each joint's bind space (Mᵢ⁻¹ of the
    design's skinning equation), the pose the skin was bound in (``bind_world()``). Skinning at the
    rest pose gives the bind mesh only where the two agree (Fox.glb; not CesiumMan, max7 or Kenney).

    ``inherit_mode[j]`` (J,) uint8 says how joint j inherits its parent's transform, exactly as ufbx
    composes FBX hierarchies. Every joint keeps an unscaled world matrix U and an inherited scale
    s̃ (world = U · diag(s̃)); with the parent's U_p, s̃_p and the joint's local T, R, S:

    - ``INHERIT_NORMAL`` (0): world = world_p · T · R · S  (U = world_p · T · R, s̃ = S)
    - ``INHERIT_IGNORE_PARENT_SCALE`` (1, Maya segment scale compensation): U = U_p · T(s̃_p ⊙ t) · R,
      s̃ = S ⊙ s̃_src (the parent's scale is dropped; with a normal parent this is
      world_p · T · S_p⁻¹ · R · S)
    - ``INHERIT_COMPONENTWISE_SCALE`` (2, MotionBuilder): U = U_p · T(s̃_p ⊙ t) · R, s̃ = S ⊙ s̃_p
      (the parent's scale applies along the child's own axes, after its rotation)

    ``inherit_source[j]`` (derived) is src above: the parent for componentwise joints, the parent's
    source for an ignore-parent-scale joint under a non-normal parent, else -1 (s̃_src = 1). Roots
    are normal. ``scale_compensate`` (the older name) is accepted as input and kept as the mask of
    mode-1 joints.
    """

    names: tuple
    parents: np.ndarray
    rest_translations: np.ndarray
    rest_rotations: np.ndarray
    rest_scales: np.ndarray
    inverse_bind: np.ndarray
    scale_compensate: np.ndarray | None = None
    inherit_mode: np.ndarray | None = None
    levels: list = field(init=False, repr=False)
    first_child: np.ndarray = field(init=False, repr=False)
    inherit_source: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        J = len(self.names)
        if J == 0:        # (a package's empty skeleton was taken, then hung exports and bakes)
            raise HierarchyError("a skeleton needs at least one joint, this one has none")
        if not all(isinstance(n, str) for n in self.names):
            bad = next(n for n in self.names if not isinstance(n, str))
            raise DataError(f"joint names must be strings, got {bad!r}")
        p = np.asarray(self.parents)
        p = p.astype(np.int32, copy=False) if p.dtype == np.int32 else _integers(p, "parents").astype(np.int32)
        if p.shape != (J,):
            raise DataError(f"parents has shape {p.shape}, expected ({J},)")
        if not all(-1 <= pj < j for j, pj in enumerate(p.tolist())):
            raise HierarchyError("joints are not sorted parent-first (use Skeleton.build)")
        if len(set(self.names)) != J:
            dup = next(n for n in self.names if list(self.names).count(n) > 1)
            raise HierarchyError(f"duplicate joint name {dup!r}")
        for name, arr, shape in (("rest_translations", self.rest_translations, (J, 3)),
                                 ("rest_rotations", self.rest_rotations, (J, 4)),
                                 ("rest_scales", self.rest_scales, (J, 3)),
                                 ("inverse_bind", self.inverse_bind, (J, 4, 4))):
            a = np.ascontiguousarray(arr, np.float32)
            if a.shape != shape:
                raise DataError(f"{name} has shape {a.shape}, expected {shape}")
            if not np.isfinite(a).all():
                raise DataError(f"{name} contains NaN or inf")
            object.__setattr__(self, name, a)
        if self.inherit_mode is not None:
            mode = np.asarray(self.inherit_mode)
            if mode.shape != (J,):
                raise DataError(f"inherit_mode has shape {mode.shape}, expected ({J},)")
            if mode.size and (mode.min() < 0 or mode.max() > INHERIT_COMPONENTWISE_SCALE):
                raise DataError(f"inherit_mode has value {int(mode.max())}, expected 0, 1 or 2")
        else:
            ssc = np.zeros(J, np.uint8) if self.scale_compensate is None else np.asarray(self.scale_compensate)
            if ssc.shape != (J,):
                raise DataError(f"scale_compensate has shape {ssc.shape}, expected ({J},)")
            mode = np.where(ssc != 0, INHERIT_IGNORE_PARENT_SCALE, INHERIT_NORMAL)
        mode = np.ascontiguousarray(np.where(p >= 0, mode, INHERIT_NORMAL), np.uint8)
        object.__setattr__(self, "inherit_mode", mode)
        object.__setattr__(self, "scale_compensate", (mode == INHERIT_IGNORE_PARENT_SCALE).astype(np.uint8))
        object.__setattr__(self, "inherit_source", inherit_sources(p, mode))
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "parents", p)
        object.__setattr__(self, "levels", depth_levels(p))
        fc = np.full(J, -1, np.int32)
        for j in range(J - 1, -1, -1):
            if p[j] >= 0:
                fc[p[j]] = j
        object.__setattr__(self, "first_child", fc)

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, names, parents, translations, rotations, scales=None, inverse_bind=None, path=None,
              scale_compensate=None, inherit_mode=None):
        """Build from an arbitrary hierarchy; returns ``(skeleton, order)`` with order[new] = old.

        Missing inverse bind matrices are computed from the rest pose. ``inherit_mode`` (J,) (or the
        older ``scale_compensate`` mask) in the input order.
        """
        names = [str(n) if n else f"joint_{i}" for i, n in enumerate(names)]
        if not names:
            raise HierarchyError("a skeleton needs at least one joint, this one has none", path)
        seen = {}
        for i, n in enumerate(names):
            if n in seen:
                raise HierarchyError(f"duplicate joint name {n!r} (joints {seen[n]} and {i})", path)
            seen[n] = i
        parents = _integers(parents, "parents", path)
        if parents.shape != (len(names),):               # (a shorter list silently dropped joints)
            raise DataError(f"{len(names)} joint names but parents of shape {parents.shape}; one parent per joint", path)
        for nm, a, tail in (("translations", translations, (3,)), ("rotations", rotations, (4,)),
                            ("scales", scales, (3,)), ("inverse_bind", inverse_bind, (4, 4))):
            if a is not None and np.shape(a) != (len(names), *tail):
                raise DataError(f"rest {nm} have shape {np.shape(a)}, expected {(len(names), *tail)} "
                                f"for {len(names)} joints", path)
        order = sort_parent_first(parents, names, path)
        inv = np.empty(len(parents), np.int64)
        inv[order] = np.arange(len(order))
        new_parents = np.where(parents[order] < 0, -1, inv[np.maximum(parents[order], 0)])
        t = np.asarray(translations, np.float32)[order]
        r = np.asarray(rotations, np.float32)[order]
        s = np.ones_like(t) if scales is None else np.asarray(scales, np.float32)[order]
        for nm, a in (("translations", t), ("rotations", r), ("scales", s)):
            if not np.isfinite(a).all():
                raise DataError(f"rest {nm} contain NaN or inf", path)
        if inverse_bind is None:
            ib = None
        else:
            ib = np.asarray(inverse_bind, np.float32)[order]
        ssc = None if scale_compensate is None else np.asarray(scale_compensate)[order]
        mode = None if inherit_mode is None else np.asarray(inherit_mode)[order]
        sk = cls(tuple(names[i] for i in order), new_parents.astype(np.int32), t, r, s,
                 np.zeros((len(order), 4, 4), np.float32) if ib is None else ib, ssc, mode)
        if ib is None:
            object.__setattr__(sk, "inverse_bind", invert_affine(sk.rest_world().astype(np.float64)).astype(np.float32))
        return sk, order

    # ------------------------------------------------------------------ queries
    def __repr__(self):
        roots = [self.names[j] for j in np.nonzero(np.asarray(self.parents) < 0)[0][:4]]
        return f"Skeleton({self.num_joints} joints, depth {self.depth}, roots {roots})"

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def depth(self) -> int:
        return len(self.levels)

    def index(self, name: str) -> int:
        """Index of joint ``name``; an unknown name is a DataError naming the closest joint names
        (case-insensitive, as :func:`skelanim.clip.clip_index` does for clips)."""
        try:
            return self.names.index(name)
        except ValueError:
            import difflib
            s, low = str(name).strip().lower(), [x.lower() for x in self.names]
            close = [x for x, lx in zip(self.names, low) if lx == s]       # the name but for case
            if not close:
                close = [self.names[low.index(m)] for m in difflib.get_close_matches(s, low, n=3, cutoff=0.6)]
                close += [x for x in self.names if s and s in x.lower() and x not in close][:max(0, 3 - len(close))]
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise DataError(f"no joint named {name!r}{hint} ({self.num_joints} joints)") from None

    @property
    def signature(self) -> tuple:
        """(names, parents) as tuples: what a clip must match to play on this skeleton. Clips are
        stamped with it (``clip.skeleton_signature``) when an :class:`~skelanim.asset.Asset` takes
        them, so a clip of another skeleton with the same joint count is refused."""
        sig = self.__dict__.get("_signature")
        if sig is None:
            sig = (tuple(self.names), tuple(int(p) for p in self.parents))
            object.__setattr__(self, "_signature", sig)
        return sig

    @property
    def compensates_scale(self) -> bool:
        """True when some joint does not inherit normally (the general local-to-world kernel runs)."""
        return bool(self.inherit_mode.any())

    def rest_world(self) -> np.ndarray:
        """World matrices (J, 4, 4) float32 of the rest pose (``rest_*``; see the class docstring
        for how it may differ from the bind pose, ``bind_world()``)."""
        from .runtime import pose_to_world, Pose
        # one pose: the NumPy path (no Numba import, so `skelanim info` starts fast)
        return pose_to_world(self, Pose(self.rest_translations[None], self.rest_rotations[None],
                                        self.rest_scales[None]), backend="numpy")[0]

    def bind_world(self) -> np.ndarray:
        """World bind matrices Mᵢ (inverse of ``inverse_bind``)."""
        return invert_affine(self.inverse_bind.astype(np.float64)).astype(np.float32)

    def height(self) -> float:
        """Size of the skeleton: the diagonal of its bind-pose joint bounding box (never 0)."""
        p = self.bind_world()[:, :3, 3]
        d = float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0
        return d if d > 0 else 1.0
