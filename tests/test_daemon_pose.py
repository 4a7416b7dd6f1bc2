"""Map-frame camera pose -> local NED / body FRD, and the covariance Jacobian."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from daemon_fixtures import R_BODY_CAMERA, T_BODY_CAMERA, c2w_from_ned
from latitude_edge.config import MountSection
from latitude_edge.daemon.autopilot_pose import body_pose, euler_rate_matrix, floor_covariance
from latitude_edge.frames import GeoReference
from latitude_edge.geometry import euler321_to_matrix, so3_exp

GEO = GeoReference(47.0, 8.0, 400.0)
MOUNT = MountSection(tuple(map(tuple, R_BODY_CAMERA.tolist())), tuple(T_BODY_CAMERA.tolist()), "vehicle")


def _rot(rpy) -> np.ndarray:
    return euler321_to_matrix(torch.tensor(rpy, dtype=torch.float64)).numpy()


def test_level_nadir_camera_gives_level_attitude_and_ned_position() -> None:
    # Camera 50 m up (DRB x = -50), 10 m east (y), 30 m north (z = -30: back is south).
    r_drb_cam = GEO.r_ned_drb.T @ R_BODY_CAMERA  # body = NED axes (yaw 0) -> camera axes in DRB
    c2w = np.concatenate([r_drb_cam, np.array([[-50.0], [10.0], [-30.0]])], 1)
    pose = body_pose(c2w, None, GEO, MountSection(report_point="camera"))
    assert pose.position_ned_m == pytest.approx([30.0, 10.0, -50.0])
    assert pose.rpy_rad == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert pose.covariance is None


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 2.5), (-0.3, 0.4, -1.0), (0.0, 0.0, math.pi - 1e-3)])
def test_round_trip_with_lever_arm(rpy) -> None:
    p = np.array([12.0, -7.0, -80.0])
    r = _rot(rpy)
    pose = body_pose(c2w_from_ned(p, r), None, GEO, MOUNT)
    assert pose.position_ned_m == pytest.approx(p, abs=1e-9)
    assert np.allclose(pose.r_ned_body, r, atol=1e-9)
    assert pose.rpy_rad == pytest.approx(rpy, abs=1e-9)
    camera = body_pose(c2w_from_ned(p, r), None, GEO, MountSection(MOUNT.r_body_camera, MOUNT.t_body_camera_m, "camera"))
    assert camera.position_ned_m == pytest.approx(p + r @ T_BODY_CAMERA, abs=1e-9)  # the lever arm, once


def test_euler_rate_matrix_matches_finite_differences() -> None:
    rpy = np.array([0.2, -0.3, 1.1])
    m = euler_rate_matrix(rpy)
    r0 = _rot(rpy)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-6
        w_hat = (_rot(rpy + d) @ r0.T - np.eye(3)) / 1e-6
        w = np.array([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]])
        assert w == pytest.approx(m[:, k], abs=1e-5)


def test_covariance_is_carried_by_the_jacobian() -> None:
    """Monte-Carlo check: perturb (dp, dw) with the covariance, convert each, compare sample covariance.

    A 5 m lever arm makes the rotation error show in the vehicle position (the [l]x term).
    """
    rng = np.random.default_rng(0)
    mount = MountSection(MOUNT.r_body_camera, (5.0, 1.0, -2.0), "vehicle")
    p, rpy = np.array([5.0, 3.0, -60.0]), np.array([0.1, 0.2, 0.7])
    c2w = c2w_from_ned(p, _rot(rpy))
    a = rng.normal(size=(6, 6)) * np.array([0.3, 0.3, 0.3, 0.04, 0.04, 0.04])[:, None]
    cov = a @ a.T
    pose = body_pose(c2w, cov, GEO, mount)
    samples = rng.multivariate_normal(np.zeros(6), cov, size=1500)
    outs = []
    for s in samples:
        r = so3_exp(torch.from_numpy(s[3:])).numpy() @ c2w[:, :3]
        q = body_pose(np.concatenate([r, (c2w[:, 3] + s[:3])[:, None]], 1), None, GEO, mount)
        outs.append(np.concatenate([q.position_ned_m, q.rpy_rad]))
    empirical = np.cov(np.array(outs).T)
    scale = np.sqrt(np.outer(np.diag(pose.covariance), np.diag(pose.covariance)))
    assert np.abs(empirical - pose.covariance).max() / scale.max() < 0.08
    assert np.allclose(pose.covariance, pose.covariance.T)


def test_floor_covariance() -> None:
    cov = np.diag([0.0, 1.0, -1.0, 0.0, 1e-8, 1.0])
    out = floor_covariance(cov, 0.05, 0.01)
    assert np.diag(out) == pytest.approx([0.0025, 1.0, 0.0025, 1e-4, 1e-4, 1.0])
    assert floor_covariance(None, 0.05, 0.01) is None
    bad = np.eye(6)
    bad[0, 1] = np.nan
    assert floor_covariance(bad, 0.05, 0.01) is None
