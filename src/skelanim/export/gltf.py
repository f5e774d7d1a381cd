"""glTF 2.0 binary (.glb) writer for any :class:`~skelanim.asset.Asset`.

Layout: one node per joint (local rest TRS, parent-first hierarchy), one skin listing every joint
in skeleton order with the skeleton's inverse bind matrices, and one node per mesh at the scene
root (identity transform; a skinned mesh node's transform is ignored by glTF skinning anyway) with
POSITION, NORMAL, TEXCOORD_0, COLOR_0 (vertex colours), JOINTS_0 / WEIGHTS_0 and morph targets
(POSITION / NORMAL deltas, default ``weights``, ``extras.targetNames``), and its material where the
asset has one: ``baseColorFactor`` (Mesh.color, written as linear values) and ``baseColorTexture``
(Mesh.texture, an embedded PNG sampled at TEXCOORD_0). The file is in the asset's own units: convert first
(:func:`skelanim.units.normalize_asset`) for metres, +Y up as glTF expects.

Every clip becomes one animation (compressed clips through ``to_dense``), keyed at the clip's own
key times (``Clip.times`` or uniform at ``fps``). Per joint and path, a channel that never differs
from the rest value is left out (glTF then holds the node's rest value, as skelanim does). Steps
(two keys at one time, :class:`~skelanim.clip.Clip`) cannot be written as such — sampler input must
strictly increase — so a channel that is piecewise constant is written as a STEP sampler (exact),
and any other channel that jumps is written LINEAR with the key before the jump moved one float32
step earlier (right-continuous at the key time, as skelanim samples). Morph weights are a
``weights`` channel on each mesh's node. A clip's events and user curves (``asset.tracks``) go in
its animation's ``extras`` (the convention of :mod:`skelanim.offline.gltf_tracks`).

Segment scale compensation (FBX/Maya, ``INHERIT_IGNORE_PARENT_SCALE``) with no inherited scale
source (``Skeleton.inherit_source`` -1) under a normal or such a parent is
written exactly with a helper node ``<joint>.ssc`` between parent and joint, carrying the joint's
translation and the inverse of the parent's scale (animated where the parent's scale is); the
joint's node keeps its rotation and scale. Componentwise scale inheritance (MotionBuilder) cannot be
expressed in glTF: such joints are written as normal joints with a warning.
"""
from __future__ import annotations

import hashlib
import json
import struct
import warnings

import numpy as np

from ..errors import DataError

__all__ = ["write_glb", "glb_bytes", "gltf_document"]

