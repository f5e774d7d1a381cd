"""Pure batched runtime operations: sampling, blending, local-to-world, bone orientation, skinning.

The names are imported on first use (PEP 562): ``from skelanim.runtime import _kernels`` (as
``skelanim.clip`` does) loads neither blending nor skinning.
"""
# the function shares its submodule's name: bound now, or importing the submodule would shadow it
from .local_to_world import local_to_world, pose_to_world
from .._lazy import lazy_names

_LAZY = {"Pose": ".pose", "sample_frames": ".sampling",
         "blend2": ".blending", "blend_weighted": ".blending", "blend_layers": ".blending",
         "OVERRIDE": ".blending", "ADDITIVE": ".blending",
         "orient_bones": ".orient",
         "skinning_matrices": ".skinning", "skin_lbs": ".skinning", "skin_dqs": ".skinning", "skin_mesh": ".skinning"}

__all__ = ["Pose", "sample_frames", "blend2", "blend_weighted", "blend_layers", "OVERRIDE", "ADDITIVE", "local_to_world", "pose_to_world",
           "orient_bones", "skinning_matrices", "skin_lbs", "skin_dqs", "skin_mesh"]

__getattr__, __dir__ = lazy_names(__name__, _LAZY, __all__)
