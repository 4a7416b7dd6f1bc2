"""Pose covariance: marginalisation, degeneracy, frames, MAVLink order and layout."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.geometry import euler321_to_matrix, matrix_to_euler321, so3_exp
from latitude_edge.tracking.covariance import (camera_to_map, condition_number, covariance_from_information,
                                               euler321_rate_matrix, map_to_ned, marginal_information,
                                               mavlink_covariance, pose_covariance, standard_deviations,
                                               upper_triangle)


def _spd(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _rotation(seed: int) -> np.ndarray:
    return so3_exp(torch.from_numpy(np.random.default_rng(seed).normal(size=3))).numpy()


def test_pose_covariance_marginalises_the_exposure():
    h = _spd(8, 0)
    np.testing.assert_allclose(pose_covariance(h, 0.01), 0.01 * np.linalg.inv(h)[:6, :6], rtol=1e-9)
    np.testing.assert_allclose(pose_covariance(h[:6, :6], 0.01), 0.01 * np.linalg.inv(h[:6, :6]), rtol=1e-9)
    with pytest.raises(ValueError, match="hessian"):
        marginal_information(np.eye(4))


def test_degenerate_information_gives_huge_finite_variance():
    info = np.diag([4.0, 4.0, 4.0, 1.0, 1.0, 0.0])
    cov = covariance_from_information(info, 1.0)
    assert np.isfinite(cov).all() and cov[5, 5] > 1e10 and cov[0, 0] == pytest.approx(0.25)
    assert np.isfinite(covariance_from_information(np.zeros((6, 6)), 1.0)).all()
    assert condition_number(info) == float("inf")


def test_condition_number_is_unit_free():
    h = _spd(6, 1)
    d = np.diag([1e3, 1e3, 1e3, 1.0, 1.0, 1.0])  # metres -> millimetres
    assert condition_number(d @ h @ d) == pytest.approx(condition_number(h), rel=1e-9)
    assert condition_number(np.eye(6)) == pytest.approx(1.0)
    nearly_same = np.array([[1.0, 0.999], [0.999, 1.0]])
    assert condition_number(nearly_same) > 1000


def test_camera_to_map_and_ned_rotate_both_blocks():
    c2w = np.concatenate([_rotation(2), np.array([[-60.0], [5.0], [3.0]])], 1)
    cov = np.zeros((6, 6))
    cov[2, 2] = 4.0  # along the camera's back axis
    cov[3, 3] = 1e-4  # about the camera's x axis
    m = camera_to_map(cov, c2w)
    back, right = c2w[:, 2], c2w[:, 0]
    np.testing.assert_allclose(m[:3, :3], 4.0 * np.outer(back, back), atol=1e-12)
    np.testing.assert_allclose(m[3:, 3:], 1e-4 * np.outer(right, right), atol=1e-15)
    n = map_to_ned(m, R_NED_DRB_SOUTH_BACK)
    b = R_NED_DRB_SOUTH_BACK @ back
    np.testing.assert_allclose(n[:3, :3], 4.0 * np.outer(b, b), atol=1e-12)
    assert standard_deviations(n) == pytest.approx((2.0, 0.01))


def test_euler_rate_matrix_matches_finite_differences():
    rpy = torch.tensor([0.2, -0.5, 2.0], dtype=torch.float64)
    r = euler321_to_matrix(rpy).numpy()
    e = euler321_rate_matrix(rpy.numpy())
    for axis in range(3):
        dtheta = np.zeros(3)
        dtheta[axis] = 1e-6
        perturbed = so3_exp(torch.from_numpy(dtheta)).numpy() @ r  # world-frame error
        d_rpy = (matrix_to_euler321(torch.from_numpy(perturbed)).numpy() - rpy.numpy()) / 1e-6
        np.testing.assert_allclose(e @ d_rpy, dtheta / 1e-6, atol=1e-5)


def test_mavlink_covariance_order_and_layout():
    level_north = np.eye(3)  # body FRD aligned with NED
    cov_ned = np.diag([1.0, 2.0, 3.0, 4e-4, 5e-4, 6e-4])
    cov_map = map_to_ned(cov_ned, R_NED_DRB_SOUTH_BACK.T)  # the same errors in DRB axes
    mav = mavlink_covariance(cov_map, R_NED_DRB_SOUTH_BACK, level_north)
    # Level attitude: roll, pitch, yaw errors are the rotations about north, east, down.
    np.testing.assert_allclose(mav, cov_ned, atol=1e-15)
    urt = upper_triangle(mav)
    assert urt.shape == (21,)
    np.testing.assert_allclose(urt[[0, 6, 11, 15, 18, 20]], np.diag(cov_ned))
    assert upper_triangle(np.arange(36.0).reshape(6, 6))[:7].tolist() == [0, 1, 2, 3, 4, 5, 7]
    with pytest.raises(ValueError, match="6 x 6"):
        upper_triangle(np.eye(3))
    with pytest.raises(ValueError, match="pitch"):
        mavlink_covariance(cov_map, R_NED_DRB_SOUTH_BACK, euler321_to_matrix(torch.tensor([0.0, np.pi / 2, 0.0], dtype=torch.float64)).numpy())


def test_mavlink_covariance_of_a_pitched_body():
    # At 60 degrees pitch, a rotation error about the body's (tilted) x axis is pure roll,
    # although it has north and down components in the world frame.
    r_ned_body = euler321_to_matrix(torch.tensor([0.0, np.radians(60.0), 0.0], dtype=torch.float64)).numpy()
    cov_ned = np.zeros((6, 6))
    cov_ned[3:, 3:] = 1e-4 * np.outer(r_ned_body[:, 0], r_ned_body[:, 0])
    mav = mavlink_covariance(map_to_ned(cov_ned, R_NED_DRB_SOUTH_BACK.T), R_NED_DRB_SOUTH_BACK, r_ned_body)
    np.testing.assert_allclose(mav[3:, 3:], np.diag([1e-4, 0.0, 0.0]), atol=1e-12)
