"""FBX worker (child process): what the meshes carry besides skinning: materials and their base
colour textures, UV sets, vertices split at UV seams, per-material parts, fanned triangles."""
from __future__ import annotations

import numpy as np

from ._fbx_scene import keep


# ---------------------------------------------------------------------------------------- import
def _diffuse(mt, textured=False):
    """Display colour of an FBX material (RGBA): diffuse colour x diffuse factor (a diffuse texture
    replaces the colour, so only the factor remains), else ufbx's PBR base colour x base factor
    (Maya standardSurface, Blender principled); None when the file sets none of them."""
    f = keep(mt.fbx)
    dc, df = keep(f.diffuse_color), keep(f.diffuse_factor)
    if dc.has_value or df.has_value:
        v = keep(dc.value_vec4)
        c = [float(v.x), float(v.y), float(v.z)] if dc.has_value and not textured else [1.0, 1.0, 1.0]
        k = float(keep(df.value_vec4).x) if df.has_value else 1.0
    else:
        pb = keep(mt.pbr)
        bc, bf = keep(pb.base_color), keep(pb.base_factor)
        if not bc.has_value:
            return None
        v = keep(bc.value_vec4)
        c = [float(v.x), float(v.y), float(v.z)] if not textured else [1.0, 1.0, 1.0]
        k = float(keep(bf.value_vec4).x) if bf.has_value else 1.0
    return [min(max(x * k, 0.0), 1.0) if np.isfinite(x * k) else 1.0 for x in c] + [1.0]


def material_texture(mt):
    """The file texture on a material's diffuse colour (else its PBR base colour), or None. Layered
    and shader textures give their first file texture."""
    tex = keep(keep(keep(mt.fbx).diffuse_color).texture)
    if tex is None:
        tex = keep(keep(keep(mt.pbr).base_color).texture)
    if tex is not None and int(tex.type) != 0:
        files = keep(list(tex.file_textures))
        tex = keep(files[0]) if files else None
    return tex


def mesh_uvs(m, tex):
    """Per polygon-vertex UVs (N, 2) float64 of the UV set ``tex`` names (else set 0), V flipped to
    point down (FBX stores V up, origin at the image's bottom-left; skelanim and glTF: top-left);
    None when the mesh has none."""
    vu = None
    want = tex.uv_set if tex is not None else ""
    for us in keep(list(m.uv_sets)):
        keep(us)
        if want and us.name == want:
            vu = keep(us.vertex_uv)
    if vu is None:
        vu = keep(m.vertex_uv)
    if not vu.exists:
        return None
    vals = np.array([[c.x, c.y] for c in keep(list(vu.values))], np.float64).reshape(-1, 2)
    ind = np.array(keep(list(vu.indices)), np.int64)
    if not len(vals) or ind.max(initial=0) >= len(vals) or ind.min(initial=0) < 0:
        return None
    uv = np.where(np.isfinite(vals[ind]), vals[ind], 0.0)     # a NaN / inf UV samples the corner
    uv[:, 1] = 1.0 - uv[:, 1]
    return uv


def split_vertices(vidx, uv, V):
    """Vertices for per-corner UVs: one per distinct (control point, UV) pair.

    ``vidx`` (N,) the control point of each polygon corner, ``uv`` (N, 2) its UV. The first pair
    met for a control point keeps the control point's index, so vertices 0 .. V-1 are the control
    points in their own order; every further pair (a UV seam) is a new vertex V, V+1, ... in the
    order its first corner comes. Returns (src (V',) the control point each vertex copies,
    corner (N,) the vertex of each corner, uvs (V', 2); control points no corner uses get UV 0)."""
    if not len(vidx):
        return np.arange(V), vidx.copy(), np.zeros((V, 2))
    key = np.column_stack([vidx, np.ascontiguousarray(uv).view(np.int64).reshape(-1, 2)])
    pairs, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(first, kind="stable")          # pairs in the order their first corner comes
    cp = pairs[order, 0]
    _, lead = np.unique(cp, return_index=True)        # the first pair of each control point
    primary = np.zeros(len(order), bool)
    primary[lead] = True
    vid = np.empty(len(order), np.int64)
    vid[primary] = cp[primary]
    vid[~primary] = V + np.arange(int((~primary).sum()))
    pair_vertex = np.empty(len(pairs), np.int64)
    pair_vertex[order] = vid
    corner = pair_vertex[inv]
    src = np.concatenate([np.arange(V), cp[~primary]])
    uvs = np.zeros((len(src), 2))
    uvs[corner] = uv
    return src, corner, uvs


