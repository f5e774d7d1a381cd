"""The in-memory asset every importer produces and every command consumes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import DataError
from .skeleton import Skeleton

__all__ = ["Skin", "Mesh", "Asset", "SKINNING_METHODS"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh in the skeleton's model (bind) space."""
    name: str
    positions: np.ndarray           # (V, 3) float32
    triangles: np.ndarray           # (T, 3) uint32
    normals: np.ndarray | None = None   # (V, 3)
    uvs: np.ndarray | None = None       # (V, 2)
    group: str = ""                     # the source mesh a primitive belongs to ("" = its own)
    # blend shapes / morph targets: position (and optional normal) deltas in bind space, applied
    # before skinning as p + sum_m w_m * delta_m; default weights where no clip animates them
    morph_targets: np.ndarray | None = None    # (M, V, 3) float32
    morph_normals: np.ndarray | None = None    # (M, V, 3) float32 or None
    morph_names: tuple = ()                     # (M,) str
    morph_defaults: np.ndarray | None = None   # (M,) float32, zeros when None
    def __repr__(self):
        m = f", {len(self.morph_names) or len(self.morph_targets)} morph targets" if self.morph_targets is not None else ""
        return f"Mesh({self.name!r}, {self.num_vertices} vertices, {len(self.triangles)} triangles{m})"

    # material, for display: base colour factor (RGBA in 0..1, display/sRGB values), per-vertex
    # colours (V, 4) in 0..1, and a base colour texture (H, W, 4) uint8 RGBA sampled at ``uvs``
    # (row 0 = the image's top, UV (0, 0) = its top-left corner, as glTF stores it; the FBX importer
    # flips FBX's bottom-left V)
    color: np.ndarray | None = None           # (4,) float32
    vertex_colors: np.ndarray | None = None   # (V, 4) float32
    texture: np.ndarray | None = None         # (H, W, 4) uint8

    def __post_init__(self):
        self._check_material()
        p = np.ascontiguousarray(self.positions, np.float32)
        t = np.ascontiguousarray(self.triangles, np.uint32).reshape(-1, 3)
        if p.ndim != 2 or p.shape[1] != 3:
            raise DataError(f"mesh {self.name!r}: positions have shape {p.shape}, expected (V, 3)")
        if not np.isfinite(p).all():
            raise DataError(f"mesh {self.name!r}: positions contain NaN or inf")
        if t.size and t.max() >= len(p):
            raise DataError(f"mesh {self.name!r}: triangle index {int(t.max())} out of range for {len(p)} vertices")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "triangles", t)
        n = self.normals
        if n is None or len(n) != len(p):
            n = vertex_normals(p, t)
        object.__setattr__(self, "normals", np.ascontiguousarray(n, np.float32))
        if self.uvs is not None:
            object.__setattr__(self, "uvs", np.ascontiguousarray(self.uvs, np.float32))
        if self.morph_targets is None:
            if self.morph_normals is not None or self.morph_names or self.morph_defaults is not None:
                raise DataError(f"mesh {self.name!r}: morph normals, names or defaults without morph targets")
            object.__setattr__(self, "morph_defaults", np.zeros(0, np.float32))
            return
        d = np.ascontiguousarray(self.morph_targets, np.float32)
        if d.ndim != 3 or d.shape[1:] != p.shape:
            raise DataError(f"mesh {self.name!r}: morph targets have shape {d.shape}, expected (M, {len(p)}, 3)")
        M = d.shape[0]
        names = tuple(str(x) for x in self.morph_names) or tuple(f"target_{i}" for i in range(M))
        w = np.zeros(M, np.float32) if self.morph_defaults is None else np.ascontiguousarray(self.morph_defaults, np.float32)
        dn = None if self.morph_normals is None else np.ascontiguousarray(self.morph_normals, np.float32)
        if len(names) != M or w.shape != (M,) or (dn is not None and dn.shape != d.shape):
            raise DataError(f"mesh {self.name!r}: {M} morph targets but {len(names)} names, "
                            f"defaults {w.shape}, normals {None if dn is None else dn.shape}")
        for nm, a in (("morph targets", d), ("morph normals", dn), ("morph defaults", w)):
            if a is not None and not np.isfinite(a).all():
                raise DataError(f"mesh {self.name!r}: {nm} contain NaN or inf")
        object.__setattr__(self, "morph_targets", d)
        object.__setattr__(self, "morph_normals", dn)
        object.__setattr__(self, "morph_names", names)
        object.__setattr__(self, "morph_defaults", w)

    def _check_material(self):
        if self.color is not None:
            c = np.asarray(self.color, np.float32).ravel()
            if c.shape not in ((3,), (4,)) or not np.isfinite(c).all():
                raise DataError(f"mesh {self.name!r}: colour {c.tolist()} is not 3 or 4 finite numbers")
            object.__setattr__(self, "color", np.clip(np.append(c, 1.0)[:4] if len(c) == 3 else c, 0, 1))
        if self.vertex_colors is not None:
            v = np.asarray(self.vertex_colors, np.float32)
            if v.ndim != 2 or v.shape[1] not in (3, 4) or len(v) != len(self.positions) or not np.isfinite(v).all():
                raise DataError(f"mesh {self.name!r}: vertex colours have shape {v.shape}, expected "
                                f"({len(self.positions)}, 4)")
            if v.shape[1] == 3:
                v = np.concatenate([v, np.ones((len(v), 1), np.float32)], 1)
            object.__setattr__(self, "vertex_colors", np.ascontiguousarray(np.clip(v, 0, 1)))
        if self.texture is not None:
            t = np.asarray(self.texture)
            if t.ndim != 3 or t.shape[2] != 4 or t.dtype != np.uint8 or not t.size:
                raise DataError(f"mesh {self.name!r}: texture {t.shape} {t.dtype}, expected (H, W, 4) uint8")
            object.__setattr__(self, "texture", np.ascontiguousarray(t))

    @property
    def num_morphs(self) -> int:
        return 0 if self.morph_targets is None else self.morph_targets.shape[0]

    @property
    def num_vertices(self):
        return len(self.positions)

    def bbox_diagonal(self) -> float:
        if not len(self.positions):
            return 1.0
        return float(np.linalg.norm(self.positions.max(0) - self.positions.min(0))) or 1.0


