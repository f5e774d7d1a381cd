"""Pure batched runtime operations: sampling, blending, local-to-world, bone orientation, skinning."""
from .sampling import Pose, sample_frames
from .blending import blend2, blend_weighted, blend_layers, OVERRIDE, ADDITIVE
from .local_to_world import local_to_world, pose_to_world
from .orient import orient_bones
from .skinning import skinning_matrices, skin_lbs, skin_dqs, skin_mesh

__all__ = ["Pose", "sample_frames", "blend2", "blend_weighted", "blend_layers", "OVERRIDE", "ADDITIVE", "local_to_world", "pose_to_world",
           "orient_bones", "skinning_matrices", "skin_lbs", "skin_dqs", "skin_mesh"]
