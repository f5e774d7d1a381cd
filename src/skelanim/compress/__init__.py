"""Clip compression: dropped keyframes (Xiao et al. 2006), constant tracks, quantized quaternions."""
from .settings import CompressionSettings
from .codec import compress_clip, compress_asset
from .clip import CompressedClip
from .error import measure_error

__all__ = ["CompressionSettings", "compress_clip", "compress_asset", "CompressedClip", "measure_error"]