def vertex_normals(p, tris):
    n = np.zeros_like(p, dtype=np.float64)
    if len(tris):
        a, b, c = (p[tris[:, i]].astype(np.float64) for i in range(3))
        fn = np.cross(b - a, c - a)
        for i in range(3):
            np.add.at(n, tris[:, i], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(ln > 0, ln, 1)).astype(np.float32)


SKINNING_METHODS = ("linear", "dual_quaternion", "blended")


@dataclass(frozen=True, eq=False)
class Skin:
    """Per-vertex influences of a mesh: 4 joint indices and 4 normalized weights.

    ``method`` is how the source asks for the mesh to be skinned: ``"linear"`` (linear blend),
    ``"dual_quaternion"``, or ``"blended"``: per vertex, (1 - b) · linear + b · dual quaternion with
    b = ``dq_weights[v]`` (V,) in [0, 1] (Maya's "weight blended"; FBX skin deformer DQ weights).
    """
    mesh: str
    joints: np.ndarray   # (V, 4) uint16, indices into the skeleton
    weights: np.ndarray  # (V, 4) float32, each row sums to 1, heaviest first
    method: str = "linear"
    dq_weights: np.ndarray | None = None   # (V,) float32, "blended" only

    def __repr__(self):
        return f"Skin({self.mesh!r}, {len(self.weights)} vertices, {np.shape(self.weights)[1]} influences, {self.method})"

    def __post_init__(self):
        j = np.ascontiguousarray(self.joints, np.uint16)
        w = np.ascontiguousarray(self.weights, np.float32)
        if j.shape != w.shape or j.ndim != 2 or j.shape[1] != 4:
            raise DataError(f"skin {self.mesh!r}: joints {j.shape} / weights {w.shape}, expected (V, 4)")
        if not np.isfinite(w).all() or (w < 0).any():
            raise DataError(f"skin {self.mesh!r}: weights contain NaN, inf or negative values")
        if self.method not in SKINNING_METHODS:
            raise DataError(f"skin {self.mesh!r}: unknown skinning method {self.method!r} "
                            f"(expected one of {', '.join(SKINNING_METHODS)})")
        b = None
        if self.method == "blended":
            if self.dq_weights is None:
                raise DataError(f"skin {self.mesh!r}: blended skinning needs dq_weights (V,)")
            b = np.ascontiguousarray(self.dq_weights, np.float32)
            if b.shape != (len(w),) or not np.isfinite(b).all() or (b < 0).any() or (b > 1).any():
                raise DataError(f"skin {self.mesh!r}: dq_weights must be ({len(w)},) values in [0, 1], got {b.shape}")
        elif self.dq_weights is not None:
            raise DataError(f"skin {self.mesh!r}: dq_weights are for the blended method only")
        object.__setattr__(self, "joints", j)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "dq_weights", b)

    def dq_blend(self) -> np.ndarray:
        """(V,) share of dual-quaternion skinning per vertex: 0 linear, 1 DQ, else the blend."""
        if self.method == "blended":
            return self.dq_weights
        return np.full(len(self.weights), 1.0 if self.method == "dual_quaternion" else 0.0, np.float32)


def top_k_influences(joints, weights, k=4):
    joints = np.asarray(joints, np.int64)
    weights = np.asarray(weights, np.float64)
    if not np.isfinite(weights).all():
        raise DataError("skin weights contain NaN or inf")
    weights = np.maximum(weights, 0)
    if joints.shape[1] < k:
        pad = k - joints.shape[1]
        joints = np.pad(joints, ((0, 0), (0, pad)))
        weights = np.pad(weights, ((0, 0), (0, pad)))
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, order, 1)
    j = np.take_along_axis(joints, order, 1)
    s = w.sum(1, keepdims=True)
    empty = s[:, 0] <= 0
    w = np.where(s > 0, w / np.where(s > 0, s, 1), 0)
    w[empty, 0] = 1
    j = np.where(w > 0, j, 0)
    return j.astype(np.uint16), w.astype(np.float32)