_FLOAT, _USHORT, _UBYTE, _UINT = 5126, 5123, 5121, 5125
_ARRAY, _ELEMENTS = 34962, 34963
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class _Builder:
    def __init__(self):
        self.blob = bytearray()
        self.views, self.accessors = [], []

    def add(self, data, ctype, width, target=None, minmax=False):
        a = np.ascontiguousarray(data)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": int(a.nbytes)}
        if target is not None:
            view["target"] = target
        self.blob += a.tobytes()
        self.views.append(view)
        acc = {"bufferView": len(self.views) - 1, "componentType": ctype,
               "count": int(a.size // width), "type": _TYPE[width]}
        if minmax:
            flat = a.reshape(-1, width)
            acc["min"] = [float(x) if ctype == _FLOAT else int(x) for x in flat.min(0)]
            acc["max"] = [float(x) if ctype == _FLOAT else int(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _unit(v, fallback):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1), fallback)
    return out.astype(np.float32)


def _f32_times(times):
    """float64 key times -> strictly usable float32 (rounded)."""
    return np.asarray(times, np.float64).astype(np.float32)


def _run_ends(times32):
    """(F,) bool: the keys kept where three or more fall on one float32 time (a key's own value at
    its instant between a jump into it and one right after it, as FBX constant keys give): the
    first and the last of each run, a step; glTF's float32 times cannot hold the instant."""
    same = times32[1:] == times32[:-1]
    keep = np.ones(len(times32), bool)
    keep[1:-1] = ~(same[:-1] & same[1:])
    return keep


def _channel_keys(times32, values, step_pairs):
    """Sampler (input, output, interpolation) for one channel: ``values`` (F, k) at ``times32`` (F,)
    float32 with ``step_pairs`` the key indices i where times32[i] == times32[i + 1]."""
    keep = _run_ends(times32)
    if not keep.all():
        times32, values = times32[keep], values[keep]
        step_pairs = np.nonzero(times32[1:] == times32[:-1])[0]
    F = len(times32)
    if not len(step_pairs):
        return times32, values, "LINEAR"
    jumps = [i for i in step_pairs if not np.array_equal(values[i], values[i + 1])]
    keep = np.ones(F, bool)
    if not jumps:                                         # duplicates hold the same value: drop them
        keep[np.asarray(step_pairs)] = False
        return times32[keep], values[keep], "LINEAR"
    distinct = np.ones(F, bool)
    distinct[np.asarray(step_pairs)] = False              # i and i+1 share a time: keep the later key
    idx = np.nonzero(distinct)[0]
    if _constant_between(values, step_pairs):            # piecewise constant: exact as STEP
        return times32[idx], values[idx], "STEP"
    t = times32.copy()
    for i in step_pairs:                                  # move the pre-jump key one float32 step back
        t[i] = np.nextafter(t[i + 1], np.float32(-np.inf))
    if (np.diff(t) <= 0).any():                           # keys closer than a float32 step: keep the later
        good = np.concatenate([np.diff(t) > 0, [True]])
        t, values = t[good], values[good]
    return t, values, "LINEAR"


def _constant_between(values, step_pairs):
    """True when consecutive keys at distinct times hold equal values (the curve only jumps)."""
    F = len(values)
    sp = set(int(i) for i in step_pairs)
    for i in range(F - 1):
        if i in sp:
            continue
        if not np.array_equal(values[i], values[i + 1]):
            return False
    return True


_SUB = 8      # extra keys per key interval of an inverse-scale helper channel


def _emit_inverse_scale(b, samplers, channels, node, times32, sp):
    """The helper's LINEAR scale channel 1 / s_p(t): s_p is lerped between keys, its inverse is not
    linear, so each interval where s_p changes gets _SUB - 1 interior keys (error ~ 1/_SUB² of the
    curvature); steps (two keys at one time) stay steps (the earlier key one float32 step back)."""
    keep = _run_ends(times32)
    times32, sp = times32[keep], sp[keep]
    t64 = times32.astype(np.float64)
    ts, vs = [], []
    F = len(t64)
    for i in range(F):
        if i + 1 < F and t64[i + 1] == t64[i]:            # pre-step key: one float32 step earlier
            ts.append(float(np.nextafter(times32[i], np.float32(-np.inf)))); vs.append(sp[i])
            continue
        ts.append(t64[i]); vs.append(sp[i])
        if i + 1 < F and t64[i + 1] > t64[i] and not np.array_equal(sp[i], sp[i + 1]):
            for k in range(1, _SUB):
                u = k / _SUB
                ts.append(t64[i] + u * (t64[i + 1] - t64[i])); vs.append((1 - u) * sp[i] + u * sp[i + 1])
    t = np.asarray(ts, np.float32)
    v = 1.0 / np.asarray(vs, np.float64)
    keep = np.concatenate([np.diff(t) > 0, [True]])
    t, v = t[keep], v[keep]
    samplers.append({"input": b.add(t, _FLOAT, 1, minmax=True), "interpolation": "LINEAR",
                     "output": b.add(v.astype(np.float32).reshape(-1), _FLOAT, 3)})
    channels.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": "scale"}})


def _linear(display):
    """Display (sRGB-like) colours (..., 4) as glTF's linear values: RGB ** 2.2 (the inverse of the
    importer's ** (1 / 2.2)), alpha unchanged."""
    c = np.clip(np.asarray(display, np.float64), 0, 1)
    out = c.copy()
    out[..., :3] = c[..., :3] ** 2.2
    return out.astype(np.float32)


def _png_bytes(img):
    import io
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img, np.uint8), "RGBA").save(buf, format="PNG")
    return buf.getvalue()


