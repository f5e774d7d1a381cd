"""Length units and up axes of an asset, and normalizing a whole asset to chosen ones.

Every importer records what it knows in ``asset.meta``: ``unit_cm`` (centimetres per file unit) and
``up`` (``"Y"`` or ``"Z"``; FBX also ``axes`` [right, up, front] from the scene settings). glTF is
metres, +Y up (``unit_cm`` 100); FBX takes both from its scene settings; BVH has no unit field:
skelanim assumes centimetres, +Y up (the CMU / Motionbuilder convention) and marks it
``unit_assumed`` unless told (``--unit-cm``). :func:`asset_units` reads them back.

:func:`transform_asset` applies a uniform scale ``s`` and an axis change ``Q`` (a signed axis
permutation, a proper rotation) to everything, as the change of basis ``C = s·Q``: every world
matrix becomes ``C · W · C⁻¹`` (so a joint or vertex at ``p`` lands exactly at ``C · p``, and joint
frames keep their meaning in the new axes). Per joint that is: translations ``s·Q·t``, rotations
``Q·R·Qᵀ``, scales permuted by ``Q``, inverse binds ``C · IB · C⁻¹``; mesh positions and morph
deltas ``C · p``, normals ``Q · n``. Root motion is carried by the root's translations and rotations,
so it follows.
"""
from __future__ import annotations

import warnings

import numpy as np

from .errors import UsageError

__all__ = ["asset_units", "describe_units", "transform_asset", "normalize_asset", "up_change", "UNITS"]

UNITS = {"m": 100.0, "cm": 1.0, "mm": 0.1}       # centimetres per unit
# centimetres per file unit a caller may state: a micrometre to 10,000 km (outside, float32 lengths
# collapse to 0 or overflow: --unit-cm 1e-300 wrote a skeleton of zeros, 1e300 failed as "NaN or inf")
MIN_UNIT_CM, MAX_UNIT_CM = 1e-4, 1e9


