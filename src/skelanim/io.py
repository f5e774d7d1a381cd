"""Load any supported input into an :class:`~skelanim.asset.Asset`: builtin, .bvh, .gltf/.glb, .fbx,
.spu, choosing the importer by suffix. (Input checks and atomic writes live in :mod:`skelanim.files`.)
"""
from __future__ import annotations

from pathlib import Path

from .errors import SkelanimError, FormatError, ImporterError, UsageError
from .files import check_input

SUFFIXES = (".bvh", ".gltf", ".glb", ".fbx", ".spu")


def load(source=None, fps: float | None = None, clips=None, end_sites: bool = False):
    """Load ``source`` (None or "builtin" for the built-in character).

    ``fps`` resamples every clip at that rate, whatever the format (glTF samples its curves at it;
    FBX, BVH, packages and the built-in character resample their keys with
    :func:`skelanim.resample.resample_clip`): keys every 1/fps and a last key at the clip's end
    (:func:`skelanim.resample.resample_times`); ``clips`` keeps only the named clips;
    ``end_sites=True`` (BVH only) adds the End Sites as joints.
    """
    import os
    if isinstance(source, bytes):
        source = os.fsdecode(source)
    if source is not None and not isinstance(source, (str, os.PathLike)):
        raise UsageError(f"load: expected a file path, 'builtin' or None, got {type(source).__name__}")
    if fps is not None:
        import math
        import numbers
        # numbers.Real: NumPy scalars too (np.float32(30)); not bool, not a string
        if isinstance(fps, bool) or not (isinstance(fps, numbers.Real) and math.isfinite(fps) and fps > 0):
            raise UsageError(f"frame rate {fps!r} is not a positive number", source)
        fps = float(fps)
    if isinstance(clips, (str, int)):           # one clip: clips="Walk" (not the clips 'W', 'a', 'l', 'k')
        clips = [clips]
    if end_sites and (source is None or Path(str(source)).suffix.lower() != ".bvh"):
        raise SkelanimError("end_sites=True applies to BVH files only", source)
    resampled = False
    if source is None or str(source) == "builtin":
        from .builtin import character
        asset = character()
    else:
        path = Path(source)
        st = check_input(path)
        ext = path.suffix.lower()
        if st.st_size == 0 and ext in SUFFIXES:        # said as such, not as each parser's first complaint
            raise FormatError("empty file (0 bytes)", path)
        try:
            if ext == ".bvh":
                from .offline.bvh import load_bvh
                asset = load_bvh(path, fps=fps, end_sites=end_sites)
                resampled = True
            elif ext in (".gltf", ".glb"):
                from .offline.gltf import load_gltf
                asset = load_gltf(path, fps=fps)
                resampled = True
            elif ext == ".fbx":
                from .offline.fbx import load_fbx
                asset = load_fbx(path, fps=fps)
                resampled = True
            elif ext == ".spu":
                from .package.assets import load_package
                asset = load_package(path)
            else:
                what = f"unsupported file type {ext!r}" if ext else "no file suffix to tell its format by"
                raise FormatError(f"{what} (supported: builtin, {', '.join(SUFFIXES)})", path)
        except (FormatError, ImporterError) as e:      # said as the format it is, when it is another one
            from .files import wrong_suffix
            other = wrong_suffix(path, same=(".gltf", ".glb") if ext in (".gltf", ".glb") else ())
            if other is not None:
                raise FormatError(other, path) from None
            raise e.with_path(path)
        except SkelanimError as e:
            raise e.with_path(path)
        except (MemoryError, RecursionError) as e:
            raise ImporterError(f"could not import: {type(e).__name__}", path) from e
    if fps is not None and not resampled:          # builtin and packages: resample the keys
        from .asset import Asset
        from .resample import resample_clip
        asset = Asset(asset.skeleton, [resample_clip(c, fps) for c in asset.clips], asset.meshes, asset.skins,
                      asset.source, dict(asset.meta), user_chunks=list(asset.user_chunks), tracks=dict(asset.tracks),
                      origin=asset.origin)
    if clips:
        from .asset import Asset
        keep = [asset.clip(n) for n in clips]
        asset = Asset(asset.skeleton, keep, asset.meshes, asset.skins, asset.source, dict(asset.meta),
                      user_chunks=list(asset.user_chunks), origin=asset.origin,
                      tracks={c.name: asset.tracks[c.name] for c in keep if c.name in asset.tracks})
    return asset
