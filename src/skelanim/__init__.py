"""skelanim: skeletal animation for Python.

Convert FBX / glTF / BVH characters into ``.spu`` packages, sample and blend clips for crowds of
characters, skin them on the CPU or the GPU, compress clips, and render the result.

The names below are imported on first use (PEP 562), so ``import skelanim`` and a command such
as ``skelanim info`` load only the modules they need.
"""
__version__ = "0.1.0"      # first: skelanim._jit keys its kernel cache on it

from ._lazy import lazy_names
from .errors import SkelanimError

# public name -> the module that defines it
_LAZY = {
    "Skeleton": ".skeleton", "Clip": ".clip", "ClipBank": ".clip", "Asset": ".asset", "Mesh": ".asset",
    "Skin": ".asset", "load": ".io",
    "Animator": ".playback", "Crowd": ".playback", "TimeController": ".playback", "LoopMode": ".playback",
    "Pose": ".runtime", "blend2": ".runtime", "blend_weighted": ".runtime", "local_to_world": ".runtime",
    "pose_to_world": ".runtime", "orient_bones": ".runtime", "skinning_matrices": ".runtime",
    "skin_lbs": ".runtime", "skin_dqs": ".runtime",
    "set_threads": ".threads", "get_threads": ".threads",
    "set_thread_wait": ".threads", "thread_wait": ".threads", "wait_for_kernels": ".warmup",
}

__all__ = ["SkelanimError", "Skeleton", "Clip", "ClipBank", "Asset", "Mesh", "Skin", "load",
           "Animator", "Crowd", "TimeController", "LoopMode", "Pose", "blend2", "blend_weighted",
           "local_to_world", "pose_to_world", "orient_bones", "skinning_matrices", "skin_lbs", "skin_dqs",
           "set_threads", "get_threads", "set_thread_wait", "thread_wait", "wait_for_kernels"]

__getattr__, __dir__ = lazy_names(__name__, _LAZY, __all__, subpackages=True)   # a subpackage too: skelanim.runtime