def mesh_material(m, mats, texs, V, vidx, corner, src, arrays, k):
    """Display colours of a mesh (or of one material's part of it: ``mats``, ``texs`` its materials
    and their textures): one material's diffuse colour (returned), several materials' colours per
    vertex (from the faces using it), and colour set 0 as vertex colours (corners averaged per
    control point). ``corner`` (N,) is the vertex of each polygon corner, ``src`` (V',) the control
    point of each vertex (the identity unless UV seams split vertices). Vertex colours go to
    ``arrays[f"mesh{k}_vcol"]`` (V', 4). Returns (colour or None, the texture element or None,
    the colour to use when that texture is shown)."""
    tex = next((t for t in texs if t is not None), None)
    cols = [_diffuse(mt) for mt in mats]
    vcol = None
    sets = keep(list(m.color_sets))
    if sets:
        vc = keep(sets[0].vertex_color)
        vals = np.array([[c.x, c.y, c.z, c.w] for c in keep(list(vc.values))], np.float64).reshape(-1, 4)
        ind = np.array(keep(list(vc.indices)), np.int64)
        if len(ind) == len(vidx) and len(vals) and ind.max(initial=0) < len(vals):
            acc = np.zeros((V, 4))
            np.add.at(acc, vidx, vals[ind])
            n = np.bincount(vidx, minlength=V)[:, None]
            vcol = np.where(n > 0, acc / np.maximum(n, 1), 1.0)[src]
    if len(mats) > 1 and all(c is not None for c in cols):
        fm = np.array(keep(list(m.face_material)), np.int64) if m.face_material is not None else np.zeros(0, np.int64)
        faces = keep(m.faces)
        if len(fm) == len(faces):
            per = np.ones((len(src), 4))
            table = np.array(cols, np.float64)
            for fi, face in enumerate(faces):          # offline import, not a hot path
                b, n = face.index_begin, face.num_indices
                if 0 <= fm[fi] < len(table):
                    per[corner[b:b + n]] = table[fm[fi]]
            vcol = per if vcol is None else vcol * per
            cols = [None]
    if vcol is not None:
        arrays[f"mesh{k}_vcol"] = np.clip(np.where(np.isfinite(vcol), vcol, 1.0), 0, 1)
    one = len(cols) == 1
    return (cols[0] if one else None), tex, (_diffuse(mats[0], True) if one and tex is not None else None)


def fan_corners(m, faces_too=False):
    """(T, 3) polygon-corner indices of the mesh's triangles: each face fanned from its first corner
    (and, with ``faces_too``, the (T,) face of each triangle)."""
    out, face_of = [], []
    for fi, face in enumerate(keep(m.faces)):
        b, n = face.index_begin, face.num_indices
        for k in range(1, n - 1):
            out.append((b, b + k, b + k + 1))
            face_of.append(fi)
    tri = np.array(out, np.int64).reshape(-1, 3)
    return (tri, np.array(face_of, np.int64)) if faces_too else tri


def mesh_parts(m, mats, texs, tri_face):
    """How a mesh is cut for display: [(None, every material)] (one Mesh; several untextured
    materials become per-vertex colours), or, when its materials show different textures, one
    part per material its faces use: [(triangle mask, [material]), ...] in material order."""
    if len(mats) < 2 or all(t is None for t in texs):
        return [(None, list(range(len(mats))))]
    fm = np.array(keep(list(m.face_material)), np.int64) if m.face_material is not None else np.zeros(0, np.int64)
    if len(fm) != int(m.num_faces):
        return [(None, list(range(len(mats))))]
    fm = np.clip(fm, 0, len(mats) - 1)[tri_face]
    used = np.unique(fm)
    if len({None if texs[u] is None else texs[u].element_id for u in used}) < 2:
        return [(None, list(range(len(mats))))]
    return [(fm == u, [int(u)]) for u in used]


def compact(src, corner, uvs, ptri):
    """Keep only the vertices the corner triangles ``ptri`` use (in the order their first corner
    comes): (src, corner, uvs) renumbered."""
    flat = corner[ptri].ravel()
    _, first = np.unique(flat, return_index=True)
    used = flat[np.sort(first)]
    remap = np.full(len(src), -1, np.int64)
    remap[used] = np.arange(len(used))
    return src[used], remap[corner], None if uvs is None else uvs[used]


def texture_entry(tex, table, arrays):
    """Index of ``tex`` in the import's texture table (added once): its file names and, when the
    FBX embeds the image, its bytes in ``arrays[f"tex{i}"]``."""
    if tex.element_id in table["ids"]:
        return table["ids"][tex.element_id]
    i = len(table["list"])
    table["ids"][tex.element_id] = i
    content = bytes(tex.content or b"")
    if not content:
        video = keep(tex.video)
        if video is not None:
            content = bytes(video.content or b"")
    if content:
        arrays[f"tex{i}"] = np.frombuffer(content, np.uint8)
    table["list"].append({"name": tex.name, "relative": tex.relative_filename, "filename": tex.filename,
                          "absolute": tex.absolute_filename, "embedded": bool(content)})
    return i
