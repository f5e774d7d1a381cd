"""skelanim: skeletal animation for Python.

Convert FBX / glTF / BVH characters into ``.spu`` packages, sample and blend clips for crowds of
characters, skin them on the CPU or the GPU, compress clips, and render the result.
"""
__version__ = "0.1.0"      # first: skelanim._jit keys its kernel cache on it

from .errors import SkelanimError
from .skeleton import Skeleton
from .clip import Clip, ClipBank
from .asset import Asset, Mesh, Skin
from .io import load
from .playback import Animator, Crowd, TimeController, LoopMode
from .runtime import (Pose, blend2, blend_weighted, local_to_world, pose_to_world, orient_bones,
                      skinning_matrices, skin_lbs, skin_dqs)

from .threads import set_threads, get_threads

__all__ = ["SkelanimError", "Skeleton", "Clip", "ClipBank", "Asset", "Mesh", "Skin", "load",
           "Animator", "Crowd", "TimeController", "LoopMode", "Pose", "blend2", "blend_weighted",
           "local_to_world", "pose_to_world", "orient_bones", "skinning_matrices", "skin_lbs", "skin_dqs",
           "set_threads", "get_threads"]
