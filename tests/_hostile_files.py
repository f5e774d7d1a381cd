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
    if data is not None and isinstance(doc.get("buffers"), list) and doc["buffers"] \
            and isinstance(doc["buffers"][0], dict) and "uri" not in doc["buffers"][0]:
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


# ---------------------------------------------------------------------------------------- mutators
# Shared by tests/test_fuzz.py (driven by hypothesis) and tools/fuzz.py (driven by random.Random).
INTERESTING = [-1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 16, 100, 255, 256, 65535, 2 ** 31 - 1, 2 ** 31, 2 ** 32,
               2 ** 53, 2 ** 64, -2 ** 31, 0.5, 1.5, -0.0, 1e308, -1e308, "x", "", "0", "LINEAR", "STEP",
               "CUBICSPLINE", "rotation", "weights", "translation", "SCALAR", "VEC3", "VEC4", "MAT4", 5120,
               5121, 5122, 5123, 5125, 5126, None, True, False, [], {}, [0], [0, 0], [1, 0], [0, 1, 2],
               [0, 0, 0, 0], [1, 1, 1], {"a": 1}, "data:,", "../x.bin", "/etc/hostname", "x.bin"]


def json_pointers(doc, prefix=""):
    """Every JSON pointer in ``doc`` (containers and leaves)."""
    out = []
    if isinstance(doc, dict):
        items = doc.items()
    elif isinstance(doc, list):
        items = enumerate(doc)
    else:
        return out
    for k, v in items:
        p = f"{prefix}/{k}"
        if isinstance(v, str) and v.startswith("data:") and len(v) > 100:
            continue                       # keep embedded buffers intact: mutate the structure
        out.append(p)
        out += json_pointers(v, p)
    return out


def _get(doc, pointer):
    cur = doc
    for k in pointer.split("/")[1:]:
        cur = cur[int(k)] if isinstance(cur, list) else cur[k]
    return cur


def mutate_json(doc, rnd, n=None):
    """1..3 structure-aware edits of a glTF dict (in a copy): a value replaced by an interesting one
    or by a number near it, a key deleted, a list element duplicated, two values swapped."""
    doc = copy.deepcopy(doc)
    for _ in range(n or rnd.randint(1, 3)):
        ptrs = json_pointers(doc)
        if not ptrs:
            break
        p = rnd.choice(ptrs)
        op = rnd.random()
        try:
            cur = _get(doc, p)
            if op < 0.55:
                if isinstance(cur, (int, float)) and not isinstance(cur, bool) and rnd.random() < 0.5:
                    v = rnd.choice([cur + 1, cur - 1, cur * 2, -cur, cur + 4, cur * 1000, float(cur) + 0.5])
                else:
                    v = copy.deepcopy(rnd.choice(INTERESTING))
                set_ptr(doc, p, v)
            elif op < 0.75:
                set_ptr(doc, p, delete=True)
            elif op < 0.9:
                parent = _get(doc, p.rsplit("/", 1)[0]) if p.count("/") > 1 else doc
                if isinstance(parent, list):
                    parent.append(copy.deepcopy(cur))
                else:
                    set_ptr(doc, p, [copy.deepcopy(cur)] if rnd.random() < 0.5 else {"x": copy.deepcopy(cur)})
            else:
                q = rnd.choice(ptrs)
                other = copy.deepcopy(_get(doc, q))
                if not (q.startswith(p) or p.startswith(q)):
                    set_ptr(doc, q, copy.deepcopy(cur))
                    set_ptr(doc, p, other)
        except (KeyError, IndexError, TypeError, ValueError):
            pass
    return doc


