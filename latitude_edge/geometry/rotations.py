"""Unit quaternions and 3-2-1 Euler angles.

- Quaternions are ``(w, x, y, z)``, Hamilton convention, rotating column vectors:
  ``R(q) p = q * p * q^-1``. ``q`` and ``-q`` are the same rotation; :func:`matrix_to_quat`
  returns the one with ``w >= 0``.
- 3-2-1 Euler angles ``(roll, pitch, yaw)`` in radians (the MAVLink order of
  VISION_POSITION_ESTIMATE fields): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, mapping body to the
  reference frame (e.g. body FRD -> local NED). Pitch lies in [-pi/2, pi/2].
"""

from __future__ import annotations

import torch


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion (..., 4) with ``w >= 0``."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternion (..., 4) ``(w, x, y, z)`` (normalised here) -> rotation (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(r: torch.Tensor) -> torch.Tensor:
    """Rotation (..., 3, 3) -> unit quaternion (..., 4) ``(w, x, y, z)`` with ``w >= 0``.

    Uses the numerically safest of the four Shepperd branches per matrix.
    """
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
            torch.stack([r[..., 2, 1] - r[..., 1, 2], 1 + m00 - m11 - m22, r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
            torch.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0], 1 - m00 + m11 - m22, r[..., 1, 2] + r[..., 2, 1]], -1),
            torch.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # (..., 4 branches, 4); branch b has 4 q_b^2 in position b.
    diag = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = diag.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    return quat_normalize(q)


def quat_mean(q: torch.Tensor) -> torch.Tensor:
    """Average rotation of unit quaternions (N, 4), either sign of each: the dominant unit
    eigenvector of ``sum q q^T`` (its sign as ``eigh`` gives it). Since ``||R(a) - R(b)||_F^2 = 8 (1 - (a . b)^2)``, it
    is also the rotation nearest (Frobenius, summed) to the N rotation matrices."""
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] != 4:
        raise ValueError(f"quat_mean: expected quaternions of shape (N >= 1, 4), got {tuple(q.shape)}")
    _, vectors = torch.linalg.eigh(q.T @ q)
    return vectors[:, -1]


def euler321_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """(..., 3) ``(roll, pitch, yaw)`` radians -> ``Rz(yaw) Ry(pitch) Rx(roll)`` (..., 3, 3)."""
    roll, pitch, yaw = rpy.unbind(-1)
    cr, sr = torch.cos(roll), torch.sin(roll)
    cp, sp = torch.cos(pitch), torch.sin(pitch)
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    return torch.stack(
        [
            torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            torch.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def matrix_to_euler321(r: torch.Tensor) -> torch.Tensor:
    """Rotation (..., 3, 3) -> ``(roll, pitch, yaw)`` radians; at gimbal lock roll is set to 0.

    Pitch is ``atan2(-r20, |cos pitch|)`` (accurate up to +-pi/2, unlike ``asin``). The
    rotation counts as locked when ``|cos pitch| < sqrt(eps)`` of the dtype: there roll and yaw
    are no longer separable to better than the precision that setting roll = 0 loses.
    """
    cos_pitch = torch.hypot(r[..., 0, 0], r[..., 1, 0])
    pitch = torch.atan2(-r[..., 2, 0], cos_pitch)
    locked = cos_pitch < torch.finfo(r.dtype).eps ** 0.5
    roll = torch.where(locked, torch.zeros_like(pitch), torch.atan2(r[..., 2, 1], r[..., 2, 2]))
    yaw_free = torch.atan2(r[..., 1, 0], r[..., 0, 0])
    # Gimbal lock: only yaw - sign(pitch) * roll is observable; with roll = 0 read yaw off row 0/1.
    yaw_locked = torch.atan2(-r[..., 0, 1], r[..., 1, 1])
    yaw = torch.where(locked, yaw_locked, yaw_free)
    return torch.stack([roll, pitch, yaw], -1)
