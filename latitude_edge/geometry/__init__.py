"""Rigid-body geometry with stated conventions.

All functions take and return ``torch.Tensor`` with arbitrary leading batch dimensions and are
differentiable. Rotation matrices act on column vectors (``p_world = R @ p_body``).

- :mod:`.so3`: SO(3) exp/log (axis-angle vectors, radians).
- :mod:`.se3`: SE(3) exp/log with twists ordered ``(v, w)`` (translation part first, as pypose),
  4x4 and 3x4 helpers, and the left update ``T = exp(xi) @ T0``.
- :mod:`.rotations`: unit quaternions ``(w, x, y, z)`` and 3-2-1 Euler angles ``(roll, pitch, yaw)``
  with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from .so3 import hat, vee, so3_exp, so3_log, so3_left_jacobian, so3_left_jacobian_inv
from .se3 import se3_exp, se3_log, to_homogeneous, left_update, invert_pose, geodesic_angle
from .rotations import (
    quat_to_matrix,
    matrix_to_quat,
    euler321_to_matrix,
    matrix_to_euler321,
    quat_normalize,
    quat_mean,
)

__all__ = [
    "hat", "vee", "so3_exp", "so3_log", "so3_left_jacobian", "so3_left_jacobian_inv",
    "se3_exp", "se3_log", "to_homogeneous", "left_update", "invert_pose", "geodesic_angle",
    "quat_to_matrix", "matrix_to_quat", "euler321_to_matrix", "matrix_to_euler321",
    "quat_normalize", "quat_mean",
]
