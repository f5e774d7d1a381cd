"""Validation of an untrusted glTF 2.0 file before the importer reads it.

Independent of how :mod:`skelanim.offline.gltf` parses: it works on the raw JSON dict, its own GLB
container parse and its own buffer loading. It checks every rule of the glTF 2.0 specification's
"must" list that skelanim relies on (indices in range, counts and offsets against the bytes that
exist, accessor types per use, animation keys, skins, the node forest) and resolves buffer / image
URIs safely: relative to the asset's folder only (absolute paths, ``..`` escapes, symlinks out of the
folder and non-file schemes are refused; ``data:`` URIs are decoded). Every problem is an
:class:`~skelanim.errors.ImporterError` whose message starts with the JSON pointer of the offender,
e.g. ``/accessors/3/count: must be an integer >= 1, got -5``. No file bytes are ever echoed.

Usage (one call, early in a loader)::

    checked = check_gltf(path)          # GltfFile: .doc (dict), .buffers (list of bytes), .glb

Its parts: :mod:`.gltf_container` (GLB chunks, the JSON text), :mod:`.gltf_uris` (URIs, buffers),
:mod:`.gltf_accessors` (accessor layout and formats), :mod:`.gltf_fields` (typed field reads);
this module holds the document's rules and :func:`check_gltf`.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..errors import ImporterError, SkelanimError
# the container, URIs, accessors and JSON field readers live in their own modules; their names stay
# importable from here, where the importer and tests have always found them
from .gltf_accessors import (ATTRIBUTE_FORMATS, COMPONENT_DTYPE, COMPONENT_SIZE,  # noqa: F401
                             MAX_ZERO_ACCESSOR_BYTES, NUM_COMPONENTS, OUTPUT_FORMATS, QUANTIZED_FORMATS,
                             _check_accessor, _check_sparse, _format, read_accessor)
from .gltf_container import (CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, MAX_JSON_DEPTH, GltfFile,  # noqa: F401
                             _parse_json, _too_deep, parse_glb)
from .gltf_fields import _Fail, _arr, _index, _int, _is_int, _numbers, _short, _string  # noqa: F401
from .gltf_meshopt import decode_views, is_fallback
from .gltf_uris import ENV_ALLOW, MAX_FILE_BYTES, _data_uri, _load_buffers, allowed_dirs, resolve_uri  # noqa: F401

__all__ = ["GltfFile", "check_gltf", "check_document", "parse_glb", "resolve_uri", "allowed_dirs",
           "MAX_FILE_BYTES", "MAX_ZERO_ACCESSOR_BYTES"]

INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
PATHS = ("translation", "rotation", "scale", "weights")
# extensions that change how geometry, skins or animation must be read: skelanim cannot honour them
# (the importer refuses any other required extension it does not implement)
UNSUPPORTED_REQUIRED = ("KHR_animation_pointer",)


def check_gltf(path, allow_dirs=(), max_bytes: int = MAX_FILE_BYTES) -> GltfFile:
    """Read and validate the .gltf / .glb file ``path`` (see the module docstring).

    Returns a :class:`GltfFile` whose ``buffers`` the importer should use (never re-resolve URIs).
    Raises ImporterError naming the file and the JSON pointer of the first problem found.
    """
    from ..files import read_input
    path = Path(path)
    data = read_input(path, max_bytes)
    try:
        if data[:4] == GLB_MAGIC:
            json_bytes, bin_chunk = parse_glb(data)
            glb = True
        else:
            json_bytes, bin_chunk, glb = data, None, False
            if path.suffix.lower() == ".glb" and not data.lstrip(b"\xef\xbb\xbf \t\r\n")[:1] == b"{":
                # neither binary glTF nor the JSON a .glb may hold instead: say what a .glb should begin with
                raise _Fail("", "not a GLB file (it does not begin with the binary glTF magic 'glTF', nor is it glTF JSON)")
        doc = _parse_json(json_bytes)
        gf = GltfFile(path, doc, glb=glb, bin=bin_chunk)
        _check_top(doc)
        gf.buffers = _load_buffers(doc, gf, allowed_dirs(allow_dirs))
        decode_views(doc, gf.buffers)       # EXT_meshopt_compression: views read their decoded bytes
        check_document(doc, gf.buffers)
    except _Fail as e:
        raise ImporterError(f"{e.pointer}: {e.problem}" if e.pointer else e.problem, path) from None
    except SkelanimError as e:
        raise e.with_path(path)
    return gf


# ---------------------------------------------------------------------------------------- top level
def _check_top(doc):
    asset = doc.get("asset")
    if not isinstance(asset, dict):
        raise _Fail("/asset", "is required (an object with version \"2.0\")")
    ver = _string(asset, "version", "/asset", required=True)
    if not re.fullmatch(r"\d+\.\d+", ver) or ver.split(".")[0] != "2":
        raise _Fail("/asset/version", f"must be \"2.x\" (glTF 2), got {_short(ver)}")
    mv = _string(asset, "minVersion", "/asset")
    if mv is not None and (not re.fullmatch(r"\d+\.\d+", mv) or tuple(map(int, mv.split("."))) > (2, 0)):
        raise _Fail("/asset/minVersion", f"{_short(mv)}: this reader implements glTF 2.0")
    for key in ("extensionsUsed", "extensionsRequired"):
        v = doc.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise _Fail(f"/{key}", "must be an array of strings")
    req = doc.get("extensionsRequired", [])
    for i, x in enumerate(req):
        if x in UNSUPPORTED_REQUIRED:
            raise _Fail(f"/extensionsRequired/{i}", f"requires extension {x}, which skelanim does not support")
    for key in ("accessors", "bufferViews", "buffers", "nodes", "meshes", "skins", "animations", "scenes",
                "images", "textures", "materials", "samplers", "cameras"):
        for i, x in enumerate(_arr(doc, key)):
            _string(x, "name", f"/{key}/{i}")


# ---------------------------------------------------------------------------------------- document
def check_document(doc: dict, buffers: list) -> None:
    """Check the glTF JSON ``doc`` against ``buffers`` (bytes per buffer). Raises _Fail (internal;
    :func:`check_gltf` turns it into ImporterError)."""
    _check_top(doc)
    nbuf = len(doc.get("buffers", []))
    if len(buffers) < nbuf:
        raise _Fail("/buffers", f"{nbuf} buffers declared, {len(buffers)} loaded")
    views = _arr(doc, "bufferViews")
    for i, v in enumerate(views):
        p = f"/bufferViews/{i}"
        b = _index(v, "buffer", p, nbuf, "buffers", required=True)
        off = _int(v, "byteOffset", p, default=0)
        n = _int(v, "byteLength", p, required=True, minimum=1)
        blen = doc["buffers"][b]["byteLength"]
        if off + n > blen:
            raise _Fail(p, f"bytes [{off}, {off + n}) lie outside buffer {b} ({blen} bytes)")
        if is_fallback(doc["buffers"][b]):
            raise _Fail(f"{p}/buffer", f"buffer {b} is EXT_meshopt_compression's fallback, which holds no bytes: "
                                       f"only a compressed view may name it")
        _int(v, "byteStride", p, minimum=4, maximum=252)
        if "byteStride" in v and v["byteStride"] % 4:
            raise _Fail(f"{p}/byteStride", f"must be a multiple of 4, got {v['byteStride']}")
    accessors = _arr(doc, "accessors")
    for i, a in enumerate(accessors):
        _check_accessor(doc, i, a, buffers)
    nacc = len(accessors)
    images = _arr(doc, "images")
    for i, im in enumerate(images):
        _index(im, "bufferView", f"/images/{i}", len(views), "bufferViews")
    nodes = _arr(doc, "nodes")
    meshes = _arr(doc, "meshes")
    skins = _arr(doc, "skins")
    ntargets = [_check_mesh(doc, i, m, nacc) for i, m in enumerate(meshes)]
    _check_nodes(doc, nodes, len(meshes), len(skins))
    for i, s in enumerate(skins):
        _check_skin(doc, i, s, len(nodes), nacc, buffers)
    for i, an in enumerate(_arr(doc, "animations")):
        _check_animation(doc, i, an, len(nodes), nacc, buffers, ntargets)
    scenes = _arr(doc, "scenes")
    for i, s in enumerate(scenes):
        ns = s.get("nodes", [])
        if not isinstance(ns, list):
            raise _Fail(f"/scenes/{i}/nodes", "must be an array of node indices")
        for k in range(len(ns)):
            _index(ns, k, f"/scenes/{i}/nodes", len(nodes), "nodes")
    if "scene" in doc:
        _index(doc, "scene", "", len(scenes), "scenes")


def _check_mesh(doc, i, m, nacc):
    p = f"/meshes/{i}"
    prims = m.get("primitives")
    if not isinstance(prims, list) or not prims:
        raise _Fail(f"{p}/primitives", "is required (a non-empty array)")
    ntargets = None
    for k, pr in enumerate(prims):
        q = f"{p}/primitives/{k}"
        if not isinstance(pr, dict):
            raise _Fail(q, "must be an object")
        at = pr.get("attributes")
        if not isinstance(at, dict) or not at:
            raise _Fail(f"{q}/attributes", "is required (an object with at least one attribute)")
        counts = {}
        for name in at:
            acc = _index(at, name, f"{q}/attributes", nacc, "accessors")
            base = name.split("_")[0] if name[:1] != "_" else None
            if name in ATTRIBUTE_FORMATS or base in ("TEXCOORD", "JOINTS", "WEIGHTS"):
                _format(doc, acc, f"{q}/attributes/{name}", ATTRIBUTE_FORMATS.get(name, ATTRIBUTE_FORMATS.get(base)), name,
                        name if name in ATTRIBUTE_FORMATS else base)
            counts[name] = doc["accessors"][acc]["count"]
        if len(set(counts.values())) > 1:
            raise _Fail(f"{q}/attributes", f"attributes have different counts {counts} (must be equal)")
        for n in list(at):
            if n.startswith("JOINTS_") and f"WEIGHTS_{n[7:]}" not in at:
                raise _Fail(f"{q}/attributes/{n}", f"has no matching WEIGHTS_{n[7:]}")
        mode = _int(pr, "mode", q, minimum=0, maximum=6, default=4)
        ext = pr.get("extensions", {})
        has_draco = isinstance(ext, dict) and isinstance(ext.get("KHR_draco_mesh_compression"), dict)
        if has_draco:
            dr = ext["KHR_draco_mesh_compression"]
            _index(dr, "bufferView", f"{q}/extensions/KHR_draco_mesh_compression", len(doc.get("bufferViews", [])),
                   "bufferViews", required=True)
            if not isinstance(dr.get("attributes"), dict):
                raise _Fail(f"{q}/extensions/KHR_draco_mesh_compression/attributes", "is required (an object)")
        mats = doc.get("materials", [])
        _index(pr, "material", q, len(mats) if isinstance(mats, list) else 0, "materials")
        ind = _index(pr, "indices", q, nacc, "accessors")
        if ind is not None:
            a = doc["accessors"][ind]
            if a["type"] != "SCALAR" or a["componentType"] not in (5121, 5123, 5125):
                raise _Fail(f"{q}/indices", f"accessor {ind} must be SCALAR of an unsigned integer type")
            if "bufferView" not in a and not has_draco and not a.get("sparse"):
                raise _Fail(f"{q}/indices", f"accessor {ind} must have a bufferView")
        tg = pr.get("targets", [])
        if not isinstance(tg, list):
            raise _Fail(f"{q}/targets", "must be an array")
        if ntargets is None:
            ntargets = len(tg)
        elif ntargets != len(tg):
            raise _Fail(f"{q}/targets", f"{len(tg)} morph targets, the mesh's first primitive has {ntargets} "
                                        f"(all primitives must have the same number)")
        nverts = counts.get("POSITION")
        for t, tgt in enumerate(tg):
            if not isinstance(tgt, dict):
                raise _Fail(f"{q}/targets/{t}", "must be an object")
            for name in tgt:
                acc = _index(tgt, name, f"{q}/targets/{t}", nacc, "accessors")
                if name in ("POSITION", "NORMAL", "TANGENT"):
                    _format(doc, acc, f"{q}/targets/{t}/{name}", ("VEC3", [(5126, False)]), f"morph {name}", "morph")
                if nverts is not None and doc["accessors"][acc]["count"] != nverts:
                    raise _Fail(f"{q}/targets/{t}/{name}", f"count {doc['accessors'][acc]['count']} differs from "
                                                          f"POSITION's {nverts}")
    w = m.get("weights")
    if w is not None:
        _numbers(m, "weights", p, len(w) if isinstance(w, list) else -1)
        if ntargets is not None and len(w) != ntargets:
            raise _Fail(f"{p}/weights", f"{len(w)} weights for {ntargets} morph targets")
    return ntargets or 0


def _check_nodes(doc, nodes, nmesh, nskin):
    n = len(nodes)
    parent = [-1] * n
    for i, nd in enumerate(nodes):
        p = f"/nodes/{i}"
        ch = nd.get("children", [])
        if not isinstance(ch, list):
            raise _Fail(f"{p}/children", "must be an array of node indices")
        if len(set(x for x in ch if _is_int(x))) != len(ch):
            for k in range(len(ch)):
                _index(ch, k, f"{p}/children", n, "nodes")
            raise _Fail(f"{p}/children", "lists a node twice")
        for k in range(len(ch)):
            c = _index(ch, k, f"{p}/children", n, "nodes")
            if c == i:
                raise _Fail(f"{p}/children/{k}", "a node cannot be its own child")
            if parent[c] >= 0:
                raise _Fail(f"{p}/children/{k}", f"node {c} already has parent {parent[c]} (the hierarchy must be a forest)")
            parent[c] = i
        mesh = _index(nd, "mesh", p, nmesh, "meshes")
        skin = _index(nd, "skin", p, nskin, "skins")
        if skin is not None and mesh is None:
            raise _Fail(f"{p}/skin", "a node with a skin must have a mesh")
        if skin is not None:
            for k, pr in enumerate(doc["meshes"][mesh]["primitives"]):
                if "JOINTS_0" not in pr["attributes"] or "WEIGHTS_0" not in pr["attributes"]:
                    if not pr.get("extensions", {}).get("KHR_draco_mesh_compression"):
                        raise _Fail(f"/meshes/{mesh}/primitives/{k}/attributes",
                                    f"lacks JOINTS_0 / WEIGHTS_0, but node {i} skins this mesh (skin {skin})")
        _index(nd, "camera", p, len(doc.get("cameras", [])), "cameras")
        if "matrix" in nd:
            m = _numbers(nd, "matrix", p, 16)
            if any(k in nd for k in ("translation", "rotation", "scale")):
                raise _Fail(p, "has both matrix and translation / rotation / scale")
            if max(abs(m[3]), abs(m[7]), abs(m[11]), abs(m[15] - 1)) > 1e-5:
                raise _Fail(f"{p}/matrix", "must be an affine transform (last row 0, 0, 0, 1)")
            lin = np.array(m, np.float64).reshape(4, 4).T[:3, :3]
            if abs(np.linalg.det(lin)) < 1e-12:
                raise _Fail(f"{p}/matrix", "is singular (a zero scale): skelanim cannot invert this rest pose")
        if "translation" in nd:
            _numbers(nd, "translation", p, 3)
        if "rotation" in nd:
            r = _numbers(nd, "rotation", p, 4)
            if abs(math.sqrt(sum(x * x for x in r)) - 1.0) > 1e-2:
                raise _Fail(f"{p}/rotation", f"must be a unit quaternion (length {math.sqrt(sum(x * x for x in r)):.4g})")
        if "scale" in nd:
            s = _numbers(nd, "scale", p, 3)
            if any(x == 0 for x in s):
                raise _Fail(f"{p}/scale", "has a zero component: skelanim cannot invert this rest pose")
        if "weights" in nd:
            w = nd["weights"]
            _numbers(nd, "weights", p, len(w) if isinstance(w, list) else -1)
    # cycles: with one parent each, a cycle is a node whose parent chain returns to it
    state = [0] * n    # 0 unseen, 1 on the current chain, 2 done
    for i in range(n):
        chain, k = [], i
        while k >= 0 and state[k] == 0:
            state[k] = 1
            chain.append(k)
            k = parent[k]
        if k >= 0 and state[k] == 1:
            raise _Fail(f"/nodes/{k}/children", "the node hierarchy has a cycle")
        for c in chain:
            state[c] = 2


def _check_skin(doc, i, s, nnodes, nacc, buffers):
    p = f"/skins/{i}"
    js = s.get("joints")
    if not isinstance(js, list) or not js:
        raise _Fail(f"{p}/joints", "is required (a non-empty array of node indices)")
    seen = {}
    for k in range(len(js)):
        j = _index(js, k, f"{p}/joints", nnodes, "nodes")
        if j in seen:
            raise _Fail(f"{p}/joints/{k}", f"node {j} is already joint {seen[j]} (joints must be unique)")
        seen[j] = k
    _index(s, "skeleton", p, nnodes, "nodes")
    ibm = _index(s, "inverseBindMatrices", p, nacc, "accessors")
    if ibm is not None:
        _format(doc, ibm, f"{p}/inverseBindMatrices", ("MAT4", [(5126, False)]), "inverse bind matrices")
        c = doc["accessors"][ibm]["count"]
        if c < len(js):
            raise _Fail(f"{p}/inverseBindMatrices", f"accessor {ibm} has {c} matrices for {len(js)} joints")
        m = read_accessor(doc, buffers, ibm)[:len(js)].astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
        if not np.isfinite(m).all():
            raise _Fail(f"{p}/inverseBindMatrices", f"accessor {ibm} has NaN or infinite values")
        last = np.abs(m[:, 3] - [0, 0, 0, 1]).max(axis=1)
        # singular relative to its own scale: gltfpack folds the dequantization of its integer
        # positions into the inverse bind matrices (scale ~1e-4: a determinant of ~1e-12), which is
        # a fine matrix; one whose axes collapse is not
        det = np.abs(np.linalg.det(m[:, :3, :3]))
        norms = np.linalg.norm(m[:, :3, :3], axis=1).prod(axis=1)
        bad = np.nonzero((last > 1e-3) | ~(det > 1e-9 * norms) | ~(norms > 1e-30))[0]
        if bad.size:
            raise _Fail(f"{p}/inverseBindMatrices", f"matrix {int(bad[0])} (joint {js[int(bad[0])]}) is not an "
                                                    f"invertible affine transform")


def _check_animation(doc, i, an, nnodes, nacc, buffers, ntargets):
    p = f"/animations/{i}"
    chans, smps = an.get("channels"), an.get("samplers")
    if not isinstance(chans, list) or not chans:
        raise _Fail(f"{p}/channels", "is required (a non-empty array)")
    if not isinstance(smps, list) or not smps:
        raise _Fail(f"{p}/samplers", "is required (a non-empty array)")
    checked, times_ok = {}, set()
    for k, sm in enumerate(smps):
        q = f"{p}/samplers/{k}"
        if not isinstance(sm, dict):
            raise _Fail(q, "must be an object")
        ia = _index(sm, "input", q, nacc, "accessors", required=True)
        oa = _index(sm, "output", q, nacc, "accessors", required=True)
        interp = sm.get("interpolation", "LINEAR")
        if interp not in INTERPOLATIONS:
            raise _Fail(f"{q}/interpolation", f"unknown interpolation {_short(interp)} (must be LINEAR, STEP or CUBICSPLINE)")
        a = doc["accessors"][ia]
        if a["type"] != "SCALAR" or a["componentType"] != 5126:
            raise _Fail(f"{q}/input", f"accessor {ia} (key times) must be SCALAR FLOAT")
        n = a["count"]
        if interp == "CUBICSPLINE" and n < 2:
            raise _Fail(f"{q}/input", "CUBICSPLINE needs at least 2 keys")
        if ia in times_ok:
            checked[k] = (n, oa, interp)
            continue
        t = read_accessor(doc, buffers, ia)[:, 0].astype(np.float64)
        if not np.isfinite(t).all():
            raise _Fail(f"{q}/input", f"accessor {ia}: a key time is NaN or infinite")
        if t[0] < 0:
            raise _Fail(f"{q}/input", f"accessor {ia}: the first key time {t[0]:g} is negative (must be >= 0)")
        if n > 1:
            bad = np.nonzero(np.diff(t) <= 0)[0]
            if bad.size:
                j = int(bad[0])
                raise _Fail(f"{q}/input", f"accessor {ia}: key times must strictly increase "
                                          f"(key {j + 1} at {t[j + 1]:g} s after key {j} at {t[j]:g} s)")
        times_ok.add(ia)
        checked[k] = (n, oa, interp)
    targets = {}
    for k, ch in enumerate(chans):
        q = f"{p}/channels/{k}"
        if not isinstance(ch, dict):
            raise _Fail(q, "must be an object")
        si = _index(ch, "sampler", q, len(smps), f"samplers in animation {i}", required=True)
        tg = ch.get("target")
        if not isinstance(tg, dict):
            raise _Fail(f"{q}/target", "is required (an object)")
        node = _index(tg, "node", f"{q}/target", nnodes, "nodes")
        path = tg.get("path")
        if "path" not in tg:
            raise _Fail(f"{q}/target/path", "is required")
        if path not in PATHS:
            raise _Fail(f"{q}/target/path", f"must be one of {', '.join(PATHS)}, got {_short(path)}")
        if node is None:
            continue
        if (node, path) in targets:
            raise _Fail(f"{q}/target", f"node {node} {path} is already animated by channel {targets[(node, path)]}")
        targets[(node, path)] = k
        n, oa, interp = checked[si]
        _format(doc, oa, f"{p}/samplers/{si}/output", OUTPUT_FORMATS[path], f"{path} keys", path)
        width = 1
        if path == "weights":
            nd = doc["nodes"][node]
            width = ntargets[nd["mesh"]] if "mesh" in nd else 0
            if width == 0:
                raise _Fail(f"{q}/target", f"animates weights of node {node}, which has no morph targets")
        want = n * width * (3 if interp == "CUBICSPLINE" else 1)
        got = doc["accessors"][oa]["count"]
        if got != want:
            how = []
            if interp == "CUBICSPLINE":
                how.append("CUBICSPLINE: in-tangent, value, out-tangent per key")
            if width > 1:
                how.append(f"{width} morph target weights per key")
            raise _Fail(f"{p}/samplers/{si}/output", f"accessor {oa} has {got} values; {n} key times need {want} "
                                                     f"output values" + (f" ({'; '.join(how)})" if how else ""))