class _Materials:
    """One glTF material per distinct (colour, texture) of the meshes (glTF 2.0 §3.9.2):
    ``baseColorFactor`` = Mesh.color in linear values, ``baseColorTexture`` = Mesh.texture as an
    embedded PNG (TEXCOORD_0 = Mesh.uvs), metallic 0 and roughness 1 (skelanim's materials are
    diffuse colours). A mesh with neither gets no material."""

    def __init__(self, b):
        self.b, self.materials, self.images, self.keys, self.tex_keys = b, [], [], {}, {}

    def _texture(self, img):
        key = (img.shape, hashlib.sha256(img.tobytes()).digest())
        if key not in self.tex_keys:
            view = len(self.b.views)
            data = _png_bytes(img)
            while len(self.b.blob) % 4:
                self.b.blob.append(0)
            self.b.views.append({"buffer": 0, "byteOffset": len(self.b.blob), "byteLength": len(data)})
            self.b.blob += data
            self.images.append({"bufferView": view, "mimeType": "image/png"})
            self.tex_keys[key] = len(self.images) - 1
        return self.tex_keys[key]

    def add(self, m, has_uv):
        tex = m.texture if (m.texture is not None and has_uv) else None
        if m.color is None and tex is None:
            return None
        pbr = {"metallicFactor": 0.0, "roughnessFactor": 1.0}
        if m.color is not None:
            pbr["baseColorFactor"] = [float(x) for x in _linear(m.color)]
        t = self._texture(tex) if tex is not None else None
        if t is not None:
            pbr["baseColorTexture"] = {"index": t}
        key = (tuple(pbr.get("baseColorFactor", ())), t)
        if key not in self.keys:
            self.materials.append({"name": m.name, "pbrMetallicRoughness": pbr})
            self.keys[key] = len(self.materials) - 1
        return self.keys[key]

    def write(self, doc):
        if self.materials:
            doc["materials"] = self.materials
        if self.images:
            doc["images"] = self.images
            doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]
            doc["textures"] = [{"sampler": 0, "source": i} for i in range(len(self.images))]


