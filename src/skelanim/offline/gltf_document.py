"""Reading a glTF 2.0 document: the .gltf JSON or .glb container, buffers, accessors, Draco.

No pygltflib (its object model cost 1.5 s of the start-up of a 1.6 MB GLB): the container, JSON and
buffers come from :func:`.gltf_checks.check_gltf` (which validates them), and
:class:`GltfDocument` holds the JSON as dicts and decodes accessors on demand
(cached): strides, normalized integers, sparse substitution, and ``KHR_draco_mesh_compression``
primitives through ``DracoPy``.
"""
from __future__ import annotations

import base64
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from ..errors import ImporterError, MissingDependencyError

__all__ = ["GltfDocument", "SUPPORTED_REQUIRED_EXTENSIONS", "COMPONENT_DTYPES", "TYPE_COMPONENTS"]

COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
                    5126: np.float32}
TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0, np.uint32: 4294967295.0}

# what skelanim honours when a file lists it in extensionsRequired:
#  - Draco-compressed primitives are decoded (DracoPy);
#  - KHR_mesh_quantization only widens the accessor types allowed for attributes, which the
#    accessor decoder reads generically (normalized or not) and node transforms dequantize;
#  - KHR_texture_transform is applied to the UV set of the base colour texture (gltf._base_color_uv).
#  - EXT_meshopt_compression's views are decoded before the document is checked (gltf_meshopt.py).
SUPPORTED_REQUIRED_EXTENSIONS = ("KHR_draco_mesh_compression", "KHR_mesh_quantization", "KHR_texture_transform",
                                 "EXT_meshopt_compression")



