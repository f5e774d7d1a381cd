"""Small synthetic files for the hostile-input tests (test_hostile.py, test_fuzz.py, tools/fuzz.py):
a valid skinned glTF (2 joints, 1 triangle, 1 rotation clip) as dict + BIN bytes, writers for .gltf
(data: URI or external .bin) and .glb, a small BVH, JSON-pointer edits."""
from __future__ import annotations

import base64
import copy
import json
import struct

import numpy as np


def tiny_gltf():
    """(doc, bin): a valid glTF 2.0 document whose single buffer is ``bin``."""
    parts, views = [], []

    def add(arr):
        off = sum(len(p) for p in parts)
        b = np.ascontiguousarray(arr).tobytes()
        b += b"\0" * ((-len(b)) % 4)
        parts.append(b)
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(np.ascontiguousarray(arr).tobytes())})
        return len(views) - 1

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    idx = np.array([0, 1, 2], np.uint16)
    joints = np.array([[0, 1, 0, 0]] * 3, np.uint8)
    weights = np.array([[0.5, 0.5, 0, 0]] * 3, np.float32)
    ibm = np.stack([np.eye(4, dtype=np.float32)] * 2)
    ibm[1, 3, 1] = -1.0            # column-major storage: translation (0, -1, 0) in elements 12..14
    times = np.array([0.0, 0.5, 1.0], np.float32)
    rots = np.array([[0, 0, 0, 1], [0, 0, 0.3826834, 0.9238795], [0, 0, 0.7071068, 0.7071068]], np.float32)
    acc = [
        {"bufferView": add(pos), "componentType": 5126, "count": 3, "type": "VEC3",
         "min": [0, 0, 0], "max": [1, 1, 0]},
        {"bufferView": add(idx), "componentType": 5123, "count": 3, "type": "SCALAR"},
        {"bufferView": add(joints), "componentType": 5121, "count": 3, "type": "VEC4"},
        {"bufferView": add(weights), "componentType": 5126, "count": 3, "type": "VEC4"},
        {"bufferView": add(ibm), "componentType": 5126, "count": 2, "type": "MAT4"},
        {"bufferView": add(times), "componentType": 5126, "count": 3, "type": "SCALAR", "min": [0], "max": [1]},
        {"bufferView": add(rots), "componentType": 5126, "count": 3, "type": "VEC4"},
    ]
    data = b"".join(parts)
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0, 2]}],
        "nodes": [{"name": "root", "children": [1]},
                  {"name": "tip", "translation": [0, 1, 0]},
                  {"name": "body", "mesh": 0, "skin": 0}],
        "meshes": [{"name": "tri", "primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3},
                                                   "indices": 1}]}],
        "skins": [{"joints": [0, 1], "inverseBindMatrices": 4}],
        "animations": [{"name": "bend", "samplers": [{"input": 5, "output": 6, "interpolation": "LINEAR"}],
                        "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}]}],
        "accessors": acc,
        "bufferViews": views,
        "buffers": [{"byteLength": len(data)}],
    }
    return doc, data


def gltf_bytes(doc, data=None) -> bytes:
    """.gltf JSON text with ``data`` embedded as a data: URI in buffer 0 (unless it has a uri)."""
    doc = copy.deepcopy(doc)
    if data is not None and doc.get("buffers") and isinstance(doc["buffers"][0], dict) \
            and "uri" not in doc["buffers"][0]:
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(data).decode()
    return json.dumps(doc).encode()


def glb_bytes(doc, data: bytes, version=2) -> bytes:
    j = json.dumps(doc).encode()
    j += b" " * ((-len(j)) % 4)
    b = data + b"\0" * ((-len(data)) % 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j + struct.pack("<II", len(b), 0x004E4942) + b
    return struct.pack("<4sII", b"glTF", version, 12 + len(body)) + body


def set_ptr(doc, pointer, value=None, delete=False):
    """Set (or delete) the value at JSON pointer ``pointer`` of ``doc`` in place; returns doc."""
    keys = [k for k in pointer.split("/")[1:]]
    cur = doc
    for k in keys[:-1]:
        cur = cur[int(k)] if isinstance(cur, list) else cur[k]
    last = keys[-1]
    if isinstance(cur, list):
        last = int(last)
    if delete:
        del cur[last]
    else:
        cur[last] = value
    return doc


def tiny_bvh(channels="3 Zrotation Xrotation Yrotation", frames=3) -> str:
    rows = "\n".join(" ".join(["0 0 0"] + ["%d 0 0" % (10 * f)] * 2) for f in range(frames))
    return f"""HIERARCHY
ROOT hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT knee
  {{
    OFFSET 0 -1 0
    CHANNELS {channels}
    End Site
    {{
      OFFSET 0 -1 0
    }}
  }}
}}
MOTION
Frames: {frames}
Frame Time: 0.0333333
{rows}
"""
