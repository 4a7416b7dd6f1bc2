"""latitude_edge.geometry: SO(3)/SE(3) exp/log, quaternions, 3-2-1 Euler, pose helpers.

Round trips are hypothesis properties (fixed profile, see geom_strategies.PROFILE); values are
checked against formulas the package does not use itself (matrix exponential, power series,
finite differences, explicit Hamilton products, products of elementary rotations).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from geom_strategies import PROFILE, poses, quaternions, ref_hat, ref_quat_matrix, rotation_vectors, rotations, unit_vectors
from hypothesis import given
from hypothesis import strategies as st

from latitude_edge.geometry import (
    euler321_to_matrix,
    geodesic_angle,
    hat,
    invert_pose,
    left_update,
    matrix_to_euler321,
    matrix_to_quat,
    quat_mean,
    quat_normalize,
    quat_to_matrix,
    se3_exp,
    se3_log,
    so3_exp,
    so3_left_jacobian,
    so3_left_jacobian_inv,
    so3_log,
    to_homogeneous,
    vee,
)

F64 = torch.float64


def t64(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=F64)


def assert_close(a, b, atol: float, rtol: float = 0.0) -> None:
    torch.testing.assert_close(torch.as_tensor(a, dtype=F64), torch.as_tensor(b, dtype=F64), atol=atol, rtol=rtol)


def twist_matrix(xi: torch.Tensor) -> torch.Tensor:
    """The 4x4 se(3) Lie-algebra matrix [[hat(w), v], [0, 0]] of a (v, w) twist."""
    m = torch.zeros(4, 4, dtype=xi.dtype)
    m[:3, :3] = t64(ref_hat(xi[3:].numpy()))
    m[:3, 3] = xi[:3]
    return m


# --- hat / vee -------------------------------------------------------------------------------


@PROFILE
@given(rotation_vectors(), rotation_vectors())
def test_hat_is_the_cross_product_and_vee_inverts_it(w, p):
    k = hat(t64(w))
    assert_close(k @ t64(p), np.cross(w, p), atol=1e-15)
    assert_close(k, -k.T, atol=0)
    assert_close(vee(k), w, atol=0)


# --- SO(3) -----------------------------------------------------------------------------------


@PROFILE
@given(unit_vectors(), st.floats(0.0, 3 * math.pi))
def test_so3_exp_matches_matrix_exponential(axis, angle):
    w = t64(axis * angle)
    assert_close(so3_exp(w), torch.linalg.matrix_exp(hat(w)), atol=1e-13)


@PROFILE
@given(rotation_vectors())
def test_so3_exp_is_a_rotation(w):
    for dtype, tol in ((F64, 1e-14), (torch.float32, 1e-6)):
        r = so3_exp(torch.as_tensor(w, dtype=dtype))
        assert_close(r.T @ r, torch.eye(3), atol=tol)
        assert torch.linalg.det(r.double()) == pytest.approx(1.0, abs=tol)


@PROFILE
@given(rotation_vectors())
def test_so3_log_inverts_exp_near_zero_and_near_pi(w):
    """Angles in [0, pi) have a unique log: it must come back exactly, also near 0 and pi."""
    assert_close(so3_log(so3_exp(t64(w))), w, atol=1e-12)


@PROFILE
@given(rotations())
def test_so3_exp_inverts_log(r):
    w = so3_log(t64(r))
    assert float(w.norm()) <= math.pi + 1e-12
    assert_close(so3_exp(w), r, atol=1e-12)


@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, -2.0, 0.5)])
def test_so3_log_at_exactly_pi(axis):
    """A half turn R = 2 a a^T - I has no antisymmetric part; the log is +-pi a."""
    a = np.asarray(axis) / np.linalg.norm(axis)
    r = 2 * np.outer(a, a) - np.eye(3)
    w = so3_log(t64(r))
    assert float(w.norm()) == pytest.approx(math.pi, abs=1e-12)
    assert abs(float(w @ t64(a))) == pytest.approx(math.pi, abs=1e-12)
    assert_close(so3_exp(w), r, atol=1e-12)


@PROFILE
@given(unit_vectors(), st.floats(math.pi + 1e-6, 2 * math.pi - 1e-6))
def test_so3_log_wraps_large_angles_to_pi(axis, angle):
    w = t64(axis * angle)
    log = so3_log(so3_exp(w))
    assert_close(log, -axis * (2 * math.pi - angle), atol=1e-9)


def test_so3_batched_shapes():
    w = torch.randn(2, 5, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    w = w / w.norm(dim=-1, keepdim=True) * torch.linspace(0, 3.1, 10, dtype=F64).reshape(2, 5, 1)
    r = so3_exp(w)
    assert r.shape == (2, 5, 3, 3)
    assert_close(so3_log(r), w, atol=1e-12)
    assert so3_left_jacobian(w).shape == so3_left_jacobian_inv(w).shape == (2, 5, 3, 3)
    assert_close(r[1, 3], so3_exp(w[1, 3]), atol=0)


def _series_left_jacobian(w: np.ndarray, terms: int = 40) -> np.ndarray:
    """J(w) = sum_n hat(w)^n / (n + 1)!  (the defining power series)."""
    k, term, out = ref_hat(w), np.eye(3), np.zeros((3, 3))
    for n in range(terms):
        out += term / math.factorial(n + 1)
        term = term @ k
    return out


@PROFILE
@given(unit_vectors(), st.one_of(st.floats(0.0, 1e-3), st.floats(0.0, 3.0)))
def test_so3_left_jacobian_matches_its_power_series(axis, angle):
    w = axis * angle
    assert_close(so3_left_jacobian(t64(w)), _series_left_jacobian(w), atol=1e-13)
    assert_close(so3_left_jacobian_inv(t64(w)) @ so3_left_jacobian(t64(w)), torch.eye(3), atol=1e-12)


@pytest.mark.parametrize("w", [(0.0, 0.0, 0.0), (1e-5, -2e-5, 3e-6), (0.3, -0.4, 0.5), (1.0, 2.0, -0.5)])
def test_so3_left_jacobian_is_the_left_derivative_of_exp(w):
    """exp(w + d) = exp(J(w) d) exp(w) to first order: central differences, column by column."""
    w = t64(w)
    h = 1e-6
    cols = []
    for i in range(3):
        e = torch.zeros(3, dtype=F64)
        e[i] = h
        diff = (so3_exp(w + e) - so3_exp(w - e)) / (2 * h)
        cols.append(vee(diff @ so3_exp(w).T))
    assert_close(torch.stack(cols, -1), so3_left_jacobian(w), atol=1e-8)


@pytest.mark.parametrize("angle", [1e-7, 1e-5, 2e-4, 1e-3, 1e-2, 0.09, 0.11, 0.5, 2.0, 3.1])
def test_so3_float32_matches_float64(angle):
    """float32 keeps full precision at every angle (closed forms cancel below ~1e-2 rad)."""
    w64 = t64([0.48, -0.6, 0.64]) * angle
    w32 = w64.float()
    for f in (so3_exp, so3_left_jacobian, so3_left_jacobian_inv):
        assert_close(f(w32), f(w64), atol=5e-7)
    assert_close(so3_log(so3_exp(w64).float()), w64, atol=5e-7 * max(1.0, angle))


@pytest.mark.parametrize("w", [(0.0, 0.0, 0.0), (1e-9, 0.0, -1e-9), (2e-5, -1e-5, 3e-5), (0.2, 0.1, -0.3)])
def test_so3_gradients_are_finite_and_correct_near_zero(w):
    w = t64(w).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_exp, (w,))
    assert torch.autograd.gradcheck(so3_left_jacobian, (w,))
    r = so3_exp(w.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_log, (r,))
    assert torch.autograd.gradcheck(lambda x: so3_log(so3_exp(x)), (w,))


def test_so3_derivatives_at_identity_have_known_values():
    jac_exp = torch.autograd.functional.jacobian(so3_exp, torch.zeros(3, dtype=F64))
    for i in range(3):
        assert_close(jac_exp[..., i], hat(torch.eye(3, dtype=F64)[i]), atol=0)
    jac_log = torch.autograd.functional.jacobian(lambda w: so3_log(so3_exp(w)), torch.zeros(3, dtype=F64))
    assert_close(jac_log, torch.eye(3), atol=1e-15)
    for dtype in (torch.float32, F64):
        r = torch.eye(3, dtype=dtype, requires_grad=True)
        so3_log(r).sum().backward()
        assert torch.isfinite(r.grad).all()


# --- SE(3) -----------------------------------------------------------------------------------


@st.composite
def twists(draw) -> np.ndarray:
    """(v, w): translation part in [-50, 50] m, rotation vector with angle in [0, pi)."""
    v = np.array([draw(st.floats(-50.0, 50.0)) for _ in range(3)])
    return np.concatenate([v, draw(rotation_vectors())])


@PROFILE
@given(twists())
def test_se3_exp_matches_matrix_exponential_with_v_first(xi):
    xi = t64(xi)
    assert_close(se3_exp(xi), torch.linalg.matrix_exp(twist_matrix(xi)), atol=1e-11)


def test_se3_twist_order_is_translation_first():
    xi = t64([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    assert_close(se3_exp(xi)[:3, 3], [1.0, 2.0, 3.0], atol=0)
    assert_close(se3_exp(xi)[:3, :3], torch.eye(3), atol=0)


@PROFILE
@given(twists())
def test_se3_log_inverts_exp(xi):
    assert_close(se3_log(se3_exp(t64(xi))), xi, atol=1e-9)


@PROFILE
@given(poses())
def test_se3_exp_inverts_log(pose):
    t = t64(pose)
    assert_close(se3_exp(se3_log(t))[:3], t, atol=1e-9)
    assert_close(se3_exp(se3_log(to_homogeneous(t))), to_homogeneous(t), atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-6, 2e-4, 1e-2, 0.5])
def test_se3_float32_small_rotations_stay_finite_and_accurate(angle):
    xi64 = t64([1.0, -2.0, 3.0, 0.6 * angle, 0.0, -0.8 * angle])
    out = se3_log(se3_exp(xi64.float()))
    assert torch.isfinite(out).all()
    assert_close(out, xi64, atol=5e-6)
    assert_close(se3_exp(xi64.float()), se3_exp(xi64), atol=5e-6)


@pytest.mark.parametrize("xi", [(0.0,) * 6, (1e-3, 0.0, -2e-3, 1e-7, -1e-7, 2e-7), (0.5, -0.2, 0.1, 0.3, 0.2, -0.1)])
def test_se3_gradients_are_finite_and_correct(xi):
    xi = t64(xi).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_exp, (xi,))
    assert torch.autograd.gradcheck(lambda x: se3_log(se3_exp(x)), (xi,))


def test_to_homogeneous():
    t = t64([[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12]])
    h = to_homogeneous(t)
    assert_close(h[:3], t, atol=0)
    assert_close(h[3], [0, 0, 0, 1], atol=0)
    assert to_homogeneous(h) is h
    assert to_homogeneous(t.expand(2, 3, 4)).shape == (2, 4, 4)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 4\).*got shape \(3, 3\)"):
        to_homogeneous(torch.eye(3))


@PROFILE
@given(poses())
def test_invert_pose(pose):
    t = t64(pose)
    inv = invert_pose(t)
    assert inv.shape == (3, 4)
    assert_close(to_homogeneous(inv) @ to_homogeneous(t), torch.eye(4), atol=1e-12)
    assert_close(invert_pose(inv), t, atol=1e-12)
    assert invert_pose(to_homogeneous(t)).shape == (4, 4)
    assert_close(invert_pose(to_homogeneous(t)), torch.linalg.inv(to_homogeneous(t)), atol=1e-11)


@PROFILE
@given(twists(), poses())
def test_left_update_is_exp_times_pose(xi, pose):
    xi, t0 = t64(xi), t64(pose)
    out = left_update(xi, t0)
    assert out.shape == (3, 4)
    assert_close(out, (torch.linalg.matrix_exp(twist_matrix(xi)) @ to_homogeneous(t0))[:3], atol=1e-9)
    assert left_update(xi, to_homogeneous(t0)).shape == (4, 4)
    assert_close(left_update(torch.zeros(6, dtype=F64), t0), t0, atol=0)


@PROFILE
@given(twists(), twists(), poses())
def test_left_updates_compose_in_the_world_frame(xi1, xi2, pose):
    """exp(xi2) (exp(xi1) T0) = exp(log(exp(xi2) exp(xi1))) T0."""
    xi1, xi2, t0 = t64(xi1), t64(xi2), t64(pose)
    combined = se3_log(se3_exp(xi2) @ se3_exp(xi1))
    assert_close(left_update(xi2, left_update(xi1, t0)), left_update(combined, t0), atol=1e-8)


def test_left_update_perturbs_in_the_world_frame():
    t0 = t64([[0.0, 0.0, -1.0, -100.0], [1.0, 0.0, 0.0, 5.0], [0.0, -1.0, 0.0, 7.0]])
    moved = left_update(t64([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]), t0)
    assert_close(moved[:, 3], [-99.0, 7.0, 10.0], atol=1e-12)  # world translation added
    assert_close(moved[:, :3], t0[:, :3], atol=0)
    turned = left_update(t64([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2]), t0)
    rz = t64([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert_close(turned, rz @ t0, atol=1e-12)  # rotation about the world origin


@PROFILE
@given(rotations(), rotation_vectors())
def test_geodesic_angle(r, w):
    r = t64(r)
    other = r @ so3_exp(t64(w))
    assert float(geodesic_angle(r, other)) == pytest.approx(float(np.linalg.norm(w)), abs=1e-12)
    assert float(geodesic_angle(other, r)) == pytest.approx(float(np.linalg.norm(w)), abs=1e-12)


@pytest.mark.parametrize("angle", [1e-5, 1e-4, 1e-3, 1e-2])
def test_geodesic_angle_resolves_small_float32_angles(angle):
    r = so3_exp(torch.tensor([0.0, angle, 0.0]))
    assert float(geodesic_angle(torch.eye(3), r)) == pytest.approx(angle, rel=1e-5)


def test_geodesic_angle_gradient_is_finite_at_equal_rotations():
    r = torch.eye(3, dtype=F64, requires_grad=True)
    geodesic_angle(r, torch.eye(3, dtype=F64)).backward()
    assert torch.isfinite(r.grad).all()
    assert float(geodesic_angle(torch.eye(3), torch.eye(3))) == 0.0
    assert float(geodesic_angle(torch.eye(3), torch.diag(torch.tensor([1.0, -1.0, -1.0])))) == pytest.approx(math.pi)


# --- quaternions -----------------------------------------------------------------------------


def hamilton(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    pw, pv, qw, qv = p[0], p[1:], q[0], q[1:]
    return np.concatenate([[pw * qw - pv @ qv], pw * qv + qw * pv + np.cross(pv, qv)])


def conjugate(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


@PROFILE
@given(quaternions(), unit_vectors(), st.floats(0.1, 10.0))
def test_quat_to_matrix_rotates_like_q_p_qconj(q, p, scale):
    p = p * scale
    rotated = hamilton(hamilton(q, np.concatenate([[0.0], p])), conjugate(q))
    assert rotated[0] == pytest.approx(0.0, abs=1e-12)
    assert_close(quat_to_matrix(t64(q)) @ t64(p), rotated[1:], atol=1e-12)
    assert_close(quat_to_matrix(t64(q)), ref_quat_matrix(q), atol=1e-14)


@PROFILE
@given(quaternions(), quaternions())
def test_quat_product_is_matrix_product(q1, q2):
    assert_close(quat_to_matrix(t64(hamilton(q1, q2))), quat_to_matrix(t64(q1)) @ quat_to_matrix(t64(q2)), atol=1e-12)


@PROFILE
@given(quaternions(), st.floats(0.01, 100.0))
def test_quat_matrix_round_trip_up_to_sign(q, scale):
    """q and -q are one rotation; matrix_to_quat picks w >= 0; scaling q changes nothing."""
    r = quat_to_matrix(t64(q * scale))
    assert_close(quat_to_matrix(t64(-q)), r, atol=1e-14)
    back = matrix_to_quat(r)
    assert float(back[0]) >= 0
    assert float(back.norm()) == pytest.approx(1.0, abs=1e-14)
    expected = q if q[0] > 0 else -q
    if abs(q[0]) < 1e-9:  # half turn: w ~ 0 and both signs satisfy w >= 0
        expected = q * np.sign(q @ back.numpy())
    assert_close(back, expected, atol=1e-12)
    assert_close(quat_to_matrix(back), r, atol=1e-12)


@pytest.mark.parametrize(
    "q",
    [(1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1), (0, 1, 1, 0), (0.1, 0.9, -0.3, 0.2), (0.05, -0.2, 0.9, 0.3), (0.02, 0.3, 0.2, -0.9)],
)
def test_matrix_to_quat_every_shepperd_branch(q):
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q)
    back = matrix_to_quat(t64(ref_quat_matrix(q))).numpy()
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-13


@PROFILE
@given(rotation_vectors())
def test_quat_agrees_with_axis_angle(w):
    angle = float(np.linalg.norm(w))
    axis = w / angle if angle > 0 else np.zeros(3)
    q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    assert_close(matrix_to_quat(so3_exp(t64(w))), q, atol=1e-12)


def test_quat_normalize_and_batches():
    q = t64([[-2.0, 0.0, 0.0, 0.0], [0.0, 3.0, 4.0, 0.0], [-1.0, 1.0, 1.0, 1.0]])
    n = quat_normalize(q)
    assert_close(n, [[1, 0, 0, 0], [0, 0.6, 0.8, 0], [0.5, -0.5, -0.5, -0.5]], atol=1e-15)
    assert quat_to_matrix(q).shape == (3, 3, 3)
    assert matrix_to_quat(quat_to_matrix(q.expand(2, 3, 4))).shape == (2, 3, 4)


# --- 3-2-1 Euler -----------------------------------------------------------------------------


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


roll_yaw = st.floats(-math.pi + 1e-9, math.pi - 1e-9)
free_pitch = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)


@PROFILE
@given(roll_yaw, st.floats(-math.pi / 2, math.pi / 2), roll_yaw)
def test_euler321_is_rz_ry_rx(roll, pitch, yaw):
    assert_close(euler321_to_matrix(t64([roll, pitch, yaw])), rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-15)


@PROFILE
@given(roll_yaw, free_pitch, roll_yaw)
def test_euler321_round_trip_away_from_gimbal_lock(roll, pitch, yaw):
    assert_close(matrix_to_euler321(euler321_to_matrix(t64([roll, pitch, yaw]))), [roll, pitch, yaw], atol=1e-11)


@PROFILE
@given(rotations())
def test_matrix_euler_matrix_round_trip(r):
    rpy = matrix_to_euler321(t64(r))
    assert abs(float(rpy[1])) <= math.pi / 2
    assert_close(euler321_to_matrix(rpy), r, atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("offset", [0.0, 1e-12, 1e-7, 1e-5])
def test_euler321_at_and_near_gimbal_lock(sign, offset):
    roll, yaw = 0.3, -0.7
    pitch = sign * (math.pi / 2 - offset)
    r = euler321_to_matrix(t64([roll, pitch, yaw]))
    rpy = matrix_to_euler321(r)
    assert_close(euler321_to_matrix(rpy), r, atol=1e-12)
    assert float(rpy[1]) == pytest.approx(pitch, abs=1e-12)
    if offset == 0.0:  # locked: roll set to 0, yaw carries yaw - sign(pitch) * roll
        assert float(rpy[0]) == 0.0
        assert float(rpy[2]) == pytest.approx(yaw - sign * roll, abs=1e-12)


def test_euler321_maps_body_frd_to_ned():
    """Yaw +90 deg: nose east; pitch +: nose up (-down); roll +: right wing down."""
    q = math.pi / 2
    assert_close(euler321_to_matrix(t64([0, 0, q])) @ t64([1, 0, 0]), [0, 1, 0], atol=1e-15)
    assert_close(euler321_to_matrix(t64([0, 0.1, 0])) @ t64([1, 0, 0]), [math.cos(0.1), 0, -math.sin(0.1)], atol=1e-15)
    assert_close(euler321_to_matrix(t64([0.1, 0, 0])) @ t64([0, 1, 0]), [0, math.cos(0.1), math.sin(0.1)], atol=1e-15)


@PROFILE
@given(roll_yaw, free_pitch, roll_yaw)
def test_euler321_matches_the_autopilot_quaternion_formula(roll, pitch, yaw):
    """ArduPilot/PX4 Quaternion::from_euler (3-2-1, half angles) describes the same rotation."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
    assert_close(euler321_to_matrix(t64([roll, pitch, yaw])), ref_quat_matrix(q), atol=1e-14)


