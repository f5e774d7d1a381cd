"""What one update of an Animator, a Crowd or a LayerStack gives: poses, matrices, root, morph weights."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime import Pose


@dataclass
class Frame:
    pose: Pose              # (N, J) local TRS
    world: np.ndarray       # (N, J, 4, 4)
    skinning: np.ndarray    # (N, J, 4, 4) = world @ inverse bind
    bones: np.ndarray | None  # (N, J, 4, 4) pyramid transforms, or None when not asked
    root: np.ndarray | None = None   # (N, 4, 4) each character's world transform (root motion), if any
    morph_weights: np.ndarray | None = None   # (N, W) morph target weights (blended like the joints), or None
