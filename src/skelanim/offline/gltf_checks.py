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
"""
from __future__ import annotations

import base64
import binascii
import json
import math
import os
import re
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ImporterError, SkelanimError

__all__ = ["GltfFile", "check_gltf", "check_document", "parse_glb", "resolve_uri", "allowed_dirs",
           "MAX_FILE_BYTES", "MAX_ZERO_ACCESSOR_BYTES"]

MAX_FILE_BYTES = 1 << 31               # the .gltf/.glb file and each external buffer (2 GiB)
MAX_ZERO_ACCESSOR_BYTES = 64 << 20     # an accessor without bufferView (all zeros + sparse) allocates this much at most
MAX_JSON_DEPTH = 64
ENV_ALLOW = "SKELANIM_ALLOW_DIRS"      # extra folders URIs may point into (os.pathsep-separated)

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

COMPONENT_SIZE = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
COMPONENT_DTYPE = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
NUM_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
PATHS = ("translation", "rotation", "scale", "weights")
# extensions that change how geometry, skins or animation must be read: skelanim cannot honour them
# (the importer refuses any other required extension it does not implement)
UNSUPPORTED_REQUIRED = ("EXT_meshopt_compression", "KHR_animation_pointer")

_F = (5126,)
_UNORM8_16 = ((5121, True), (5123, True))
# accepted (componentType, normalized) per attribute use; None = any float
ATTRIBUTE_FORMATS = {
    "POSITION": ("VEC3", [(5126, False)]),
    "NORMAL": ("VEC3", [(5126, False)]),
    "TANGENT": ("VEC4", [(5126, False)]),
    "TEXCOORD": ("VEC2", [(5126, False), (5121, True), (5123, True)]),
    "JOINTS": ("VEC4", [(5121, False), (5123, False)]),
    "WEIGHTS": ("VEC4", [(5126, False), (5121, True), (5123, True)]),
}
# KHR_mesh_quantization widens attribute and animation output types
_B, _BN, _UB, _UBN, _S, _SN, _US, _USN, _FL = ((5120, False), (5120, True), (5121, False), (5121, True),
                                               (5122, False), (5122, True), (5123, False), (5123, True),
                                               (5126, False))
QUANTIZED_FORMATS = {
    "POSITION": [_B, _BN, _UB, _UBN, _S, _SN, _US, _USN, _FL],
    "NORMAL": [_BN, _SN, _FL], "TANGENT": [_BN, _SN, _FL],
    "TEXCOORD": [_B, _BN, _UB, _UBN, _S, _SN, _US, _USN, _FL],
    "morph": [_B, _BN, _S, _SN, _FL],
    "translation": [_B, _BN, _UB, _UBN, _S, _SN, _US, _USN, _FL],
    "scale": [_B, _BN, _UB, _UBN, _S, _SN, _US, _USN, _FL],
}
OUTPUT_FORMATS = {
    "translation": ("VEC3", [(5126, False)]),
    "scale": ("VEC3", [(5126, False)]),
    "rotation": ("VEC4", [(5126, False), (5120, True), (5121, True), (5122, True), (5123, True)]),
    "weights": ("SCALAR", [(5126, False), (5120, True), (5121, True), (5122, True), (5123, True)]),
}


@dataclass
class GltfFile:
    """A checked glTF file: ``doc`` the JSON dict, ``buffers[i]`` the bytes of buffer i (at least its
    byteLength), ``glb`` whether it came from a GLB container, ``bin`` the GLB BIN chunk or None."""
    path: Path
    doc: dict
    buffers: list = field(default_factory=list)
    glb: bool = False
    bin: bytes | None = None


class _Fail(Exception):
    def __init__(self, pointer, problem):
        super().__init__(pointer, problem)
        self.pointer, self.problem = pointer, problem


def _short(v, n=60):
    s = repr(v)
    return s if len(s) <= n else s[:n - 3] + "..."


# ---------------------------------------------------------------------------------------- entry
def allowed_dirs(extra=()) -> list[Path]:
    """Folders besides the asset's own that URIs may point into: ``extra`` plus $SKELANIM_ALLOW_DIRS."""
    dirs = [Path(d) for d in extra if str(d)]
    dirs += [Path(d) for d in os.environ.get(ENV_ALLOW, "").split(os.pathsep) if d]
    return [Path(os.path.realpath(d)) for d in dirs]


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
        doc = _parse_json(json_bytes)
        gf = GltfFile(path, doc, glb=glb, bin=bin_chunk)
        _check_top(doc)
        gf.buffers = _load_buffers(doc, gf, allowed_dirs(allow_dirs))
        check_document(doc, gf.buffers)
    except _Fail as e:
        raise ImporterError(f"{e.pointer}: {e.problem}" if e.pointer else e.problem, path) from None
    except SkelanimError as e:
        raise e.with_path(path)
    return gf