def test_euler321_float32_and_batches():
    rpy = torch.tensor([[0.1, -0.2, 3.0], [-2.0, 1.2, 0.5]])
    r = euler321_to_matrix(rpy)
    assert r.dtype == torch.float32 and r.shape == (2, 3, 3)
    assert_close(matrix_to_euler321(r), rpy, atol=2e-6)


def test_quat_mean_is_the_nearest_rotation_to_all_and_ignores_signs():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(6, 3))
    angles = np.radians(rng.uniform(0.5, 10.0, size=(6, 1)))
    q = torch.as_tensor(np.concatenate([np.cos(angles / 2), np.sin(angles / 2) * axes / np.linalg.norm(axes, axis=1, keepdims=True)], 1))
    flipped = q * torch.tensor([1.0, -1.0, 1.0, -1.0, -1.0, 1.0], dtype=torch.float64)[:, None]
    mean = quat_to_matrix(quat_mean(q)).numpy()
    assert np.allclose(quat_to_matrix(quat_mean(flipped)).numpy(), mean)
    # The Frobenius-nearest rotation to the sum of the matrices (SVD projection), computed apart.
    u, _, vt = np.linalg.svd(quat_to_matrix(q).numpy().sum(0))
    assert np.allclose(mean, u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt, atol=1e-10)
    with pytest.raises(ValueError, match="quat_mean"):
        quat_mean(torch.zeros(0, 4))