def check_unit_cm(v, what="unit_cm", path=None) -> float:
    """``v`` (centimetres per file unit) as a float within MIN_UNIT_CM..MAX_UNIT_CM, or a UsageError naming ``what``."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise UsageError(f"{what} must be a number of centimetres per file unit, got {v!r}", path) from None
    if isinstance(v, bool) or not MIN_UNIT_CM <= f <= MAX_UNIT_CM:
        raise UsageError(f"{what} must be from {MIN_UNIT_CM:g} to {MAX_UNIT_CM:g} centimetres per file unit "
                         f"(a micrometre to 10,000 km), got {v!r}", path)
    return f

# rotation taking a Z-up frame to Y-up: (x, y, z) -> (x, z, -y)
_Z_TO_Y = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)


def asset_units(asset) -> dict:
    """What is known of an asset's units: ``{"unit_cm": float | None, "up": "Y" | "Z" | None,
    "assumed": bool}`` (``unit_cm`` None: not known), and ``"original"`` (the file's ``unit_cm`` and
    ``up``) for a normalized asset (a package written by ``convert``)."""
    m = asset.meta or {}
    unit = m.get("unit_cm")
    up = m.get("up")
    if up is None and m.get("axes"):
        ax = str(m["axes"][1]).upper()
        up = "Z" if ax.endswith("Z") else "Y" if ax.endswith("Y") else None
        if ax.startswith("NEGATIVE"):
            up = None
    if up is None and m.get("format") == "bvh":
        up = "Y"
    assumed = bool(m.get("unit_assumed", m.get("format") == "bvh" and "original_units" not in m))
    out = {"unit_cm": None if unit is None else float(unit), "up": up, "assumed": assumed}
    orig = m.get("original_units")
    if isinstance(orig, dict) and (orig.get("unit_cm") is not None or orig.get("up")):
        out["original"] = {"unit_cm": None if orig.get("unit_cm") is None else float(orig["unit_cm"]),
                           "up": orig.get("up")}
    return out


def describe_units(info: dict) -> str:
    """One line for ``info``: "1 cm per unit (assumed), +Y up"."""
    u = info.get("unit_cm")
    if u is None:
        unit = "unit unknown"
    else:
        name = {100.0: "m", 1.0: "cm", 0.1: "mm", 2.54: "inch"}.get(float(u))
        unit = f"1 unit = {name}" if name else f"1 unit = {u:g} cm"
    if info.get("assumed"):
        unit += " (assumed: BVH has no unit field; --unit-cm to say)"
    up = info.get("up")
    text = f"{unit}, {'+' + up + ' up' if up else 'up axis unknown'}"
    o = info.get("original")
    if o and (o.get("unit_cm") != info.get("unit_cm") or o.get("up") != up):
        text += f" (converted from {describe_units({'unit_cm': o.get('unit_cm'), 'up': o.get('up')})})"
    return text


def up_change(src: str, dst: str) -> np.ndarray:
    """(3, 3) rotation taking ``src``-up coordinates to ``dst``-up ("Y" or "Z")."""
    src, dst = src.upper(), dst.upper()
    if src == dst:
        return np.eye(3)
    if (src, dst) == ("Z", "Y"):
        return _Z_TO_Y.copy()
    if (src, dst) == ("Y", "Z"):
        return _Z_TO_Y.T.copy()
    raise UsageError(f"unknown up axis change {src} -> {dst} (expected Y or Z)")


def _qmul(a, b):
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], -1)


def _quat_of(Q):
    from .math import mat3_to_quat
    return np.asarray(mat3_to_quat(np.asarray(Q, np.float64)), np.float64)


def transform_asset(asset, scale: float = 1.0, rotation=None):
    """A copy of ``asset`` with every length times ``scale`` and axes changed by ``rotation``
    ((3, 3) signed axis permutation with determinant +1, or None), as the change of basis
    ``C = scale · rotation`` (see the module docstring). Clips are made dense (``to_dense``).
    World positions transform exactly: ``p' = C · p``."""
    from .asset import Asset, Mesh, Skin
    from .clip import Clip
    from .skeleton import Skeleton
    s = float(scale)
    if not (np.isfinite(s) and s > 0):
        raise UsageError(f"scale {scale!r} is not a positive number")
    Q = np.eye(3) if rotation is None else np.asarray(rotation, np.float64)
    if Q.shape != (3, 3) or not np.allclose(np.abs(Q).sum(0), 1) or not np.allclose(np.abs(Q).sum(1), 1) \
            or not np.isclose(np.linalg.det(Q), 1) or not np.allclose(np.abs(Q), np.round(np.abs(Q))):
        raise UsageError("axis change must be a signed axis permutation with determinant +1")
    if s == 1.0 and np.array_equal(Q, np.eye(3)):
        return asset
    q = _quat_of(Q)
    qc = q * np.array([-1, -1, -1, 1])
    P = np.abs(Q)                                      # scales are permuted, signs do not apply

    def rot(r):
        return _qmul(_qmul(np.broadcast_to(q, r.shape), np.asarray(r, np.float64)), np.broadcast_to(qc, r.shape))

    def tr(t):
        return s * np.asarray(t, np.float64) @ Q.T

    def sc(x):
        return np.asarray(x, np.float64) @ P.T

    sk = asset.skeleton
    C = np.eye(4); C[:3, :3] = s * Q
    Ci = np.eye(4); Ci[:3, :3] = Q.T / s
    ib = C @ sk.inverse_bind.astype(np.float64) @ Ci
    ib[..., 3, :] = (0, 0, 0, 1)
    sk2 = Skeleton(sk.names, sk.parents, tr(sk.rest_translations), rot(sk.rest_rotations), sc(sk.rest_scales),
                   ib, inherit_mode=sk.inherit_mode)
    clips = []
    for c in asset.clips:
        d = c.to_dense()
        clips.append(Clip(d.name, d.fps, tr(d.translations), rot(d.rotations), sc(d.scales), d.times, d.morph_weights))
    meshes = []
    for m in asset.meshes:
        meshes.append(Mesh(m.name, tr(m.positions), m.triangles, np.asarray(m.normals, np.float64) @ Q.T, m.uvs,
                           m.group, None if m.morph_targets is None else tr(m.morph_targets),
                           None if m.morph_normals is None else np.asarray(m.morph_normals, np.float64) @ Q.T,
                           m.morph_names, None if m.morph_targets is None else m.morph_defaults,
                           color=m.color, vertex_colors=m.vertex_colors, texture=m.texture))
    meta = dict(asset.meta)
    for k in ("length_scale",):
        if isinstance(meta.get(k), (int, float)):
            meta[k] = float(meta[k]) * s
    if isinstance(meta.get("end_sites"), dict):         # BVH End Sites: offsets in their joint's frame
        meta["end_sites"] = {n: (s * np.asarray(o, np.float64) @ Q.T).tolist() for n, o in meta["end_sites"].items()}
    return Asset(sk2, clips, meshes, list(asset.skins), asset.source, meta, user_chunks=list(asset.user_chunks),
                 tracks=dict(getattr(asset, "tracks", None) or {}))


