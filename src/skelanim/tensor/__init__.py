"""Differentiable skeletal animation on PyTorch tensors (CPU and CUDA): rotation conversions with
finite gradients at their singular points, forward kinematics level by level over the hierarchy,
and linear-blend / dual-quaternion skinning, for any leading batch shape.

PyTorch is an optional extra (``pip install torch``); ``import skelanim`` never imports it, only
``import skelanim.tensor`` does. Conventions follow skelanim's: quaternions (..., 4) as x, y, z, w;
column vectors (``p' = M @ p``); Euler angles in radians, applied as R = R[order[0]] @ R[order[1]]
@ R[order[2]] (BVH's convention; ``order`` any of the 12: XYZ ... ZYX, XYX ... ZYZ).
"""
from __future__ import annotations

try:
    import torch  # noqa: F401
except ImportError as e:          # pragma: no cover - depends on the environment
    from ..errors import MissingDependencyError
    raise MissingDependencyError("skelanim.tensor needs PyTorch: pip install torch") from e

from .rotations import (quat_to_matrix, matrix_to_quat, axis_angle_to_quat, quat_to_axis_angle,
                        axis_angle_to_matrix, matrix_to_axis_angle, sixd_to_matrix, matrix_to_sixd,
                        euler_to_matrix, matrix_to_euler, quat_to_sixd, sixd_to_quat, quat_mul,
                        quat_normalize, EULER_ORDERS)
from .kinematics import fk, fk_positions, to_matrix, skinning_matrices
from .skinning import skin_lbs, skin_dqs

__all__ = ["quat_to_matrix", "matrix_to_quat", "axis_angle_to_quat", "quat_to_axis_angle",
           "axis_angle_to_matrix", "matrix_to_axis_angle", "sixd_to_matrix", "matrix_to_sixd",
           "euler_to_matrix", "matrix_to_euler", "quat_to_sixd", "sixd_to_quat", "quat_mul",
           "quat_normalize", "EULER_ORDERS", "fk", "fk_positions", "to_matrix", "skinning_matrices",
           "skin_lbs", "skin_dqs"]
