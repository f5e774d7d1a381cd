"""Display textures for the importers: image bytes to RGBA pixels, and texture files named by an
asset looked up inside the asset's folder only (the same sandbox as glTF URIs,
:func:`skelanim.offline.gltf_checks.resolve_uri`: absolute paths, ``..`` escapes and symlinks
leaving the folder are refused unless the folder is allowed with ``--allow-dir`` /
``$SKELANIM_ALLOW_DIRS``)."""
from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

__all__ = ["TEXTURE_MAX", "decode_image", "find_texture_file"]

TEXTURE_MAX = 1024               # display textures are kept at most this size (pixels per side)
MAX_TEXTURE_BYTES = 256 << 20    # a texture file larger than this is not read
MAX_TEXTURE_PIXELS = 1 << 26     # nor an image with more pixels (a decompression bomb)


def decode_image(data: bytes) -> np.ndarray:
    """PNG / JPEG / ... bytes as (H, W, 4) uint8 RGBA, row 0 the image's top, shrunk to at most
    TEXTURE_MAX pixels per side. Raises ValueError (or Pillow's OSError) on a broken image."""
    from PIL import Image
    pic = Image.open(io.BytesIO(bytes(data)))
    w, h = pic.size
    if w * h > MAX_TEXTURE_PIXELS:
        raise ValueError(f"image of {w} x {h} pixels is too large")
    pic = pic.convert("RGBA")
    if max(pic.size) > TEXTURE_MAX:
        pic.thumbnail((TEXTURE_MAX, TEXTURE_MAX))
    return np.asarray(pic, np.uint8)


_ABS = re.compile(r"^([A-Za-z]:|/|//)")


def find_texture_file(names, base_dir, allow=()) -> tuple[Path | None, str]:
    """The texture file an asset names, looked up inside ``base_dir`` (or a folder of ``allow``).

    ``names`` are the candidates in order (for FBX: the relative file name, then the file name as
    written, then the absolute one). Backslashes count as folder separators. A relative name is
    taken relative to ``base_dir``; an absolute name is never opened as such, only its last part
    inside ``base_dir`` (a texture that travelled with the asset). A name whose real location
    (``..`` and symlinks resolved) leaves the folders is refused.
    Returns (path, "") or (None, why none was read)."""
    base = Path(os.path.realpath(base_dir))
    roots = [base] + [Path(os.path.realpath(a)) for a in allow]
    refused, tried = [], []
    for name in names:
        if not isinstance(name, str) or not name or "\0" in name:
            continue
        s = name.replace("\\", "/")
        cands = [Path(s).name] if _ABS.match(s) else [s, Path(s).name]
        for rel in cands:
            if not rel or rel in tried:
                continue
            tried.append(rel)
            real = Path(os.path.realpath(base / rel))
            if not any(real == r or r in real.parents for r in roots):
                refused.append(name)
                continue
            if real.is_file():
                return real, ""
    if refused:
        return None, (f"{refused[0]!r} resolves outside the asset's folder: not read "
                      f"(allow a folder with --allow-dir)")
    shown = next((n for n in names if n), "")
    return None, f"texture file {shown!r} not found in the asset's folder"