# ---------------------------------------------------------------------------------------- container
def parse_glb(data: bytes):
    """(JSON chunk bytes, BIN chunk bytes or None) of a GLB container, checked against the spec:
    version 2, declared length = file length, chunk lengths inside the file and 4-byte aligned, the
    JSON chunk first, at most one BIN chunk right after it."""
    if len(data) < 12:
        raise _Fail("", f"GLB: truncated header ({len(data)} bytes, 12 needed)")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise _Fail("", f"GLB: container version {version}, only version 2 is defined")
    if length != len(data):
        raise _Fail("", f"GLB: header says {length} bytes, the file has {len(data)}")
    pos, chunks = 12, []
    while pos < len(data):
        if pos + 8 > len(data):
            raise _Fail("", f"GLB: chunk header at byte {pos} is truncated")
        clen, ctype = struct.unpack_from("<II", data, pos)
        if clen % 4:
            raise _Fail("", f"GLB: chunk {len(chunks)} length {clen} is not a multiple of 4")
        if pos + 8 + clen > len(data):
            raise _Fail("", f"GLB: chunk {len(chunks)} ({clen} bytes at byte {pos + 8}) runs past the end of the file")
        chunks.append((ctype, data[pos + 8:pos + 8 + clen]))
        pos += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise _Fail("", "GLB: the first chunk must be the JSON chunk")
    if any(t == CHUNK_JSON for t, _ in chunks[1:]):
        raise _Fail("", "GLB: more than one JSON chunk")
    bins = [i for i, (t, _) in enumerate(chunks) if t == CHUNK_BIN]
    if len(bins) > 1:
        raise _Fail("", "GLB: more than one BIN chunk")
    if bins and bins[0] != 1:
        raise _Fail("", "GLB: the BIN chunk must directly follow the JSON chunk")
    return chunks[0][1], (chunks[1][1] if bins else None)


def _reject_constant(name):
    raise _Fail("", f"JSON: {name} is not valid JSON (glTF needs RFC 8259 JSON)")


def _parse_json(raw: bytes) -> dict:
    if raw[:3] == b"\xef\xbb\xbf":     # the spec forbids it; readers may ignore it, and skelanim does
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise _Fail("", f"JSON: not valid UTF-8 (byte {e.start})") from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise _Fail("", f"not a valid glTF file: JSON syntax error at line {e.lineno} column {e.colno} ({e.msg})") from None
    except (RecursionError, MemoryError):
        raise _Fail("", "JSON: too deeply nested or too large") from None
    if not isinstance(doc, dict):
        raise _Fail("", f"JSON: the top level must be an object, got {type(doc).__name__}")
    if _too_deep(doc):
        raise _Fail("", f"JSON: nested more than {MAX_JSON_DEPTH} levels deep")
    return doc


def _too_deep(doc) -> bool:
    """Whether containers nest deeper than MAX_JSON_DEPTH (iterative: no recursion)."""
    level, d = [doc], 1
    while level:                      # breadth-first, one level at a time
        if d > MAX_JSON_DEPTH:
            return True
        nxt = []
        for v in level:
            for c in (v.values() if type(v) is dict else v):
                if type(c) is dict or type(c) is list:
                    nxt.append(c)
        level, d = nxt, d + 1
    return False


# ---------------------------------------------------------------------------------------- helpers
def _arr(doc, key):
    v = doc.get(key, [])
    if not isinstance(v, list):
        raise _Fail(f"/{key}", f"must be an array, got {type(v).__name__}")
    for i, x in enumerate(v):
        if not isinstance(x, dict):
            raise _Fail(f"/{key}/{i}", f"must be an object, got {type(x).__name__}")
    return v


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _int(obj, key, ptr, required=False, minimum=0, maximum=None, default=None):
    if key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}" if ptr is not None else key, "is required")
        return default
    v = obj[key]
    p = f"{ptr}/{key}"
    if not _is_int(v):
        raise _Fail(p, f"must be an integer, got {_short(v)}")
    if v < minimum or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise _Fail(p, f"must be an integer {rng}, got {v}")
    return v


