"""Clip compression: dropped keyframes (Xiao et al. 2006), constant tracks, quantized quaternions.

The names are imported on first use (PEP 562): ``skelanim.compress.layout`` (the CLPZ header and
sections, NumPy only) loads without the codec and its Numba kernels.
"""
_LAZY = {"CompressionSettings": ".settings", "compress_clip": ".codec", "compress_asset": ".codec",
         "CompressedClip": ".clip", "measure_error": ".error"}

__all__ = ["CompressionSettings", "compress_clip", "compress_asset", "CompressedClip", "measure_error"]


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module
    value = getattr(import_module(mod, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