class GltfDocument:
    """A parsed glTF file: ``json`` (dict), buffers and decoded accessors.

    ``accessor(i)`` returns the accessor's elements as an (count, components) array: float64 for
    normalized integers (in [-1, 1] / [0, 1], as the spec maps them), else the stored dtype.
    """

    def __init__(self, path):
        self.path = Path(path)
        from .gltf_checks import check_gltf
        checked = check_gltf(self.path)   # hostile input (gltf_checks.py): the spec's "must" rules, GLB layout,
        self.json, self.bin = checked.doc, checked.bin            # URIs confined to the asset's folder
        self._buffers = dict(enumerate(checked.buffers))          # loaded and length-checked: never re-read
        self._accessors = {}
        self._floats = {}
        self._draco = {}
        req = [str(e) for e in self.json.get("extensionsRequired") or []]
        bad = [e for e in req if e not in SUPPORTED_REQUIRED_EXTENSIONS]
        if bad:
            raise ImporterError(f"requires glTF extension{'s' if len(bad) > 1 else ''} {', '.join(bad)}, "
                                f"which skelanim does not support (supported: {', '.join(SUPPORTED_REQUIRED_EXTENSIONS)})",
                                self.path)

    def fail(self, msg):
        return ImporterError(msg, self.path)

    def items(self, kind):
        v = self.json.get(kind) or []
        if not isinstance(v, list):
            raise self.fail(f"'{kind}' is not an array")
        return v

    def get(self, kind, i, what=None):
        arr = self.items(kind)
        if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < len(arr) or not isinstance(arr[i], dict):
            raise self.fail(f"{what or kind[:-1]} {i!r} does not exist ({len(arr)} {kind})")
        return arr[i]

    # ------------------------------------------------------------------ buffers
    def buffer(self, i) -> bytes:
        if i not in self._buffers:
            b = self.get("buffers", i, "buffer")
            uri = b.get("uri")
            if uri is None:
                data = self.bin
                if data is None:
                    raise self.fail(f"buffer {i} has no data (GLB BIN chunk missing)")
            elif uri.startswith("data:"):
                try:
                    data = base64.b64decode(uri.split(",", 1)[1])
                except (ValueError, IndexError):
                    raise self.fail(f"buffer {i}: bad data URI") from None
            else:
                p = self.path.parent / unquote(uri)
                try:
                    data = p.read_bytes()
                except OSError:
                    raise self.fail(f"buffer {i}: cannot read external file {uri!r}") from None
            n = int(b.get("byteLength", 0))
            if len(data) < n:
                raise self.fail(f"buffer {i} is truncated: {len(data)} of {n} bytes")
            self._buffers[i] = data
        return self._buffers[i]

    def view_bytes(self, i):
        """(buffer bytes, byte offset, byte length, byte stride or None) of buffer view ``i``."""
        bv = self.get("bufferViews", i, "buffer view")
        data = self.buffer(bv.get("buffer"))
        off, n = int(bv.get("byteOffset", 0)), int(bv.get("byteLength", 0))
        if off < 0 or n < 0 or off + n > len(data):
            raise self.fail(f"buffer view {i} runs past its buffer ({off} + {n} > {len(data)} bytes)")
        return data, off, n, bv.get("byteStride")

    # ------------------------------------------------------------------ accessors
    def accessor_info(self, idx):
        a = self.get("accessors", idx, "accessor")
        dt = COMPONENT_DTYPES.get(a.get("componentType"))
        nc = TYPE_COMPONENTS.get(a.get("type"))
        if dt is None or nc is None:
            raise self.fail(f"accessor {idx}: unsupported component type {a.get('componentType')} / {a.get('type')}")
        count = a.get("count")
        if not isinstance(count, int) or count < 0:
            raise self.fail(f"accessor {idx}: bad count {count!r}")
        return a, dt, nc, count

    def accessor(self, idx) -> np.ndarray:
        """Decoded elements of accessor ``idx``: (count, components), cached; do not modify."""
        got = self._accessors.get(idx)
        if got is None:
            got = self._decode(idx)
            got.flags.writeable = False
            self._accessors[idx] = got
        return got

    def _decode(self, idx):
        a, dt, nc, count = self.accessor_info(idx)
        item = np.dtype(dt).itemsize * nc
        if a.get("bufferView") is None:
            out = np.zeros((count, nc), dt)
        else:
            data, voff, vlen, stride = self.view_bytes(a["bufferView"])
            stride = int(stride or item)
            start = voff + int(a.get("byteOffset", 0))
            end = start + stride * (count - 1) + item if count else start
            if end > voff + vlen or end > len(data):
                raise self.fail(f"accessor {idx} runs past its buffer view")
            if not count:
                out = np.zeros((0, nc), dt)
            elif stride == item:
                out = np.frombuffer(data, dt, count=count * nc, offset=start).reshape(count, nc)
            else:
                raw = np.frombuffer(data, np.uint8, count=end - start, offset=start)
                rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
                out = rows.copy().view(dt).reshape(count, nc)
        sp = a.get("sparse")
        if sp is not None and sp.get("count"):
            # sparse substitution: out[indices[i]] = values[i] (glTF 2.0 §3.6.2.3)
            n = int(sp["count"])
            try:
                si, sv = sp["indices"], sp["values"]
                idt = COMPONENT_DTYPES[si["componentType"]]
                d, o, ln, _ = self.view_bytes(si["bufferView"])
                o += int(si.get("byteOffset", 0))
                ind = np.frombuffer(d, idt, count=n, offset=o).astype(np.int64)
                d, o2, ln2, _ = self.view_bytes(sv["bufferView"])
                o2 += int(sv.get("byteOffset", 0))
                val = np.frombuffer(d, dt, count=n * nc, offset=o2).reshape(-1, nc)
            except (KeyError, TypeError, ValueError, ImporterError):
                raise self.fail(f"accessor {idx}: sparse indices or values are missing or run past their buffer") from None
            if ind.size and (ind.min() < 0 or ind.max() >= count):
                raise self.fail(f"accessor {idx}: sparse index {int(ind.max())} out of range [0, {count})")
            out = out.copy()
            out[ind] = val
        if a.get("normalized") and dt in _NORM:
            out = np.maximum(out.astype(np.float64) / _NORM[dt], -1.0)
        return out

    def floats(self, idx, what="") -> np.ndarray:
        """Accessor ``idx`` as float64 (count, components), cached, read-only; NaN / inf are refused."""
        v = self._floats.get(idx)
        if v is None:
            v = self.accessor(idx).astype(np.float64)
            if not np.isfinite(v).all():
                raise self.fail(f"{what or f'accessor {idx}'} contains NaN or inf")
            v.flags.writeable = False
            self._floats[idx] = v            # samplers share input accessors: decode and check once
        return v

    # ------------------------------------------------------------------ Draco
    def draco(self, mesh_i, prim_i, prim):
        """Decoded ``KHR_draco_mesh_compression`` primitive: (attributes {name: array}, triangles)."""
        key = (mesh_i, prim_i)
        if key in self._draco:
            return self._draco[key]
        ext = prim["extensions"]["KHR_draco_mesh_compression"]
        try:
            import DracoPy
        except ImportError:
            raise MissingDependencyError("this file has Draco-compressed meshes: pip install DracoPy", self.path) from None
        data, off, n, _ = self.view_bytes(ext.get("bufferView"))
        try:
            m = DracoPy.decode(bytes(data[off:off + n]))
        except Exception as e:  # noqa: BLE001 - DracoPy raises its own types
            raise self.fail(f"mesh {mesh_i} primitive {prim_i}: cannot decode its Draco data ({e})") from None
        faces = getattr(m, "faces", None)
        if faces is None or not len(faces):
            raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco data has no triangles")
        tris = np.asarray(faces, np.int64).reshape(-1, 3)
        attrs = {}
        for name, uid in (ext.get("attributes") or {}).items():
            att = m.get_attribute_by_unique_id(int(uid))
            if att is None or att.get("data") is None:
                raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco data has no attribute {uid} ({name})")
            v = np.asarray(att["data"])
            v = v.reshape(len(v), -1)
            acc_i = (prim.get("attributes") or {}).get(name)
            if acc_i is not None:
                a, dt, nc, count = self.accessor_info(acc_i)
                if v.shape[1] != nc:
                    raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco attribute {name} has "
                                    f"{v.shape[1]} components, its accessor {nc}")
                if a.get("normalized") and dt in _NORM and v.dtype.kind in "iu":
                    v = np.maximum(v.astype(np.float64) / _NORM[dt], -1.0)
            attrs[name] = v
        nv = len(next(iter(attrs.values()))) if attrs else 0
        if "POSITION" not in attrs:
            raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco data has no POSITION attribute")
        if any(len(v) != nv for v in attrs.values()):
            raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco attributes have different vertex counts")
        if tris.size and (tris.min() < 0 or tris.max() >= nv):
            raise self.fail(f"mesh {mesh_i} primitive {prim_i}: Draco triangle index out of range for {nv} vertices")
        self._draco[key] = (attrs, tris)
        return attrs, tris
