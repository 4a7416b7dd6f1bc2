"""Pose parametrisations: the tangent-plane left update and the raw-matrix (iNeRF) baseline."""

import numpy as np
import pytest
import torch

from latitude_edge.geometry import se3_exp, se3_log, so3_exp, to_homogeneous
from latitude_edge.refine.parametrisation import MatrixPose, TangentPose, mean_pose, project_to_so3

RNG = np.random.default_rng(7)


def _random_pose() -> np.ndarray:
    r = so3_exp(torch.tensor(RNG.normal(size=3), dtype=torch.float64)).numpy()
    return np.concatenate([r, RNG.normal(scale=200.0, size=(3, 1))], 1)


def test_exp_log_round_trip():
    xi = torch.tensor(RNG.normal(scale=0.5, size=(20, 6)), dtype=torch.float64)
    assert torch.allclose(se3_log(se3_exp(xi)), xi, atol=1e-9)


def test_zero_twist_is_the_initial_pose():
    c2w0 = _random_pose()
    assert np.allclose(TangentPose(c2w0, 100.0).c2w_final(), c2w0, atol=1e-12)
    assert np.allclose(MatrixPose(c2w0, 100.0).c2w_final(), c2w0, atol=1e-9)


def test_tangent_pose_is_the_left_update_about_the_initial_centre():
    c2w0, unit = _random_pose(), 50.0
    pose = TangentPose(c2w0, unit)
    xi = RNG.normal(scale=0.05, size=6)
    with torch.no_grad():
        pose.xi.copy_(torch.tensor(xi))
    # T = C exp(xi_m) C^-1 T0 with C the translation to the initial camera centre (4x4 algebra).
    c = np.eye(4)
    c[:3, 3] = c2w0[:, 3]
    xi_m = np.concatenate([xi[:3] * unit, xi[3:]])
    expected = c @ se3_exp(torch.tensor(xi_m)).numpy() @ np.linalg.inv(c) @ to_homogeneous(torch.tensor(c2w0)).numpy()
    assert np.allclose(pose.c2w_final(), expected[:3], atol=1e-9)
    # ... which is the world-frame left update exp(Ad_C xi) T0 of the paper's eq. 4.
    xi_world = se3_log(torch.tensor(expected @ np.linalg.inv(to_homogeneous(torch.tensor(c2w0)).numpy())))
    assert np.allclose(se3_exp(xi_world).numpy() @ to_homogeneous(torch.tensor(c2w0)).numpy(), expected, atol=1e-8)
    # The rotation part rotates about the camera centre: a pure w leaves the centre in place.
    with torch.no_grad():
        pose.xi.copy_(torch.tensor([0, 0, 0, 0.1, -0.2, 0.05]))
    out = pose.c2w_final()
    assert np.allclose(out[:, 3], c2w0[:, 3]) and np.allclose(out[:, :3], so3_exp(torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64)).numpy() @ c2w0[:, :3])
    assert np.allclose(pose.twist()[3:], [0.1, -0.2, 0.05])


def test_translation_unit_scales_the_translation_variables():
    c2w0 = _random_pose()
    pose = TangentPose(c2w0, 200.0)
    with torch.no_grad():
        pose.xi.copy_(torch.tensor([0.01, 0, 0, 0, 0, 0]))
    assert np.allclose(pose.c2w_final()[:, 3] - c2w0[:, 3], [2.0, 0, 0])
    assert np.allclose(pose.twist()[:3], [2.0, 0, 0])


def test_gradients_flow_through_each_parametrisation_to_different_variables():
    c2w0 = _random_pose()
    target = torch.tensor(_random_pose())
    tangent, matrix = TangentPose(c2w0, 100.0), MatrixPose(c2w0, 100.0)
    for p in (tangent, matrix):
        ((p.c2w() - target) ** 2).sum().backward()
    assert tangent.xi.grad.shape == (6,) and torch.all(tangent.xi.grad != 0)
    assert matrix.entries.grad.shape == (3, 4) and torch.all(matrix.entries.grad != 0)


def test_matrix_pose_leaves_so3_and_is_projected_back():
    c2w0 = _random_pose()
    pose = MatrixPose(c2w0, 100.0)
    with torch.no_grad():
        pose.entries[:, :3] += torch.tensor(RNG.normal(scale=0.02, size=(3, 3)))
    raw = pose.c2w().detach().numpy()[:, :3]
    assert np.abs(raw.T @ raw - np.eye(3)).max() > 1e-3
    fixed = pose.c2w_final()[:, :3]
    assert np.allclose(fixed.T @ fixed, np.eye(3), atol=1e-12) and np.linalg.det(fixed) > 0
    assert np.allclose(project_to_so3(c2w0[:, :3]), c2w0[:, :3])
    # A reflection-like input still gives a proper rotation.
    assert np.linalg.det(project_to_so3(np.diag([1.0, 1.0, -1.0]))) > 0


def test_mean_pose_averages_centres_and_rotations():
    def yawed(deg, t):
        a = np.radians(deg)
        r = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        return np.concatenate([r, np.asarray(t, float)[:, None]], 1)
    mean = mean_pose([yawed(2.0, [1.0, 0.0, 3.0]), yawed(-2.0, [3.0, 2.0, 3.0]), yawed(0.0, [2.0, 1.0, 0.0])])
    assert np.allclose(mean, yawed(0.0, [2.0, 1.0, 2.0]))
    one = yawed(5.0, [1.0, 2.0, 3.0])
    assert np.allclose(mean_pose([one]), one)
    with pytest.raises(ValueError, match="at least one pose"):
        mean_pose([])