def _index(obj, key, ptr, n, what, required=False):
    """An index into a top-level array of length ``n`` (``what`` names it), or None when absent."""
    if isinstance(obj, list):
        v = obj[key]
    elif key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}", "is required")
        return None
    else:
        v = obj[key]
    p = f"{ptr}/{key}"
    if not _is_int(v):
        raise _Fail(p, f"must be an index (integer), got {_short(v)}")
    if not 0 <= v < n:
        raise _Fail(p, f"index {v} out of range: the file has {n} {what}")
    return v


def _numbers(obj, key, ptr, n):
    v = obj.get(key)
    p = f"{ptr}/{key}"
    if not isinstance(v, list) or len(v) != n:
        raise _Fail(p, f"must be an array of {n} numbers")
    for i, x in enumerate(v):
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
            raise _Fail(f"{p}/{i}", f"must be a finite number, got {_short(x)}")
    return v


def _string(obj, key, ptr, required=False):
    if key not in obj:
        if required:
            raise _Fail(f"{ptr}/{key}", "is required")
        return None
    v = obj[key]
    if not isinstance(v, str):
        raise _Fail(f"{ptr}/{key}", f"must be a string, got {_short(v)}")
    return v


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


# ---------------------------------------------------------------------------------------- URIs
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")


def resolve_uri(uri, base_dir, pointer="", allow=()) -> Path:
    """The file a relative glTF URI names, inside ``base_dir`` (or one of ``allow``), else _Fail.

    Refused: non-file schemes (``http:``, ``file:``...), absolute paths, ``\\``, NUL, query or
    fragment, and any path whose real location (``..`` and symlinks resolved) leaves the folders.
    Percent-escapes are decoded first (RFC 3986), so ``%2e%2e/`` is a ``..`` too.
    """
    if not isinstance(uri, str) or not uri:
        raise _Fail(pointer, "must be a non-empty string")
    if _SCHEME.match(uri):
        raise _Fail(pointer, f"URI scheme {uri.split(':', 1)[0]!r} refused: only relative file paths and "
                             f"data: URIs are read")
    if "?" in uri or "#" in uri:
        raise _Fail(pointer, "URI with a query or fragment refused: only plain relative file paths are read")
    rel = urllib.parse.unquote(uri)
    if "\0" in rel or "\\" in rel:
        raise _Fail(pointer, "URI contains a NUL or backslash: refused")
    if rel.startswith("/") or os.path.isabs(rel) or re.match(r"^[A-Za-z]:", rel):
        raise _Fail(pointer, f"absolute path {_short(uri)} refused: URIs are read relative to the asset's folder only")
    base = Path(os.path.realpath(base_dir))
    real = Path(os.path.realpath(base / rel))
    roots = [base] + list(allow)
    if not any(real == r or r in real.parents for r in roots):
        why = "a '..' escape" if ".." in Path(rel).parts else "a symlink"
        raise _Fail(pointer, f"{_short(uri)} resolves outside the asset's folder ({why}): refused "
                             f"(allow a folder with --allow-dir or ${ENV_ALLOW})")
    return real


def _data_uri(uri, pointer) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep or not head.endswith(";base64"):
        raise _Fail(pointer, "data: URI must be base64 (data:<type>;base64,<data>)")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise _Fail(pointer, "data: URI is not valid base64") from None


def _load_buffers(doc, gf: GltfFile, allow) -> list:
    from ..files import read_input
    out = []
    base_dir = gf.path.parent
    for i, b in enumerate(doc.get("buffers", [])):
        p = f"/buffers/{i}"
        n = _int(b, "byteLength", p, required=True, minimum=1)
        uri = b.get("uri")
        if uri is None:
            if not gf.glb or i != 0:
                raise _Fail(f"{p}/uri", "is required (only buffer 0 of a GLB may use the BIN chunk)")
            if gf.bin is None:
                raise _Fail(p, "refers to the GLB BIN chunk, but the file has none")
            data = gf.bin
        elif isinstance(uri, str) and uri.startswith("data:"):
            data = _data_uri(uri, f"{p}/uri")
        else:
            f = resolve_uri(uri, base_dir, f"{p}/uri", allow)
            try:
                data = read_input(f, MAX_FILE_BYTES, expected="buffer file")
            except SkelanimError as e:
                raise _Fail(f"{p}/uri", f"external buffer {_short(uri)}: {e.problem}") from None
        if len(data) < n:
            raise _Fail(f"{p}/byteLength", f"is {n}, but the buffer holds only {len(data)} bytes")
        out.append(data)
    for i, im in enumerate(doc.get("images", [])):
        uri = im.get("uri")
        if uri is not None and not (isinstance(uri, str) and uri.startswith("data:")):
            resolve_uri(uri, base_dir, f"/images/{i}/uri", allow)   # never read; refused if it escapes
    return out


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


