"""Batched quaternion and transform kernels (x, y, z, w quaternions; column-vector matrices)."""
from .quat import (qmul, qconj, qnormalize, qrotate, quat_to_mat3, mat3_to_quat, slerp, nlerp,
                   quat_from_axis_angle, quat_from_euler, quat_to_euler, qangle, hemisphere_align)
from .transform import trs_to_mat, mat_to_trs, invert_affine

__all__ = ["qmul", "qconj", "qnormalize", "qrotate", "quat_to_mat3", "mat3_to_quat", "slerp", "nlerp",
           "quat_from_axis_angle", "quat_from_euler", "quat_to_euler", "qangle", "hemisphere_align",
           "trs_to_mat", "mat_to_trs", "invert_affine"]
