"""Codecs between asset types and chunks, and whole-asset save / load of .spu packages."""
from __future__ import annotations

import json
from contextlib import contextmanager

import numpy as np

from ..asset import Asset, Mesh, Skin
from ..clip import Clip
from ..errors import ChunkNotFoundError, FormatError, SkelanimError
from ..skeleton import Skeleton, INHERIT_COMPONENTWISE_SCALE
from . import arrays
from .format import KNOWN_TYPES, Package, write_package

SKELETON_NAME = "skeleton"


def skeleton_to_chunk(sk: Skeleton):
    names = json.dumps(list(sk.names))
    componentwise = bool((sk.inherit_mode == INHERIT_COMPONENTWISE_SCALE).any())
    return "SKEL", SKELETON_NAME, arrays.encode("skeleton", {
        "parents": sk.parents.astype(np.int32), "rest_translations": sk.rest_translations,
        "rest_rotations": sk.rest_rotations, "rest_scales": sk.rest_scales, "inverse_bind": sk.inverse_bind,
        # segment scale compensation alone keeps the older array (readers before inherit_mode load it
        # exactly); any componentwise joint stores the full per-joint mode table instead
        "scale_compensate": sk.scale_compensate if sk.compensates_scale and not componentwise else None,
        "inherit_mode": sk.inherit_mode if componentwise else None,
    }, {"names": json.loads(names)})


def skeleton_from_payload(payload, where=None) -> Skeleton:
    meta, a = arrays.decode(payload, "skeleton", where, kinds={
        "parents": "iu", "rest_translations": "f", "rest_rotations": "f", "rest_scales": "f", "inverse_bind": "f",
        "scale_compensate": "iub", "inherit_mode": "iu"})
    try:
        return Skeleton(tuple(meta["names"]), a["parents"], a["rest_translations"], a["rest_rotations"],
                        a["rest_scales"], a["inverse_bind"], a.get("scale_compensate"), a.get("inherit_mode"))
    except KeyError as e:
        raise FormatError(f"skeleton chunk lacks {e}", where) from None


def clip_to_chunk(c):
    if hasattr(c, "to_chunk"):           # compressed clips know their own chunk
        return c.to_chunk()
    return "CLIP", c.name, arrays.encode("clip", {"translations": c.translations, "rotations": c.rotations,
                                                  "scales": c.scales, "times": c.times,
                                                  "morph_weights": c.morph_weights}, {"fps": c.fps})


def clip_from_payload(name, payload, where=None) -> Clip:
    meta, a = arrays.decode(payload, "clip", where, kinds={
        "translations": "f", "rotations": "f", "scales": "f", "times": "f", "morph_weights": "f"})
    try:
        return Clip(name, meta["fps"], a["translations"], a["rotations"], a["scales"], a.get("times"),
                    a.get("morph_weights"))
    except KeyError as e:
        raise FormatError(f"clip chunk {name!r} lacks {e}", where) from None


def _png(img):
    """A texture kept in a MESH chunk as PNG bytes (uint8 array): lossless and small."""
    if img is None:
        return None
    import io
    from PIL import Image
    b = io.BytesIO()
    Image.fromarray(np.asarray(img, np.uint8), "RGBA").save(b, format="PNG")
    return np.frombuffer(b.getvalue(), np.uint8)


def _unpng(data, name, where):
    if data is None:
        return None
    import io
    from PIL import Image
    try:
        return np.asarray(Image.open(io.BytesIO(bytes(data))).convert("RGBA"))
    except Exception:
        raise FormatError(f"mesh chunk {name!r}: its texture is not a valid PNG", where) from None


def mesh_to_chunk(m: Mesh):
    return "MESH", m.name, arrays.encode("mesh", {
        "positions": m.positions, "normals": m.normals, "uvs": m.uvs, "triangles": m.triangles,
        "morph_targets": m.morph_targets, "morph_normals": m.morph_normals,
        "morph_defaults": m.morph_defaults if m.num_morphs else None,
        "color": m.color, "vertex_colors": m.vertex_colors, "texture_png": _png(m.texture),
    }, {"group": m.group, **({"morph_names": list(m.morph_names)} if m.num_morphs else {})})


def mesh_from_payload(name, payload, where=None) -> Mesh:
    meta, a = arrays.decode(payload, "mesh", where, kinds={
        "positions": "f", "triangles": "iu", "normals": "f", "uvs": "f", "morph_targets": "f", "morph_normals": "f",
        "morph_defaults": "f", "color": "f", "vertex_colors": "f", "texture_png": "u"})
    try:
        return Mesh(name, a["positions"], a["triangles"], a.get("normals"), a.get("uvs"), group=meta.get("group", ""),
                    morph_targets=a.get("morph_targets"), morph_normals=a.get("morph_normals"),
                    morph_names=tuple(meta.get("morph_names", ())), morph_defaults=a.get("morph_defaults"),
                    color=a.get("color"), vertex_colors=a.get("vertex_colors"),
                    texture=_unpng(a.get("texture_png"), name, where))
    except KeyError as e:
        raise FormatError(f"mesh chunk {name!r} lacks {e}", where) from None


def skin_to_chunk(s: Skin):
    # linear skins keep the original layout; other methods add meta "method" (and "dq_weights")
    return "SKIN", s.mesh, arrays.encode("skin", {"joints": s.joints, "weights": s.weights, "dq_weights": s.dq_weights},
                                         {"method": s.method} if s.method != "linear" else {})