@dataclass(eq=False)
class Asset:
    """Skeleton, clips, skins and meshes of one character, plus provenance."""
    skeleton: Skeleton
    clips: list = field(default_factory=list)
    meshes: list = field(default_factory=list)
    skins: list = field(default_factory=list)
    source: str = ""
    meta: dict = field(default_factory=dict)
    # chunks of types skelanim does not know, (type, name, payload bytes), kept from a package and
    # written back by save_package (the format's "unknown types are kept and skipped")
    user_chunks: list = field(default_factory=list)
    # timed events and float user curves per clip: {clip name: skelanim.tracks.ClipTracks} (TRAK chunks)
    tracks: dict = field(default_factory=dict)
    # the file this asset was loaded from ("builtin", a .spu, a source file), not stored: what the
    # errors about it name (a package's ``source`` is the file it was converted from)
    origin: str = field(default="", repr=False)

    def __repr__(self):
        clips = ", ".join(f"{c.name!r} {c.duration:.2f} s" for c in self.clips[:8]) + (", ..." if len(self.clips) > 8 else "")
        return (f"Asset({self.where or ''!r}, {self.skeleton.num_joints} joints, {len(self.clips)} clips [{clips}], "
                f"{len(self.meshes)} meshes, {len(self.skins)} skins)")

    @property
    def where(self) -> str | None:
        """The file errors about this asset name: the one it was loaded from, else its source."""
        return self.origin or self.source or None

    def __post_init__(self):
        # clips are stamped with the skeleton they belong to; a clip stamped by another skeleton
        # (different joint names or parents, even with the same joint count) is refused
        from .skeleton import signature_mismatch
        sig = self.skeleton.signature
        for c in self.clips:
            own = getattr(c, "skeleton_signature", None)
            why = signature_mismatch(own, sig)
            if why:
                raise DataError(f"clip {c.name!r} belongs to another skeleton ({why})", self.where)
            if own is None:
                object.__setattr__(c, "skeleton_signature", sig)

    def morph_slices(self) -> list:
        """Each mesh's columns in a clip's ``morph_weights`` (F, W): meshes in order, W = all targets."""
        out, k = [], 0
        for m in self.meshes:
            out.append(slice(k, k + m.num_morphs))
            k += m.num_morphs
        return out

    @property
    def num_morphs(self) -> int:
        return sum(m.num_morphs for m in self.meshes)

    def morph_defaults(self) -> np.ndarray:
        """(W,) default weights of every morph target, in ``morph_weights`` column order."""
        return np.concatenate([m.morph_defaults for m in self.meshes] + [np.zeros(0, np.float32)])

    def with_rest_clip(self) -> "Asset":
        """This asset, or for a static model (no clips) a copy with one 1-key clip ``"rest"`` holding
        the skeleton's rest pose (and the meshes' default morph weights), so that commands that play
        a clip (bake, render) show the model as it is authored."""
        if self.clips:
            return self
        from .clip import Clip
        sk = self.skeleton
        w = self.morph_defaults()[None] if self.num_morphs else None
        rest = Clip("rest", 30.0, sk.rest_translations[None], sk.rest_rotations[None], sk.rest_scales[None],
                    morph_weights=w)
        return Asset(sk, [rest], self.meshes, self.skins, self.source, dict(self.meta), origin=self.origin)

    def clip(self, name=None):
        """The clip chosen by name or index (``None``: the first); unknown names suggest close ones."""
        if not self.clips:
            raise DataError("this asset has no clips", self.where)
        if name is None:
            return self.clips[0]
        from .clip import clip_index
        return self.clips[clip_index([c.name for c in self.clips], name, self.where)]

    def skinned_meshes(self):
        """Pairs (mesh, skin) in file order."""
        by = {m.name: m for m in self.meshes}
        return [(by[s.mesh], s) for s in self.skins if s.mesh in by]

    def merged_skin(self, first_only=True):
        """Skinned meshes concatenated in file order: (Mesh, Skin) or None.

        ``first_only`` keeps the primitives of the first skinned source mesh (the bake contract).
        """
        pairs = self.skinned_meshes()
        if not pairs:
            return None
        if first_only:
            g = pairs[0][0].group or pairs[0][0].name
            pairs = [(m, s) for m, s in pairs if (m.group or m.name) == g]
        if len(pairs) == 1:
            return pairs[0]
        pos, tri, nrm, jj, ww, bb = [], [], [], [], [], []
        base = 0
        for m, s in pairs:
            pos.append(m.positions); nrm.append(m.normals); tri.append(m.triangles + base)
            jj.append(s.joints); ww.append(s.weights); bb.append(s.dq_blend())
            base += m.num_vertices
        mesh = Mesh("merged", np.concatenate(pos), np.concatenate(tri), np.concatenate(nrm))
        methods = {s.method for _, s in pairs}
        if len(methods) == 1 and methods != {"blended"}:
            return mesh, Skin("merged", np.concatenate(jj), np.concatenate(ww), methods.pop())
        return mesh, Skin("merged", np.concatenate(jj), np.concatenate(ww), "blended", np.concatenate(bb))
