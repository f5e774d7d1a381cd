"""glTF accessors, checked and read straight from the spec: component types and sizes, element
layout within buffer views (offsets, strides, alignment), sparse substitution, the accepted formats
per use (attributes, animation outputs, KHR_mesh_quantization), and :func:`read_accessor`."""
from __future__ import annotations

import numpy as np

from .gltf_fields import _Fail, _index, _int, _is_int, _short


MAX_ZERO_ACCESSOR_BYTES = 64 << 20     # an accessor without bufferView (all zeros + sparse) allocates this much at most
COMPONENT_SIZE = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
COMPONENT_DTYPE = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
NUM_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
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
