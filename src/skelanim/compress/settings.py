"""Compression settings: a validated frozen value object with documented defaults and presets."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import CompressionError

PACKINGS = ("drop_w", "smallest_three", "segment_largest", "auto")


@dataclass(frozen=True)
class CompressionSettings:
    threshold_deg: float = 0.0          # Xiao dropped-keyframe threshold on bone angles (0 keeps every frame)
    max_error_cm: float = 0.01          # object-space error budget (ACL's default precision, 0.01 cm)
    search_threshold: bool = False      # also try other Xiao thresholds and keep the smallest result
    unit_cm: float | None = None        # centimetres per unit of the clip (the error metric); None: the
                                        # asset's own (compress_asset: its meta's unit_cm), 1 in compress_clip
    shell_cm: float = 3.0               # virtual vertex distance, ACL's default
    constant_eps: float = 1e-6          # a track within this of its first value is stored once
    quat_packing: str = "auto"          # drop_w (the design's), smallest_three, segment_largest, or auto (smallest wins)
    budget_includes_keys: bool = True   # False: the budget bounds quantization on top of dropped keyframes
    refine: int = 2                     # greedy passes taking bits off single tracks (0: scale search only)
    keep_all_if_smaller: bool = True    # with threshold_deg > 0 (not searched): keep every frame when that is smaller

    def __post_init__(self):
        for name in ("threshold_deg", "constant_eps", "unit_cm", "shell_cm", "max_error_cm"):
            v = getattr(self, name)
            if v is None and name == "unit_cm":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise CompressionError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.unit_cm is not None and self.unit_cm <= 0:
            raise CompressionError(f"unit_cm must be > 0, got {self.unit_cm}")
        if self.unit_cm is not None:
            from ..units import MAX_UNIT_CM, MIN_UNIT_CM
            if not MIN_UNIT_CM <= self.unit_cm <= MAX_UNIT_CM:
                raise CompressionError(f"unit_cm must be from {MIN_UNIT_CM:g} to {MAX_UNIT_CM:g} centimetres per "
                                       f"file unit, got {self.unit_cm}")
        if self.max_error_cm <= 0:
            raise CompressionError(f"max error must be > 0 cm, got {self.max_error_cm}")
        if self.quat_packing not in PACKINGS:
            raise CompressionError(f"quat_packing must be one of {', '.join(PACKINGS)}, got {self.quat_packing!r}")

    def for_asset(self, asset) -> "CompressionSettings":
        """These settings with ``unit_cm`` the asset's own (its ``meta["unit_cm"]``, else 1) where
        it is None: a budget in centimetres holds for an asset in metres too."""
        if self.unit_cm is not None:
            return self
        from dataclasses import replace
        return replace(self, unit_cm=float((getattr(asset, "meta", None) or {}).get("unit_cm", 1.0)))

    @classmethod
    def default(cls):
        return cls()

    @classmethod
    def high_precision(cls):
        return cls(max_error_cm=0.001)

    @classmethod
    def from_cli(cls, t, max_error, unit_cm, asset):
        if unit_cm is None:
            unit_cm = float(asset.meta.get("unit_cm", 1.0))
        kw = {"unit_cm": unit_cm}
        if t is not None:
            kw["threshold_deg"] = t
            kw["budget_includes_keys"] = max_error is not None   # -t alone: the keys set the error
        if max_error is not None:
            kw["max_error_cm"] = max_error
            kw["search_threshold"] = t is None      # a budget alone: search the threshold too
        return cls(**kw)
