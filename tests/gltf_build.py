"""A tiny glTF 2.0 writer for tests: accessors from NumPy arrays, nodes, meshes, skins, animations,
saved as .gltf + .bin or as .glb (written from the spec's layout, §4.4)."""
from __future__ import annotations

import json
import struct

import numpy as np

_CT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class GltfBuilder:
    def __init__(self):
        self.doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}], "nodes": [],
                    "meshes": [], "skins": [], "animations": [], "accessors": [], "bufferViews": [],
                    "buffers": []}
        self.blob = bytearray()

    def view(self, data: bytes) -> int:
        self.blob.extend(b"\0" * ((-len(self.blob)) % 4))
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)})
        self.blob.extend(data)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, arr, ctype=5126, normalized=False, sparse=None) -> int:
        """Accessor of ``arr`` (count, components) or (count,); ``sparse=(indices, values)`` makes a
        zero-based sparse accessor (no buffer view) with those substitutions."""
        a = np.asarray(arr)
        a = a.reshape(len(a), -1)
        acc = {"componentType": ctype, "count": len(a), "type": _TYPE[a.shape[1]]}
        if sparse is None:
            acc["bufferView"] = self.view(np.ascontiguousarray(a, _CT[ctype]).tobytes())
        else:
            idx, val = sparse
            acc["sparse"] = {"count": len(idx),
                             "indices": {"bufferView": self.view(np.asarray(idx, np.uint16).tobytes()),
                                         "componentType": 5123},
                             "values": {"bufferView": self.view(np.asarray(val, _CT[ctype]).tobytes())}}
        if normalized:
            acc["normalized"] = True
        if ctype == 5126 and len(a):
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def node(self, parent=None, root=True, **kw) -> int:
        self.doc["nodes"].append({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in kw.items()})
        i = len(self.doc["nodes"]) - 1
        if parent is not None:
            self.doc["nodes"][parent].setdefault("children", []).append(i)
        elif root:
            self.doc["scenes"][0]["nodes"].append(i)
        return i

    def mesh(self, primitives, **kw) -> int:
        self.doc["meshes"].append({"primitives": primitives, **kw})
        return len(self.doc["meshes"]) - 1

    def skin(self, joints, ibm=None) -> int:
        s = {"joints": list(joints)}
        if ibm is not None:
            s["inverseBindMatrices"] = self.accessor(np.asarray(ibm, np.float32).transpose(0, 2, 1).reshape(-1, 16))
        self.doc["skins"].append(s)
        return len(self.doc["skins"]) - 1

    def animation(self, name, channels) -> int:
        """``channels``: (node, path, times, values, interpolation); CUBICSPLINE values are
        (n, 3, C) (in-tangent, value, out-tangent)."""
        samplers, chans = [], []
        for node, path, times, values, interp in channels:
            v = np.asarray(values, np.float32)
            v = v.reshape(-1, 1) if path == "weights" else v.reshape(-1, v.shape[-1])
            samplers.append({"input": self.accessor(np.asarray(times, np.float32)), "output": self.accessor(v),
                             "interpolation": interp})
            chans.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})
        self.doc["animations"].append({"name": name, "samplers": samplers, "channels": chans})
        return len(self.doc["animations"]) - 1

    def save(self, path, glb=False):
        path = str(path)
        doc = json.loads(json.dumps(self.doc))
        for k in ("skins", "animations", "meshes"):
            if not doc[k]:
                del doc[k]
        if glb:
            doc["buffers"] = [{"byteLength": len(self.blob)}]
            js = json.dumps(doc).encode()
            js += b" " * ((-len(js)) % 4)
            bn = bytes(self.blob) + b"\0" * ((-len(self.blob)) % 4)
            total = 12 + 8 + len(js) + 8 + len(bn)
            out = struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js \
                + struct.pack("<II", len(bn), 0x004E4942) + bn
            with open(path, "wb") as f:
                f.write(out)
        else:
            binname = path.rsplit("/", 1)[-1].rsplit(".", 1)[0] + ".bin"
            doc["buffers"] = [{"uri": binname, "byteLength": len(self.blob)}]
            with open(path.rsplit("/", 1)[0] + "/" + binname, "wb") as f:
                f.write(bytes(self.blob))
            with open(path, "w") as f:
                json.dump(doc, f)
        return path
