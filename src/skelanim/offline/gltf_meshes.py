"""Mesh primitives of a glTF file as the importer reads them: triangle lists from strips and fans,
the base colour texture's UV set and transform (KHR_texture_transform), the display material
(base colour factor, COLOR_0, texture image)."""
from __future__ import annotations

import warnings

import numpy as np


def _triangles(d, mode, idx, where):
    if mode == 4:
        if len(idx) % 3:
            raise d.fail(f"{where}: {len(idx)} indices is not a multiple of 3")
        return idx.reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:    # strip: (i, i+1, i+2), every second one flipped to keep the winding
        even = k % 2 == 0
        t = np.stack([idx[k], np.where(even, idx[k + 1], idx[k + 2]), np.where(even, idx[k + 2], idx[k + 1])], 1)
    else:            # fan: (0, i+1, i+2)
        t = np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], 1)
    return t


def _base_color_uv(d, prim):
    """(UV set, 2x3 transform or None) the base colour texture of ``prim`` is sampled with.

    The set is the textureInfo's ``texCoord`` (default 0), overridden by its KHR_texture_transform
    ``texCoord``; the transform is that extension's ``offset * rotation * scale`` (spec README: UV
    (0, 0) is the image's top-left corner and a positive rotation turns the UVs counter-clockwise,
    i.e. u' = cos*u + sin*v, v' = -sin*u + cos*v before the offset).
    """
    mi = prim.get("material")
    mats = d.json.get("materials") or []
    if not isinstance(mi, int) or not 0 <= mi < len(mats) or not isinstance(mats[mi], dict):
        return 0, None
    info = (mats[mi].get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
    uv_set = info.get("texCoord", 0)
    tt = (info.get("extensions") or {}).get("KHR_texture_transform")
    if not isinstance(tt, dict):
        return (uv_set if isinstance(uv_set, int) else 0), None
    uv_set = tt.get("texCoord", uv_set)
    try:
        ox, oy = (float(x) for x in tt.get("offset", (0.0, 0.0)))
        sx, sy = (float(x) for x in tt.get("scale", (1.0, 1.0)))
        r = float(tt.get("rotation", 0.0))
    except (TypeError, ValueError):
        raise d.fail(f"material {mi}: KHR_texture_transform offset / scale / rotation are not numbers") from None
    c, sn = np.cos(r), np.sin(r)
    m = np.array([[c * sx, sn * sy, ox], [-sn * sx, c * sy, oy]])
    return (uv_set if isinstance(uv_set, int) else 0), m


def _material(d, prim, colors, V):
    """Display material of a primitive (glTF 2.0 §3.9): pbrMetallicRoughness.baseColorFactor (linear,
    kept as display sRGB values), baseColorTexture (an image in a buffer view, a data URI or a file
    next to the glTF) and COLOR_0 vertex colours (linear -> sRGB). Unreadable images are skipped."""
    out = {}
    if colors is not None:
        c = np.asarray(colors, np.float64)
        if c.ndim == 2 and c.shape[1] in (3, 4) and len(c) == V and np.isfinite(c).all():
            c = c.copy()
            c[:, :3] = np.clip(c[:, :3], 0, 1) ** (1 / 2.2)
            out["vertex_colors"] = c.astype(np.float32)
    mi = prim.get("material")
    mats = d.json.get("materials") or []
    if not isinstance(mi, int) or not isinstance(mats, list) or not 0 <= mi < len(mats) or not isinstance(mats[mi], dict):
        return out
    pbr = mats[mi].get("pbrMetallicRoughness") or {}
    f = pbr.get("baseColorFactor")
    if isinstance(f, list) and len(f) == 4:
        try:
            f = np.clip(np.asarray(f, np.float64), 0, 1)
            if np.isfinite(f).all():
                out["color"] = np.append(f[:3] ** (1 / 2.2), f[3]).astype(np.float32)
        except (TypeError, ValueError):
            pass
    ti = pbr.get("baseColorTexture")
    if isinstance(ti, dict) and ti.get("index") is not None and ti.get("texCoord", 0) == 0:
        img = _image(d, ti["index"])
        if img is not None:
            out["texture"] = img
    return out


def _image(d, tex_index):
    import base64
    from urllib.parse import unquote
    try:
        im = d.get("images", d.get("textures", tex_index, "texture").get("source"), "image")
        if im.get("bufferView") is not None:
            data, off, n, _ = d.view_bytes(im["bufferView"])
            data = data[off:off + n]
        elif str(im.get("uri", "")).startswith("data:"):
            data = base64.b64decode(im["uri"].split(",", 1)[1])
        elif im.get("uri"):
            data = (d.path.parent / unquote(im["uri"])).read_bytes()
        else:
            return None
        from .textures import decode_image
        return decode_image(data)
    except Exception as e:          # a missing or broken image only costs the texture
        warnings.warn(f"{d.path}: texture {tex_index} not loaded ({type(e).__name__}: {e})")
        return None
