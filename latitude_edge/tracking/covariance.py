"""Pose covariance from the aligner's Gauss-Newton matrix, and the frames it is expressed in.

Error conventions (6-vectors, translation first):

- *camera* (what :func:`latitude_edge.tracking.aligner.align` solves for): ``(v, w)`` with
  ``c2w_true = c2w exp((v, w))``: ``v`` metres along the camera axes (x right, y up, z back),
  ``w`` a rotation vector (radians) in camera axes.
- *map*: ``(dp, dtheta)`` in metric DRB axes: ``dp`` the camera-position error (metres) and
  ``dtheta`` the world-frame rotation error, ``R_true = exp(dtheta) R``. To first order
  ``dp = R v`` and ``dtheta = R w`` (``R`` of c2w). The world-frame rotation error of the
  camera is also that of the body (the extrinsics are fixed); the position error of the body
  differs by the lever arm times the rotation error, which is ignored here.
- *NED*: the same with local NED axes (``r_ned_drb`` of :class:`~latitude_edge.frames.GeoReference`).
- *MAVLink*: VISION_POSITION_ESTIMATE order ``(x, y, z, roll, pitch, yaw)``: NED metres and the
  3-2-1 Euler angles (radians) of the body FRD -> NED attitude, ``R = Rz Ry Rx``;
  :func:`upper_triangle` gives the message's 21-float row-major upper triangle.
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import matrix_to_euler321

#: Eigenvalues of an information matrix below this fraction of its largest, or below the
#: absolute floor, count as that floor (a degenerate direction gets a huge but finite
#: variance, so rotated covariances stay finite).
_RELATIVE_FLOOR = 1e-15
_ABSOLUTE_FLOOR = 1e-12


def marginal_information(hessian: np.ndarray, pose_dims: int = 6) -> np.ndarray:
    """Information (pose_dims, pose_dims) of the first ``pose_dims`` parameters of ``hessian``
    (P, P) with the others (exposure ``a, b``) marginalised out: the Schur complement."""
    h = np.asarray(hessian, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] < pose_dims:
        raise ValueError(f"hessian: expected a square matrix of at least {pose_dims} rows, got shape {h.shape}")
    hpp, hpa, haa = h[:pose_dims, :pose_dims], h[:pose_dims, pose_dims:], h[pose_dims:, pose_dims:]
    if haa.size == 0:
        return hpp.copy()
    return hpp - hpa @ np.linalg.pinv(haa) @ hpa.T


def covariance_from_information(information: np.ndarray, residual_variance: float) -> np.ndarray:
    """``residual_variance * information^-1`` with near-zero eigenvalues floored (a degenerate
    direction gets a huge but finite variance)."""
    info = 0.5 * (information + information.T)
    vals, vecs = np.linalg.eigh(info)
    floor = max(float(vals.max(initial=0.0)) * _RELATIVE_FLOOR, _ABSOLUTE_FLOOR)
    return (vecs / np.maximum(vals, floor)) @ vecs.T * float(residual_variance)


def pose_covariance(hessian: np.ndarray, residual_variance: float) -> np.ndarray:
    """Camera-frame covariance (6, 6) of ``(v, w)`` [m^2, m rad, rad^2] from the aligner's
    ``hessian`` (6 or 8 square, exposure marginalised) and ``residual_variance``."""
    return covariance_from_information(marginal_information(hessian), residual_variance)


def condition_number(information: np.ndarray) -> float:
    """Condition number of ``information`` after Jacobi scaling (``D^-1/2 H D^-1/2`` with
    ``D = diag H``): unit-free, large when two directions are nearly indistinguishable;
    ``inf`` when a direction carries no information at all."""
    d = np.diag(information)
    if np.any(d <= 0):
        return float("inf")
    s = 1.0 / np.sqrt(d)
    vals = np.linalg.eigvalsh(information * s[:, None] * s[None, :])
    return float("inf") if vals[0] <= 0 else float(vals[-1] / vals[0])


def standard_deviations(cov: np.ndarray) -> tuple[float, float]:
    """Largest translational (metres) and rotational (radians) standard deviation of a 6 x 6
    covariance (square roots of the largest eigenvalues of its two diagonal 3 x 3 blocks)."""
    return (float(np.sqrt(max(np.linalg.eigvalsh(cov[:3, :3])[-1], 0.0))),
            float(np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:])[-1], 0.0))))


def _rotate(cov: np.ndarray, r: np.ndarray) -> np.ndarray:
    m = np.zeros((6, 6))
    m[:3, :3] = r
    m[3:, 3:] = r
    return m @ cov @ m.T


def camera_to_map(cov_camera: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Camera-frame covariance (6, 6) at pose ``c2w`` (3, 4) metric DRB -> map-frame (DRB)."""
    return _rotate(np.asarray(cov_camera, dtype=np.float64), np.asarray(c2w, dtype=np.float64)[:3, :3])


def map_to_ned(cov_map: np.ndarray, r_ned_drb: np.ndarray) -> np.ndarray:
    """Map-frame (DRB) covariance (6, 6) -> the same errors in local NED axes."""
    return _rotate(np.asarray(cov_map, dtype=np.float64), np.asarray(r_ned_drb, dtype=np.float64))


def euler321_rate_matrix(rpy: np.ndarray) -> np.ndarray:
    """``E`` (3, 3) with ``dtheta_world = E d(roll, pitch, yaw)`` for ``R = Rz Ry Rx``: its
    columns are ``Rz Ry e_x``, ``Rz e_y`` and ``e_z``. Singular at pitch = +-90 degrees."""
    roll, pitch, yaw = (float(x) for x in rpy)
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def ned_to_mavlink(cov_ned: np.ndarray, r_ned_body: np.ndarray) -> np.ndarray:
    """NED covariance (6, 6) of ``(dp, dtheta)`` -> ``(x, y, z, roll, pitch, yaw)`` for a body
    FRD -> NED attitude ``r_ned_body`` (3, 3). Raises ``ValueError`` within 1e-6 rad of
    pitch = +-90 degrees, where roll and yaw are not separable."""
    rpy = matrix_to_euler321(torch.as_tensor(np.asarray(r_ned_body, dtype=np.float64))).numpy()
    if np.cos(rpy[1]) < 1e-6:
        raise ValueError("r_ned_body: pitch is +-90 degrees, the Euler-angle covariance is undefined there")
    m = np.eye(6)
    m[3:, 3:] = np.linalg.inv(euler321_rate_matrix(rpy))
    return m @ np.asarray(cov_ned, dtype=np.float64) @ m.T


def mavlink_covariance(cov_map: np.ndarray, r_ned_drb: np.ndarray, r_ned_body: np.ndarray) -> np.ndarray:
    """Map-frame covariance (6, 6) -> VISION_POSITION_ESTIMATE order (see the module docstring)."""
    return ned_to_mavlink(map_to_ned(cov_map, r_ned_drb), r_ned_body)


def upper_triangle(cov: np.ndarray) -> np.ndarray:
    """Row-major upper triangle (21,) float64 of a 6 x 6 matrix (MAVLink's ``covariance`` field:
    the diagonal sits at indices 0, 6, 11, 15, 18, 20)."""
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6):
        raise ValueError(f"covariance: expected a 6 x 6 matrix, got shape {c.shape}")
    return c[np.triu_indices(6)]