def mutate_bytes(data: bytes, rnd, hot=64, keep_length=False) -> bytes:
    """Byte-level edits weighted toward the first ``hot`` bytes (headers): set, flip, insert,
    delete, truncate, or a u32 set to an interesting value (``keep_length``: in place only)."""
    b = bytearray(data)
    for _ in range(rnd.randint(1, 4)):
        if not b:
            break
        i = rnd.randrange(min(hot, len(b))) if rnd.random() < 0.6 else rnd.randrange(len(b))
        op = rnd.random() * (0.7 if keep_length else 1.0)
        if op < 0.35:
            b[i] = rnd.randrange(256)
        elif op < 0.5:
            b[i] ^= 1 << rnd.randrange(8)
        elif op < 0.7 and i + 4 <= len(b):
            v = rnd.choice([0, 1, 2, 3, 4, 0xFF, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFF0, 0xFFFFFFFF,
                            len(b), len(b) + 1, len(b) - 1, len(b) * 2])
            struct.pack_into("<I", b, i, v & 0xFFFFFFFF)
        elif op < 0.8:
            del b[i:i + rnd.randint(1, 16)]
        elif op < 0.9:
            b[i:i] = bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 8)))
        else:
            del b[rnd.randrange(len(b)):]
    return bytes(b)


BVH_WORDS = ["{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "HIERARCHY",
             "Frames:", "Frame", "Time:", "0", "-1", "1", "3", "6", "7", "100", "1000000", "1e308", "nan", "inf",
             "-0", "0.0333", "Xrotation", "Yrotation", "Zrotation", "Xposition", "Zposition", "x", "\n", ""]


def mutate_bvh(text: str, rnd) -> str:
    """Token edits of a BVH text: replace, delete or duplicate tokens and lines."""
    lines = text.split("\n")
    for _ in range(rnd.randint(1, 4)):
        if not lines:
            break
        k = rnd.randrange(len(lines))
        toks = lines[k].split(" ")
        op = rnd.random()
        if op < 0.5 and toks:
            toks[rnd.randrange(len(toks))] = rnd.choice(BVH_WORDS)
            lines[k] = " ".join(toks)
        elif op < 0.65:
            del lines[k]
        elif op < 0.8:
            lines.insert(k, lines[k])
        elif op < 0.9 and toks:
            del toks[rnd.randrange(len(toks))]
            lines[k] = " ".join(toks)
        else:
            lines.insert(k, " ".join(rnd.choice(BVH_WORDS) for _ in range(rnd.randint(1, 6))))
    return "\n".join(lines)


def fix_spu_crcs(data: bytes) -> bytes:
    """Recompute the TOC and payload CRC-32s of a (mutated) .spu so that the checks behind them run."""
    import zlib
    b = bytearray(data)
    if len(b) < 32:
        return data
    count, toc_len = struct.unpack_from("<I", b, 12)[0], struct.unpack_from("<I", b, 24)[0]
    pos = 32
    for _ in range(min(count, 10000)):
        if pos + 32 > 32 + toc_len or pos + 32 > len(b):
            break
        t, nlen, off, length, crc, flags = struct.unpack_from("<4sIQQII", b, pos)
        if off + length <= len(b):
            struct.pack_into("<I", b, pos + 24, zlib.crc32(bytes(b[off:off + length])) & 0xFFFFFFFF)
        pos += 32 + nlen + (-nlen) % 8
    if 32 + toc_len <= len(b):
        struct.pack_into("<I", b, 28, zlib.crc32(bytes(b[32:32 + toc_len])) & 0xFFFFFFFF)
    return bytes(b)


def mutate_spu(data: bytes, rnd):
    """(mutated bytes, must_fail): header/TOC or payload edits; with the CRCs fixed up afterwards
    (structure checks run) or not (then a changed CRC-covered byte must be refused)."""
    b = bytearray(data)
    toc_end = 32 + struct.unpack_from("<I", b, 24)[0] if len(b) >= 32 else 0
    keep = rnd.random() < 0.8                # mostly in place: the file-length check would stop the rest
    if rnd.random() < 0.4:
        m = mutate_bytes(bytes(b), rnd, hot=max(toc_end, 32), keep_length=keep)
    else:                                    # inside a payload: its JSON header or its arrays
        i = rnd.randrange(toc_end, len(b)) if len(b) > toc_end else 0
        m = bytes(b[:i]) + mutate_bytes(bytes(b[i:]), rnd, hot=64, keep_length=keep)
    if rnd.random() < 0.8:
        return fix_spu_crcs(m), False
    return m, False                          # may hit padding (not covered by a CRC): not must_fail
