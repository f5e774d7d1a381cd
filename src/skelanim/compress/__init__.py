"""Clip compression: dropped keyframes (Xiao et al. 2006), constant tracks, quantized quaternions.

The names are imported on first use (PEP 562): ``skelanim.compress.layout`` (the CLPZ header and
sections, NumPy only) loads without the codec and its Numba kernels.
"""
from .._lazy import lazy_names

_LAZY = {"CompressionSettings": ".settings", "compress_clip": ".codec", "compress_asset": ".codec",
         "CompressedClip": ".clip", "measure_error": ".error"}

__all__ = ["CompressionSettings", "compress_clip", "compress_asset", "CompressedClip", "measure_error"]

__getattr__, __dir__ = lazy_names(__name__, _LAZY, __all__)