def _check_accessor(doc, i, a, buffers):
    p = f"/accessors/{i}"
    ct = a.get("componentType")
    if "componentType" not in a:
        raise _Fail(f"{p}/componentType", "is required")
    if not _is_int(ct) or ct not in COMPONENT_SIZE:
        raise _Fail(f"{p}/componentType", f"must be one of {sorted(COMPONENT_SIZE)}, got {_short(ct)}")
    typ = a.get("type")
    if not isinstance(typ, str) or typ not in NUM_COMPONENTS:
        raise _Fail(f"{p}/type", f"must be one of {', '.join(NUM_COMPONENTS)}, got {_short(typ)}")
    count = _int(a, "count", p, required=True, minimum=1)
    off = _int(a, "byteOffset", p, default=0)
    if "normalized" in a and not isinstance(a["normalized"], bool):
        raise _Fail(f"{p}/normalized", f"must be true or false, got {_short(a['normalized'])}")
    if a.get("normalized") and ct in (5125, 5126):
        raise _Fail(f"{p}/normalized", "must not be true for FLOAT or UNSIGNED_INT components")
    cs = COMPONENT_SIZE[ct]
    if (typ == "MAT2" and cs == 1) or (typ == "MAT3" and cs < 4):
        raise _Fail(p, f"{typ} of {cs}-byte components (padded columns) is not supported by skelanim")
    esize = cs * NUM_COMPONENTS[typ]
    views = doc.get("bufferViews", [])
    bv = _index(a, "bufferView", p, len(views), "bufferViews")
    if bv is None:
        if off:
            raise _Fail(f"{p}/byteOffset", "must not be set without a bufferView")
        if count * esize > MAX_ZERO_ACCESSOR_BYTES:
            raise _Fail(f"{p}/count", f"{count} elements without a bufferView would allocate {count * esize:,} "
                                      f"bytes (at most {MAX_ZERO_ACCESSOR_BYTES:,})")
    else:
        v = views[bv]
        if off % cs:
            raise _Fail(f"{p}/byteOffset", f"{off} is not a multiple of the component size {cs}")
        if (v.get("byteOffset", 0) + off) % cs:
            raise _Fail(p, f"bufferView {bv} offset + accessor offset is not a multiple of the component size {cs}")
        stride = v.get("byteStride", esize)
        if stride < esize:
            raise _Fail(f"/bufferViews/{bv}/byteStride", f"{stride} is smaller than accessor {i}'s element ({esize} bytes)")
        if stride % cs:
            raise _Fail(f"/bufferViews/{bv}/byteStride", f"{stride} is not a multiple of accessor {i}'s component size {cs}")
        end = off + stride * (count - 1) + esize
        if end > v["byteLength"]:
            raise _Fail(f"{p}/count", f"{count} elements from byte {off} (stride {stride}) need {end} bytes; "
                                      f"bufferView {bv} has {v['byteLength']}")
    sp = a.get("sparse")
    if sp is not None:
        _check_sparse(doc, i, a, sp, count, esize, buffers)