def skin_from_payload(name, payload, where=None) -> Skin:
    meta, a = arrays.decode(payload, "skin", where, kinds={"joints": "iu", "weights": "f", "dq_weights": "f"})
    try:
        return Skin(name, a["joints"], a["weights"], meta.get("method", "linear"), a.get("dq_weights"))
    except KeyError as e:
        raise FormatError(f"skin chunk {name!r} lacks {e}", where) from None


@contextmanager
def _in_chunk(ctype, name, where):
    """Errors about a chunk's payload name the chunk ("payload truncated (no header)" said not
    which of a package's chunks), unless they name it already."""
    try:
        yield
    except SkelanimError as e:
        if repr(str(name)) in e.problem and ctype not in ("SKEL",):
            raise
        raise type(e)(f"{ctype} chunk {str(name)!r}: {e.problem}", e.path or where) from None


def source_name(source: str) -> str:
    """What a package records of its source: the file name only, so that the same source converted
    on two machines (or from two folders) gives the same bytes, and no local path leaks into it."""
    return source.replace("\\", "/").rsplit("/", 1)[-1] if source else ""


def asset_chunks(asset: Asset):
    yield "META", "asset", json.dumps({"source": source_name(asset.source), "meta": asset.meta,
                                       "clips": [c.name for c in asset.clips]}).encode()
    yield skeleton_to_chunk(asset.skeleton)
    for c in asset.clips:
        yield clip_to_chunk(c)
    for m in asset.meshes:
        yield mesh_to_chunk(m)
    for s in asset.skins:
        yield skin_to_chunk(s)
    names = {c.name for c in asset.clips}
    for name, tr in (asset.tracks or {}).items():
        if name in names:
            yield tr.to_chunk()
    yield from asset.user_chunks


def save_package(asset: Asset, path):
    write_package(path, list(asset_chunks(asset)))


def load_package(path, summarize_compressed=False) -> Asset:
    """The asset of the .spu package at ``path`` (``summarize_compressed``: see :func:`asset_from_package`)."""
    pkg = Package.open(path)
    try:
        return asset_from_package(pkg, summarize_compressed)
    except SkelanimError as e:
        raise e.with_path(path)
    except (ValueError, TypeError) as e:
        raise FormatError(f"corrupt package data: {e}", path) from None


def asset_from_package(pkg: Package, summarize_compressed=False) -> Asset:
    """The asset a package holds. ``summarize_compressed``: compressed clips whose header tells
    enough become :class:`~skelanim.package.clip_summary.ClipSummary` stand-ins (nothing decoded,
    no Numba: for ``skelanim info``), the others are loaded in full."""
    where = pkg.path
    if not any(e.type == "META" and e.name == "asset" for e in pkg.entries):
        # a package of hand-packed chunks (``skelanim pack``) is valid but holds no character
        types = sorted({e.type for e in pkg.entries})
        raise ChunkNotFoundError(
            "this package holds no asset (no META chunk named 'asset'; its chunk types: "
            f"{', '.join(types) or 'none'}): 'skelanim ls' lists its chunks, 'skelanim extract' reads one", where)
    try:
        info = json.loads(bytes(pkg.extract("META", "asset")).decode("utf-8"))
        if not isinstance(info, dict):
            raise ValueError
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise FormatError("META chunk is not valid JSON", where) from None
    with _in_chunk("SKEL", SKELETON_NAME, where):
        sk = skeleton_from_payload(pkg.extract("SKEL", SKELETON_NAME), where)
    clips = []
    order = info.get("clips") or []
    kinds = {e.name: e.type for e in pkg.entries if e.type in ("CLIP", "CLPZ")}
    for name in order + [n for n in kinds if n not in order]:
        if name not in kinds:
            continue
        if kinds[name] == "CLIP":
            with _in_chunk("CLIP", name, where):
                clips.append(clip_from_payload(name, pkg.extract("CLIP", name), where))
        else:
            payload = pkg.extract("CLPZ", name)
            summary = None
            if summarize_compressed:
                from .clip_summary import summarize_compressed as summarize
                summary = summarize(name, payload)
            if summary is None:
                from ..compress.clip import CompressedClip
                with _in_chunk("CLPZ", name, where):
                    summary = CompressedClip.from_payload(name, payload, where)
            clips.append(summary)
    for c in clips:
        if c.num_joints != sk.num_joints:
            raise FormatError(f"clip {c.name!r} has {c.num_joints} joints, skeleton has {sk.num_joints}", where)
    meshes, skins = [], []
    for n in pkg.names("MESH"):
        with _in_chunk("MESH", n, where):
            meshes.append(mesh_from_payload(n, pkg.extract("MESH", n), where))
    for n in pkg.names("SKIN"):
        with _in_chunk("SKIN", n, where):
            skins.append(skin_from_payload(n, pkg.extract("SKIN", n), where))
    for s in skins:
        if s.joints.size and int(s.joints.max()) >= sk.num_joints:
            raise FormatError(f"skin {s.mesh!r} references joint {int(s.joints.max())} of {sk.num_joints}", where)
        m = next((m for m in meshes if m.name == s.mesh), None)
        if m is not None and m.num_vertices != len(s.weights):
            raise FormatError(f"skin {s.mesh!r} has {len(s.weights)} vertices, its mesh {m.num_vertices}", where)
    user = [(e.type, e.name, pkg.extract(e.type, e.name)) for e in pkg.entries if e.type not in KNOWN_TYPES]
    from ..tracks import ClipTracks
    tracks = {n: ClipTracks.from_payload(n, pkg.extract("TRAK", n), where) for n in pkg.names("TRAK")}
    return Asset(sk, clips, meshes, skins, source=str(info.get("source", "")), meta=dict(info.get("meta") or {}),
                 user_chunks=user, tracks=tracks, origin=str(where or ""))
