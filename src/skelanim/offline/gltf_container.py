"""The glTF container: a GLB's header and chunks, the JSON text (UTF-8, RFC 8259, nesting depth),
and :class:`GltfFile`, the checked file the importer reads (checked by :mod:`.gltf_checks`)."""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from .gltf_fields import _Fail


MAX_JSON_DEPTH = 64
GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


@dataclass
class GltfFile:
    """A checked glTF file: ``doc`` the JSON dict, ``buffers[i]`` the bytes of buffer i (at least its
    byteLength), ``glb`` whether it came from a GLB container, ``bin`` the GLB BIN chunk or None."""
    path: Path
    doc: dict
    buffers: list = field(default_factory=list)
    glb: bool = False
    bin: bytes | None = None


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
    except ValueError as e:          # an integer of more than 4300 digits (Python's limit)
        raise _Fail("", f"JSON: a number too long to read ({str(e)[:60]})") from None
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
