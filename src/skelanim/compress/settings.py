"""Compression settings: a validated frozen value object with documented defaults and presets."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import CompressionError


@dataclass(frozen=True)
class CompressionSettings:
    threshold_deg: float = 0.0       # Xiao dropped-keyframe threshold on bone angles (0 keeps every frame)
    constant_eps: float = 1e-5       # a track within this of its first value (file units / quaternion) is constant
    bits: int = 16                   # quantization bits per component of animated tracks (range-reduced)
    max_error_cm: float | None = None  # error budget: search threshold and bits to stay under it
    unit_cm: float = 1.0             # centimetres per file unit (for the error metric)
    shell_cm: float = 3.0            # virtual vertex distance, ACL's default
    quat_packing: str = "smallest_three"  # or "drop_w" (the design's: x, y, z kept, w rebuilt)

    def __post_init__(self):
        for name in ("threshold_deg", "constant_eps", "unit_cm", "shell_cm"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise CompressionError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.unit_cm <= 0:
            raise CompressionError(f"unit_cm must be > 0, got {self.unit_cm}")
        if not 4 <= int(self.bits) <= 16:
            raise CompressionError(f"bits must be in 4..16, got {self.bits}")
        if self.quat_packing not in ("smallest_three", "drop_w"):
            raise CompressionError(f"quat_packing must be smallest_three or drop_w, got {self.quat_packing!r}")
        if self.max_error_cm is not None and (not math.isfinite(self.max_error_cm) or self.max_error_cm <= 0):
            raise CompressionError(f"max error must be a finite number > 0 (cm), got {self.max_error_cm}")

    @classmethod
    def default(cls):
        return cls()

    @classmethod
    def lossless(cls):
        return cls(threshold_deg=0.0, constant_eps=0.0, bits=16)

    @classmethod
    def from_cli(cls, t, max_error, unit_cm, asset):
        if unit_cm is None:
            unit_cm = float(asset.meta.get("unit_cm", 1.0))
        return cls(threshold_deg=0.0 if t is None else t, max_error_cm=max_error, unit_cm=unit_cm)