def _check_sparse(doc, i, a, sp, count, esize, buffers):
    p = f"/accessors/{i}/sparse"
    if not isinstance(sp, dict):
        raise _Fail(p, "must be an object")
    n = _int(sp, "count", p, required=True, minimum=1, maximum=count)
    views = doc.get("bufferViews", [])
    ind, val = sp.get("indices"), sp.get("values")
    if not isinstance(ind, dict):
        raise _Fail(f"{p}/indices", "is required (an object)")
    if not isinstance(val, dict):
        raise _Fail(f"{p}/values", "is required (an object)")
    ibv = _index(ind, "bufferView", f"{p}/indices", len(views), "bufferViews", required=True)
    ict = ind.get("componentType")
    if ict not in (5121, 5123, 5125) or not _is_int(ict):
        raise _Fail(f"{p}/indices/componentType", f"must be 5121, 5123 or 5125, got {_short(ict)}")
    ioff = _int(ind, "byteOffset", f"{p}/indices", default=0)
    isz = COMPONENT_SIZE[ict]
    if ioff + n * isz > views[ibv]["byteLength"]:
        raise _Fail(f"{p}/indices", f"{n} indices from byte {ioff} run past bufferView {ibv}")
    if (views[ibv].get("byteOffset", 0) + ioff) % isz:
        raise _Fail(f"{p}/indices/byteOffset", "is not aligned to the index component size")
    vbv = _index(val, "bufferView", f"{p}/values", len(views), "bufferViews", required=True)
    voff = _int(val, "byteOffset", f"{p}/values", default=0)
    if voff + n * esize > views[vbv]["byteLength"]:
        raise _Fail(f"{p}/values", f"{n} values from byte {voff} run past bufferView {vbv}")
    cs = COMPONENT_SIZE[a["componentType"]]
    if (views[vbv].get("byteOffset", 0) + voff) % cs:
        raise _Fail(f"{p}/values/byteOffset", "is not aligned to the component size")
    v = views[ibv]
    start = v.get("byteOffset", 0) + ioff
    idx = np.frombuffer(buffers[v["buffer"]], COMPONENT_DTYPE[ict], count=n, offset=start).astype(np.int64)
    # the spec wants them strictly increasing; skelanim relies only on: in range and unique
    if idx.size and idx.max() >= count:
        raise _Fail(f"{p}/indices", f"sparse index {int(idx.max())} out of range [0, {count})")
    if np.unique(idx).size != idx.size:
        raise _Fail(f"{p}/indices", "a sparse index is listed twice")


def read_accessor(doc, buffers, i) -> np.ndarray:
    """Accessor ``i`` as a (count, components) array of its component dtype (dense + sparse);
    assumes :func:`check_document` passed. Spec-direct, independent of the importer."""
    a = doc["accessors"][i]
    ct, typ, count = a["componentType"], a["type"], a["count"]
    nc = NUM_COMPONENTS[typ]
    dt = np.dtype(COMPONENT_DTYPE[ct])
    esize = dt.itemsize * nc
    if "bufferView" in a:
        v = doc["bufferViews"][a["bufferView"]]
        stride = v.get("byteStride", esize)
        start = v.get("byteOffset", 0) + a.get("byteOffset", 0)
        buf = buffers[v["buffer"]]
        if stride == esize:
            out = np.frombuffer(buf, dt, count=count * nc, offset=start).reshape(count, nc)
        else:
            raw = np.frombuffer(buf, np.uint8, count=stride * (count - 1) + esize, offset=start)
            rows = np.lib.stride_tricks.as_strided(raw, (count, esize), (stride, 1), writeable=False)
            out = np.ascontiguousarray(rows).view(dt).reshape(count, nc)
    else:
        out = np.zeros((count, nc), dt)
    sp = a.get("sparse")
    if sp:
        n = sp["count"]
        iv = doc["bufferViews"][sp["indices"]["bufferView"]]
        idx = np.frombuffer(buffers[iv["buffer"]], COMPONENT_DTYPE[sp["indices"]["componentType"]], count=n,
                            offset=iv.get("byteOffset", 0) + sp["indices"].get("byteOffset", 0))
        vv = doc["bufferViews"][sp["values"]["bufferView"]]
        vals = np.frombuffer(buffers[vv["buffer"]], dt, count=n * nc,
                             offset=vv.get("byteOffset", 0) + sp["values"].get("byteOffset", 0)).reshape(n, nc)
        out = out.copy()
        out[idx.astype(np.int64)] = vals
    return out


def _format(doc, acc, ptr, want, use, quant_key=None):
    typ, fmts = want
    if quant_key in QUANTIZED_FORMATS and "KHR_mesh_quantization" in doc.get("extensionsUsed", []):
        fmts = QUANTIZED_FORMATS[quant_key]
    a = doc["accessors"][acc]
    if a["type"] != typ or (a["componentType"], bool(a.get("normalized", False))) not in fmts:
        names = {5120: "BYTE", 5121: "UNSIGNED_BYTE", 5122: "SHORT", 5123: "UNSIGNED_SHORT", 5125: "UNSIGNED_INT",
                 5126: "FLOAT"}
        ok = ", ".join(f"{names[c]}{' normalized' if n else ''}" for c, n in fmts)
        raise _Fail(ptr, f"accessor {acc} for {use} must be {typ} of {ok}; it is {a['type']} of "
                         f"{names[a['componentType']]}{' normalized' if a.get('normalized') else ''}")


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
        det = np.abs(np.linalg.det(m[:, :3, :3]))
        bad = np.nonzero((last > 1e-3) | ~(det > 1e-12))[0]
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
