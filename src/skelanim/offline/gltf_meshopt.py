"""EXT_meshopt_compression (gltfpack ``-c`` / ``-cc``, meshoptimizer's codecs) for the checked glTF
reader: every compressed bufferView is decoded (:mod:`skelanim.offline.meshopt`) before the document
is checked, and then reads as an ordinary view of a buffer holding its decoded bytes, so accessors,
sparse data, animation samplers and skins need nothing of their own. A buffer marked ``fallback``
(the uncompressed copy, usually left out of the file) holds no bytes: a view that is not compressed
may not use it.

Checked before anything is decoded: the source range inside its buffer, ``mode`` and ``filter``
among the spec's values, ``count`` and ``byteStride`` whole numbers whose product is the view's
``byteLength`` (what the decoded view holds), and the total of all decoded views at most
``MAX_DECODED_BYTES``.
"""
from __future__ import annotations

from .gltf_fields import _Fail, _int

EXT = "EXT_meshopt_compression"
MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")
MAX_DECODED_BYTES = 1 << 31      # the decoded views of one file together (2 GiB, the file limit)


def is_fallback(buf) -> bool:
    """Whether a buffer is the extension's uncompressed fallback (may have no bytes)."""
    ext = buf.get("extensions") if isinstance(buf, dict) else None
    e = ext.get(EXT) if isinstance(ext, dict) else None
    return isinstance(e, dict) and e.get("fallback") is True


def decode_views(doc, buffers) -> None:
    """Decode every bufferView compressed with EXT_meshopt_compression, in place: the view then
    points at a new buffer (appended to ``doc["buffers"]`` and ``buffers``) holding its decoded
    bytes, at offset 0. Raises _Fail naming the view on any inconsistency or corrupt data."""
    views = doc.get("bufferViews")
    if not isinstance(views, list):
        return
    todo = [(i, v) for i, v in enumerate(views) if isinstance(v, dict) and isinstance(v.get("extensions"), dict)
            and EXT in v["extensions"]]
    if not todo:
        return
    from .meshopt import MeshoptError, decode_buffer_view
    nbuf = len(doc.get("buffers", []))
    total = 0
    for i, v in todo:
        p = f"/bufferViews/{i}/extensions/{EXT}"
        e = v["extensions"][EXT]
        if not isinstance(e, dict):
            raise _Fail(p, "must be an object")
        b = _int(e, "buffer", p, required=True, minimum=0)
        if b >= nbuf:
            raise _Fail(f"{p}/buffer", f"index {b} out of range: the file has {nbuf} buffers")
        if is_fallback(doc["buffers"][b]):
            raise _Fail(f"{p}/buffer", f"buffer {b} is the fallback (it holds no compressed data)")
        off = _int(e, "byteOffset", p, default=0, minimum=0)
        n = _int(e, "byteLength", p, required=True, minimum=1)
        stride = _int(e, "byteStride", p, required=True, minimum=1, maximum=256)
        count = _int(e, "count", p, required=True, minimum=1)
        mode, filt = e.get("mode"), e.get("filter", "NONE")
        if mode not in MODES:
            raise _Fail(f"{p}/mode", f"must be one of {', '.join(MODES)}, got {mode!r:.40}")
        if filt not in FILTERS:
            raise _Fail(f"{p}/filter", f"must be one of {', '.join(FILTERS)}, got {filt!r:.40}")
        src = buffers[b]
        if off + n > len(src):
            raise _Fail(p, f"compressed bytes [{off}, {off + n}) lie outside buffer {b} ({len(src)} bytes)")
        want = _int(v, "byteLength", f"/bufferViews/{i}", required=True, minimum=1)
        if count * stride != want:
            raise _Fail(p, f"count {count} x byteStride {stride} = {count * stride} bytes, but the view's "
                           f"byteLength is {want}")
        total += want
        if total > MAX_DECODED_BYTES:
            raise _Fail(p, f"the decoded views would hold more than {MAX_DECODED_BYTES >> 20} MiB")
        raw = memoryview(src)[off:off + n]
        if mode == "ATTRIBUTES" and raw[0] != 0xA0:   # EXT_meshopt_compression: the vertex codec's version 0
            raise _Fail(p, f"compressed data is corrupt (attribute header {raw[0]:#04x}: "
                           f"EXT_meshopt_compression allows version 0, 0xa0)")
        try:
            data = decode_buffer_view(raw, count, stride, mode, filt)
        except MeshoptError as err:
            raise _Fail(p, f"compressed data is corrupt ({err})") from None
        if len(data) != want:                       # (the decoder's contract)
            raise _Fail(p, f"decoded {len(data)} bytes, expected {want}")
        doc["buffers"].append({"byteLength": want})
        buffers.append(data)
        v["buffer"] = len(doc["buffers"]) - 1
        v["byteOffset"] = 0
        del v["extensions"][EXT]