def normalize_asset(asset, units: str = "m", up: str = "y", unit_cm: float | None = None):
    """Rescale and re-axis ``asset`` to ``units`` ("m", "cm", "mm" or "file": keep the file's) and
    ``up`` ("y", "z" or "file"). ``unit_cm`` overrides the asset's own unit (centimetres per file
    unit). The result's meta has the new ``unit_cm`` / ``up`` and ``original_units`` (what the file
    had). An asset whose unit is unknown is kept in file units with a warning."""
    if unit_cm is not None:
        unit_cm = check_unit_cm(unit_cm, "unit_cm", getattr(asset, "where", None))
    info = asset_units(asset)
    if info["assumed"] and unit_cm is None and units != "file":
        warnings.warn(f"{asset.source}: BVH has no unit; assuming {info['unit_cm']:g} cm per unit "
                      "(pass --unit-cm to say otherwise)", stacklevel=2)
    src_cm = float(unit_cm) if unit_cm is not None else info["unit_cm"]
    src_up = info["up"]
    units = str(units).lower(); up = str(up).upper()
    if units != "file" and units not in UNITS:
        raise UsageError(f"unknown unit {units!r} (expected m, cm, mm or file)")
    if up not in ("Y", "Z", "FILE"):
        raise UsageError(f"unknown up axis {up!r} (expected y, z or file)")
    scale = 1.0
    dst_cm = src_cm
    if units != "file":
        if src_cm is None:
            warnings.warn(f"{asset.source}: the length unit is unknown; kept in file units", stacklevel=2)
        else:
            scale = src_cm / UNITS[units]
            dst_cm = UNITS[units]
    rotation = None
    dst_up = src_up
    if up != "FILE":
        if src_up is None:
            warnings.warn(f"{asset.source}: the up axis is unknown; axes kept", stacklevel=2)
        elif src_up != up:
            rotation = up_change(src_up, up)
            dst_up = up
    out = transform_asset(asset, scale, rotation)
    if out is asset:
        from .asset import Asset
        out = Asset(asset.skeleton, list(asset.clips), list(asset.meshes), list(asset.skins), asset.source,
                    dict(asset.meta), user_chunks=list(asset.user_chunks),
                    tracks=dict(getattr(asset, "tracks", None) or {}))
    meta = out.meta
    meta.setdefault("original_units", {"unit_cm": info["unit_cm"] if unit_cm is None else float(unit_cm),
                                       "up": src_up, **({"axes": asset.meta["axes"]} if "axes" in asset.meta else {})})
    if dst_cm is not None:
        meta["unit_cm"] = float(dst_cm)
    if unit_cm is not None:
        meta.pop("unit_assumed", None)
    if dst_up is not None:
        meta["up"] = dst_up
        if "axes" in meta and rotation is not None:
            meta["axes"] = ["POSITIVE_X", f"POSITIVE_{dst_up}", "POSITIVE_Z" if dst_up == "Y" else "NEGATIVE_Y"]
    return out