def gltf_document(asset, *, generator="skelanim"):
    """(json dict, binary blob) of ``asset`` as glTF 2.0 (see the module docstring)."""
    from .. import __version__
    sk = asset.skeleton
    J = sk.num_joints
    mode = sk.inherit_mode
    # segment scale compensation under a normal parent p is exact with a helper node h between p
    # and j: h = T(t_j) · S(1 / s_p), j = R_j · S_j  (world_p · T(t) · S_p⁻¹ = U_p · T(s_p ⊙ t))
    src = sk.inherit_source
    exact_scale = lambda k: mode[k] == 0 or (mode[k] == 1 and src[k] < 0)   # world_k = U_k · diag(S_k)
    ssc = [j for j in range(J) if mode[j] == 1 and src[j] < 0 and exact_scale(sk.parents[j])
           and (sk.rest_scales[sk.parents[j]] != 0).all()
           and all((c.to_dense().scales[:, sk.parents[j]] != 0).all() for c in asset.clips)]
    other = [j for j in np.nonzero(mode)[0] if j not in ssc]
    if other:
        bad = [sk.names[j] for j in other][:5]
        warnings.warn(f"{asset.source}: glTF has no componentwise scale inheritance; "
                      f"joints {', '.join(bad)} are written as normal joints", stacklevel=3)
    helper = {j: J + k for k, j in enumerate(ssc)}         # joint -> its helper node
    b = _Builder()
    nodes = []
    children = [[] for _ in range(J)]
    for j, p in enumerate(sk.parents.tolist()):
        if p >= 0:
            children[p].append(j)
    rest_r = _unit(sk.rest_rotations, np.array([0, 0, 0, 1.0]))
    for j in range(J):
        n = {"name": sk.names[j]}
        t, r, s = sk.rest_translations[j], rest_r[j], sk.rest_scales[j]
        if np.any(t != 0):
            n["translation"] = [float(x) for x in t]
        if not np.array_equal(r, [0, 0, 0, 1]):
            n["rotation"] = [float(x) for x in r]
        if np.any(s != 1):
            n["scale"] = [float(x) for x in s]
        if j in helper:
            n.pop("translation", None)
        kids = [helper.get(k, k) for k in children[j]]
        if kids:
            n["children"] = kids
        nodes.append(n)
    for j in ssc:
        ps = sk.rest_scales[sk.parents[j]].astype(np.float64)
        h = {"name": f"{sk.names[j]}.ssc", "children": [j]}
        if np.any(sk.rest_translations[j] != 0):
            h["translation"] = [float(x) for x in sk.rest_translations[j]]
        if np.any(ps != 1):
            h["scale"] = [float(x) for x in 1.0 / ps]
        nodes.append(h)
    roots = [int(j) for j in np.nonzero(sk.parents < 0)[0]]
    ib = np.array(sk.inverse_bind, np.float32)
    ib[:, 3, :] = (0, 0, 0, 1)
    skin = {"joints": list(range(J)),
            "inverseBindMatrices": b.add(np.transpose(ib, (0, 2, 1)).astype(np.float32), _FLOAT, 16)}
    if len(roots) == 1:
        skin["skeleton"] = roots[0]
    skins = {s.mesh: s for s in asset.skins}
    meshes, mesh_nodes = [], []
    materials = _Materials(b)
    joint_type = _UBYTE if J <= 256 else _USHORT
    for m in asset.meshes:
        attrs = {"POSITION": b.add(m.positions.astype(np.float32), _FLOAT, 3, _ARRAY, minmax=True),
                 "NORMAL": b.add(_unit(m.normals, np.array([0, 0, 1.0])), _FLOAT, 3, _ARRAY)}
        if m.uvs is not None and len(m.uvs) == m.num_vertices:
            attrs["TEXCOORD_0"] = b.add(m.uvs.astype(np.float32), _FLOAT, 2, _ARRAY)
        if m.vertex_colors is not None:
            attrs["COLOR_0"] = b.add(_linear(m.vertex_colors), _FLOAT, 4, _ARRAY)
        sw = skins.get(m.name)
        if sw is not None:
            w = np.asarray(sw.weights, np.float64)
            ssum = w.sum(1, keepdims=True)
            w = np.where(ssum > 0, w / np.where(ssum > 0, ssum, 1), np.array([1.0, 0, 0, 0]))
            jj = np.where(w > 0, sw.joints, 0)
            attrs["JOINTS_0"] = b.add(jj.astype(np.uint8 if joint_type == _UBYTE else np.uint16), joint_type, 4, _ARRAY)
            attrs["WEIGHTS_0"] = b.add(w.astype(np.float32), _FLOAT, 4, _ARRAY)
        prim = {"attributes": attrs, "mode": 4}
        mat = materials.add(m, "TEXCOORD_0" in attrs)
        if mat is not None:
            prim["material"] = mat
        if len(m.triangles):
            prim["indices"] = b.add(m.triangles.astype(np.uint32).reshape(-1), _UINT, 1, _ELEMENTS)
        mesh = {"name": m.name, "primitives": [prim]}
        if m.num_morphs:
            targets = []
            for k in range(m.num_morphs):
                tg = {"POSITION": b.add(m.morph_targets[k].astype(np.float32), _FLOAT, 3, _ARRAY, minmax=True)}
                if m.morph_normals is not None:
                    tg["NORMAL"] = b.add(m.morph_normals[k].astype(np.float32), _FLOAT, 3, _ARRAY)
                targets.append(tg)
            prim["targets"] = targets
            mesh["weights"] = [float(x) for x in m.morph_defaults]
            mesh["extras"] = {"targetNames": list(m.morph_names)}
        node = {"name": m.name, "mesh": len(meshes)}
        if sw is not None:
            node["skin"] = 0
        meshes.append(mesh)
        mesh_nodes.append(len(nodes))
        nodes.append(node)
    slices = asset.morph_slices()
    animations = []
    for clip in asset.clips:
        d = clip.to_dense()
        if d.num_joints != J:
            raise DataError(f"clip {d.name!r} has {d.num_joints} joints, the skeleton {J}", asset.where)
        times32 = _f32_times(d.frame_times())
        if len(times32) > 1 and (np.diff(times32) < 0).any():
            raise DataError(f"clip {d.name!r}: key times decrease", asset.where)
        steps = np.nonzero(times32[1:] == times32[:-1])[0]
        samplers, channels = [], []
        shared_inputs = {}

        def emit(node, path, values):
            t, v, interp = _channel_keys(times32, values, steps)
            key = (t.tobytes(), interp)
            if key not in shared_inputs:
                shared_inputs[key] = b.add(t, _FLOAT, 1, minmax=True)
            width = values.shape[1] if path != "weights" else 1
            samplers.append({"input": shared_inputs[key], "interpolation": interp,
                             "output": b.add(v.astype(np.float32).reshape(-1), _FLOAT, width)})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": path}})

        R = _unit(d.rotations, np.array([0, 0, 0, 1.0]))
        for path, arr, rest in (("translation", d.translations, sk.rest_translations),
                                ("rotation", R, rest_r), ("scale", d.scales, sk.rest_scales)):
            if path == "rotation":      # q and -q are one rotation
                same = (np.abs(np.sum(arr * rest[None], -1)) >= 1 - 1e-7).all(0)
                same &= (arr == arr[:1]).all(-1).all(0)
            else:
                same = (arr == rest[None]).all(-1).all(0)
            for j in np.nonzero(~same)[0]:
                emit(helper.get(j, j) if path == "translation" else j, path, arr[:, j])
        for j in ssc:                       # the helper's scale undoes the parent's, per key
            p = sk.parents[j]
            sp = d.scales[:, p].astype(np.float64)
            if not (sp == sk.rest_scales[p]).all():
                _emit_inverse_scale(b, samplers, channels, helper[j], times32, sp)
        if d.morph_weights is not None:
            for m, sl, ni in zip(asset.meshes, slices, mesh_nodes):
                if m.num_morphs:
                    emit(ni, "weights", d.morph_weights[:, sl])
        if not channels:                    # a rest clip: glTF needs at least one channel
            emit(roots[0], "rotation", np.repeat(rest_r[roots[0]][None], max(len(times32), 1), 0))
        animations.append({"name": d.name, "samplers": samplers, "channels": channels, **_track_extras(asset, d.name, d)})
    doc = {"asset": {"version": "2.0", "generator": f"{generator} {__version__}"},
           "scene": 0, "scenes": [{"nodes": roots + mesh_nodes}], "nodes": nodes, "skins": [skin]}
    if meshes:
        doc["meshes"] = meshes
    materials.write(doc)
    if animations:
        doc["animations"] = animations
    while len(b.blob) % 4:
        b.blob.append(0)
    doc["buffers"] = [{"byteLength": len(b.blob)}]
    doc["bufferViews"] = b.views
    doc["accessors"] = b.accessors
    return doc, bytes(b.blob)


def _track_extras(asset, clip_name, clip=None):
    """{"extras": ...} with the clip's events and user curves (see :mod:`skelanim.offline.gltf_tracks`)
    and, for a clip with its own key times, its nominal frame rate (``fps``: glTF has none, and a
    re-import would estimate one from the key times: 465 fps for an FBX clip of 30), or {}."""
    from ..offline.gltf_tracks import tracks_extras
    tr = (getattr(asset, "tracks", None) or {}).get(clip_name)
    ex = tracks_extras(tr) if tr is not None else {}
    if clip is not None and getattr(clip, "times", None) is not None:
        ex = dict(ex, fps=float(clip.fps))
    return {"extras": ex} if ex else {}


def glb_bytes(asset) -> bytes:
    """The asset as a .glb file (bytes)."""
    doc, blob = gltf_document(asset)
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(blob), b"BIN\x00") + blob)


def write_glb(asset, path):
    """Write ``asset`` to ``path`` (.glb) atomically; another suffix is refused (GLB bytes under a
    .fbx or .gltf name would be read as that format)."""
    from ..files import atomic_write, check_suffix
    check_suffix(path, (".glb",), "write_glb")
    atomic_write(path, glb_bytes(asset))
