"""Map-frame camera pose -> what the autopilot wants: local NED position, body FRD attitude.

Inputs: ``c2w`` (3, 4) metric DRB with camera axes x right, y up, z back; the map's
:class:`~latitude_edge.frames.GeoReference` (``R_ned_drb``, NED origin = map origin); the mount
``R_body_camera`` (camera axes -> body FRD) and the camera position ``t_body_camera`` (body FRD,
metres). Then

    R_ned_body = R_ned_drb @ R_drb_camera @ R_body_camera^T
    p_ned      = R_ned_drb @ t_drb                      (report_point = "camera")
    p_ned      = R_ned_drb @ t_drb - R_ned_body @ t_body_camera   (report_point = "vehicle")

and Euler 3-2-1 ``(roll, pitch, yaw)`` of ``R_ned_body``. The covariance of the localiser,
over ``(dp_drb, dw_drb)`` (:class:`~latitude_edge.daemon.localiser.LocalisationResult`), is
carried to ``(x, y, z, roll, pitch, yaw)`` by the Jacobian

    J = [[R_ned_drb, [l]x R_ned_drb], [0, M^-1 R_ned_drb]],   l = R_ned_body @ t_body_camera

(``l = 0`` for the camera point), where ``M(rpy)`` maps Euler rates to the NED rotation vector:
``w = M @ d(roll, pitch, yaw)`` with columns ``Rz Ry e_x``, ``Rz e_y``, ``e_z``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..config import MountSection
from ..frames import GeoReference
from ..geometry import hat, matrix_to_euler321

_GIMBAL_LOCK_COS = 1e-6


@dataclass(frozen=True)
class BodyPose:
    """The reported point in local NED (m), ``r_ned_body`` (3, 3), ``rpy_rad`` (3,) and the
    (6, 6) covariance of ``(x, y, z, roll, pitch, yaw)`` (m^2, rad^2), or ``None`` if unknown."""

    position_ned_m: np.ndarray
    r_ned_body: np.ndarray
    rpy_rad: np.ndarray
    covariance: np.ndarray | None


def euler_rate_matrix(rpy: np.ndarray) -> np.ndarray:
    """``M`` (3, 3) with ``w_ref = M @ d(roll, pitch, yaw)`` for ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    _, pitch, yaw = (float(a) for a in rpy)
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def body_pose(c2w: np.ndarray, covariance: np.ndarray | None, geo: GeoReference, mount: MountSection) -> BodyPose:
    """Convert one map-frame camera pose (and its covariance) for the autopilot (see module doc)."""
    c2w = np.asarray(c2w, dtype=np.float64)
    r_ned = geo.r_ned_drb
    r_body_camera = np.asarray(mount.r_body_camera, dtype=np.float64)
    r_ned_body = geo.rotation_drb_to_ned(c2w[:, :3]) @ r_body_camera.T
    lever = r_ned_body @ np.asarray(mount.t_body_camera_m, dtype=np.float64) if mount.report_point == "vehicle" else np.zeros(3)
    position = geo.points_drb_to_ned(c2w[:, 3]) - lever
    rpy = matrix_to_euler321(torch.from_numpy(r_ned_body)).numpy()
    cov = None
    if covariance is not None and abs(np.cos(rpy[1])) > _GIMBAL_LOCK_COS:
        jac = np.zeros((6, 6))
        jac[:3, :3] = r_ned
        jac[:3, 3:] = hat(torch.from_numpy(lever)).numpy() @ r_ned
        jac[3:, 3:] = np.linalg.solve(euler_rate_matrix(rpy), r_ned)
        cov = jac @ np.asarray(covariance, dtype=np.float64) @ jac.T
        cov = 0.5 * (cov + cov.T)
    return BodyPose(position, r_ned_body, rpy, cov)


def floor_covariance(cov: np.ndarray | None, position_sigma_m: float, angle_sigma_rad: float) -> np.ndarray | None:
    """Raise the six variances to at least ``sigma^2`` (a zero or negative variance claims perfect
    certainty); a covariance with non-finite entries becomes ``None`` (unknown)."""
    if cov is None or not np.all(np.isfinite(cov)):
        return None
    out = np.array(cov, dtype=np.float64, copy=True)
    floors = np.array([position_sigma_m] * 3 + [angle_sigma_rad] * 3) ** 2
    idx = np.arange(6)
    out[idx, idx] = np.maximum(out[idx, idx], floors)
    return out
