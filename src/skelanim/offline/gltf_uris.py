"""Buffer and image URIs of an untrusted glTF file, resolved safely: relative to the asset's folder
(or a folder allowed by ``--allow-dir`` / ``$SKELANIM_ALLOW_DIRS``) only; ``data:`` URIs decoded;
buffers read with a size limit (used by :func:`.gltf_checks.check_gltf`)."""
from __future__ import annotations

import base64
import binascii
import os
import re
import urllib.parse
from pathlib import Path

from ..errors import SkelanimError
from .gltf_container import GltfFile
from .gltf_fields import _Fail, _int, _short
from .gltf_meshopt import is_fallback


MAX_FILE_BYTES = 1 << 31               # the .gltf/.glb file and each external buffer (2 GiB)
ENV_ALLOW = "SKELANIM_ALLOW_DIRS"      # extra folders URIs may point into (os.pathsep-separated)


def allowed_dirs(extra=()) -> list[Path]:
    """Folders besides the asset's own that URIs may point into: ``extra`` plus $SKELANIM_ALLOW_DIRS."""
    dirs = [Path(d) for d in extra if str(d)]
    dirs += [Path(d) for d in os.environ.get(ENV_ALLOW, "").split(os.pathsep) if d]
    return [Path(os.path.realpath(d)) for d in dirs]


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
        if uri is None and is_fallback(b):
            out.append(b"")              # EXT_meshopt_compression's fallback: no bytes, no view reads it
            continue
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
