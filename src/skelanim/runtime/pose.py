"""The pose: local joint transforms of N characters, what sampling, blending and layers produce."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Pose(NamedTuple):
    """Local joint transforms of N characters: T (N,J,3), R (N,J,4), S (N,J,3)."""
    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray

    @property
    def shape(self):
        return self.translations.shape[:2]

    def take(self, idx) -> "Pose":
        """The characters ``idx`` (an index, slice or mask over N) of this pose."""
        return Pose(self.translations[idx], self.rotations[idx], self.scales[idx])
