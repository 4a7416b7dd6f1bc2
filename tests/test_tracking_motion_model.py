"""Motion model: constant-velocity prediction and autopilot attitude / position increments."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.geometry import euler321_to_matrix, matrix_to_euler321, so3_exp
from latitude_edge.tracking.motion_model import (SOURCE_ATTITUDE, SOURCE_HOLD, SOURCE_POSITION, SOURCE_VELOCITY,
                                                 MotionModel)

R0 = so3_exp(torch.tensor([0.3, -0.2, 1.1], dtype=torch.float64)).numpy()
P0 = np.array([-60.0, 12.0, -30.0])
V = np.array([0.2, 8.0, -3.0])  # m/s, DRB
W = np.array([0.01, -0.02, 0.15])  # rad/s, world frame
#: Camera-to-body rotation of the test mount (body FRD axes of camera axes); any fixed one.
R_BODY_CAMERA = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


def _exp(w) -> np.ndarray:
    return so3_exp(torch.as_tensor(np.asarray(w, dtype=np.float64))).numpy()


def constant_velocity(t_us: int) -> np.ndarray:
    """A decoupled constant-velocity trajectory: p = P0 + V t, R = exp(W t) R0 (t seconds)."""
    t = t_us * 1e-6
    return np.concatenate([_exp(W * t) @ R0, (P0 + V * t)[:, None]], 1)


def manoeuvre(t_us: int) -> np.ndarray:
    """Accelerating, with a growing yaw rate: not constant velocity."""
    t = t_us * 1e-6
    rot = _exp(np.array([-0.4, 0.1, 0.0]) * t * t) @ R0
    return np.concatenate([rot, (P0 + V * t + np.array([0.0, 3.0, 2.0]) * t * t)[:, None]], 1)


def _ned_body(c2w: np.ndarray, yaw_offset: float = 0.0) -> tuple[float, float, float]:
    """Autopilot ATTITUDE (roll, pitch, yaw) of the body carrying the camera at ``c2w``,
    with the autopilot's yaw off by ``yaw_offset`` (a compass error, which the body-frame
    increments do not see)."""
    r_ned_body = R_NED_DRB_SOUTH_BACK @ c2w[:, :3] @ R_BODY_CAMERA.T
    rpy = matrix_to_euler321(torch.from_numpy(r_ned_body)).numpy()
    return float(rpy[0]), float(rpy[1]), float(rpy[2] + yaw_offset)


def test_constant_velocity_is_predicted_exactly():
    model = MotionModel()
    model.add_estimate(1_000_000, constant_velocity(1_000_000))
    model.add_estimate(1_100_000, constant_velocity(1_100_000))
    for t in (1_150_000, 1_200_000, 1_433_000):
        p = model.predict(t)
        assert p.rotation == p.translation == SOURCE_VELOCITY
        np.testing.assert_allclose(p.c2w, constant_velocity(t), atol=1e-9)


def test_hold_without_a_velocity():
    model = MotionModel(max_gap_us=200_000)
    model.add_estimate(0, constant_velocity(0))
    p = model.predict(100_000)
    assert p.rotation == p.translation == SOURCE_HOLD
    np.testing.assert_array_equal(p.c2w, constant_velocity(0))
    model.add_estimate(500_000, constant_velocity(500_000))  # too far apart for a velocity
    assert model.predict(600_000).translation == SOURCE_HOLD
    model.reset()
    with pytest.raises(ValueError, match="no estimate"):
        model.predict(0)


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _autopilot_position(c2w: np.ndarray, yaw_offset: float = 0.0) -> np.ndarray:
    """LOCAL_POSITION_NED of an autopilot whose heading is off by ``yaw_offset`` (its whole
    local frame is turned by it, as an EKF's is) and whose origin is elsewhere."""
    return _rz(yaw_offset) @ (R_NED_DRB_SOUTH_BACK @ c2w[:, 3]) + np.array([100.0, -40.0, 7.0])


def test_autopilot_increments_replace_the_extrapolation():
    model = MotionModel(r_body_camera=R_BODY_CAMERA, tolerance_us=20_000)
    for t in range(0, 400_001, 20_000):  # 50 Hz ATTITUDE and LOCAL_POSITION_NED
        c2w = manoeuvre(t)
        model.add_attitude(t, *_ned_body(c2w, yaw_offset=0.3))
        model.add_local_position(t, *_autopilot_position(c2w, yaw_offset=0.3))
    model.add_estimate(200_000, manoeuvre(200_000))
    model.add_estimate(300_000, manoeuvre(300_000))
    p = model.predict(400_000)
    assert (p.rotation, p.translation) == (SOURCE_ATTITUDE, SOURCE_POSITION)
    np.testing.assert_allclose(p.c2w, manoeuvre(400_000), atol=1e-9)
    cv = MotionModel()
    cv.add_estimate(200_000, manoeuvre(200_000))
    cv.add_estimate(300_000, manoeuvre(300_000))
    assert np.abs(cv.predict(400_000).c2w - manoeuvre(400_000)).max() > 0.01  # what fusion fixed


def test_autopilot_samples_are_interpolated_and_must_cover_both_times():
    model = MotionModel(r_body_camera=R_BODY_CAMERA, tolerance_us=10_000)
    for t in (0, 100_000, 200_000):
        model.add_attitude(t, *_ned_body(constant_velocity(t)))
        model.add_local_position(t, *(R_NED_DRB_SOUTH_BACK @ constant_velocity(t)[:, 3]))
    model.add_estimate(50_000, constant_velocity(50_000))
    p = model.predict(150_000)  # both times between samples: interpolated increments
    assert (p.rotation, p.translation) == (SOURCE_ATTITUDE, SOURCE_POSITION)
    np.testing.assert_allclose(p.c2w, constant_velocity(150_000), atol=1e-9)
    far = model.predict(260_000)  # beyond the last sample by more than the tolerance
    assert (far.rotation, far.translation) == (SOURCE_HOLD, SOURCE_HOLD)


def test_delta_odometry_bridges_a_long_gap_in_the_maps_north():
    """A 20 s global fix: the increment over the gap comes from the autopilot, turned from its
    (compass-offset) heading into the map's, and the velocity extrapolates past the last sample."""
    model = MotionModel(r_body_camera=R_BODY_CAMERA)
    offset = np.radians(4.0)
    for t in range(0, 20_000_001, 100_000):  # 10 Hz, with velocities (finite differences)
        c2w = constant_velocity(t)
        model.add_attitude(t, *_ned_body(c2w, yaw_offset=offset))
        velocity = _rz(offset) @ (R_NED_DRB_SOUTH_BACK @ V)
        model.add_local_position(t, *_autopilot_position(c2w, yaw_offset=offset), velocity=tuple(velocity))
    model.add_estimate(150_000, constant_velocity(150_000))
    p = model.predict(20_080_000)  # 80 ms after the last position sample, 20 s after the estimate
    assert p.translation == SOURCE_POSITION
    np.testing.assert_allclose(p.c2w[:, 3], constant_velocity(20_080_000)[:, 3], atol=1e-6)
    unturned = MotionModel()  # no attitude: the raw increment, off by 4 degrees over 170 m
    unturned.add_estimate(150_000, constant_velocity(150_000))
    for t in (0, 20_000_000):
        unturned.add_local_position(t, *_autopilot_position(constant_velocity(t), yaw_offset=offset))
    assert np.linalg.norm(unturned.predict(20_000_000).c2w[:, 3] - constant_velocity(20_000_000)[:, 3]) > 10.0


def test_an_autopilot_reset_is_bridged_by_the_velocity_while_the_stream_goes_on():
    model = MotionModel()
    v = (1.0, 0.0, 0.0)
    for k in range(10):  # 1 m/s north, then the estimate snaps 30 m east at sample 5
        model.add_local_position(k * 100_000, 0.1 * k, 30.0 if k >= 5 else 0.0, 0.0, velocity=v)
    assert model.autopilot_resets == 1
    model.add_estimate(200_000, constant_velocity(0))
    p = model.predict(800_000)
    assert p.translation == SOURCE_POSITION  # across the snap: the velocity's 0.6 m north, not 30 m east
    np.testing.assert_allclose(p.c2w[:, 3] - constant_velocity(0)[:, 3], R_NED_DRB_SOUTH_BACK.T @ [0.6, 0.0, 0.0], atol=1e-12)
    assert model.anchored_down(800_000) is None  # absolute values never mix the two sides


def test_no_increment_spans_a_reset_after_a_silence():
    model = MotionModel()
    v = (1.0, 0.0, 0.0)
    for t in (0, 100_000, 200_000, 1_500_000, 1_600_000):  # 1.3 s without samples (a reboot), then a 30 m snap
        model.add_local_position(t, 1e-6 * t, 30.0 if t > 1e6 else 0.0, 0.0, velocity=v)
    assert model.autopilot_resets == 1
    model.add_estimate(100_000, constant_velocity(0))
    assert model.predict(1_600_000).translation == SOURCE_HOLD  # no sample before the reset is left
    model.reset()
    model.add_estimate(1_500_000, constant_velocity(0))
    p = model.predict(1_600_000)
    assert p.translation == SOURCE_POSITION
    np.testing.assert_allclose(p.c2w[:, 3] - constant_velocity(0)[:, 3], R_NED_DRB_SOUTH_BACK.T @ [0.1, 0.0, 0.0], atol=1e-12)


def test_a_heading_snap_is_taken_out_of_the_increments():
    """The autopilot's heading snaps by 10 deg while it flies 1 m/s north at a steady heading:
    rotation and position increments across the snap see neither the turn nor a turned velocity."""
    mount = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    model = MotionModel(r_body_camera=mount)
    snap = np.radians(10.0)
    for k in range(10):
        heading = snap if k >= 5 else 0.0
        model.add_attitude(k * 100_000, 0.0, 0.0, heading, yaw_rate=0.0)
        vel = _rz(heading) @ [1.0, 0.0, 0.0]  # the autopilot's velocity turns with its heading frame
        model.add_local_position(k * 100_000 + 10, 0.1 * k, 0.0, 0.0, velocity=tuple(vel))
    assert model.autopilot_resets == 1
    level = R_NED_DRB_SOUTH_BACK.T @ mount  # camera c2w rotation of a level vehicle heading north
    start = np.concatenate([level, np.zeros((3, 1))], 1)
    model.add_estimate(200_000, start)
    p = model.predict(800_000)
    assert (p.rotation, p.translation) == (SOURCE_ATTITUDE, SOURCE_POSITION)
    np.testing.assert_allclose(p.c2w[:, :3], level, atol=1e-9)
    np.testing.assert_allclose(p.c2w[:, 3], R_NED_DRB_SOUTH_BACK.T @ [0.6, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(model.gravity_camera(200_000), mount.T @ [0.0, 0.0, 1.0], atol=1e-12)


def test_position_increments_integrate_the_velocity_not_the_position():
    """An autopilot whose position follows a slide of ours (0.5 m/s east on top of 1 m/s north)
    while its velocity says north only: the increments are the velocity's; samples without a
    velocity give their position steps."""
    model = MotionModel()
    for k in range(11):
        model.add_local_position(k * 100_000, 0.1 * k, 0.05 * k, 0.0, velocity=(1.0, 0.0, 0.0))
    model.add_estimate(0, constant_velocity(0))
    p = model.predict(1_000_000)
    assert p.translation == SOURCE_POSITION
    np.testing.assert_allclose(p.c2w[:, 3] - constant_velocity(0)[:, 3], R_NED_DRB_SOUTH_BACK.T @ [1.0, 0.0, 0.0], atol=1e-12)
    plain = MotionModel()
    for k in range(11):
        plain.add_local_position(k * 100_000, 0.1 * k, 0.05 * k, 0.0)
    plain.add_estimate(0, constant_velocity(0))
    np.testing.assert_allclose(plain.predict(1_000_000).c2w[:, 3] - constant_velocity(0)[:, 3],
                               R_NED_DRB_SOUTH_BACK.T @ [1.0, 0.5, 0.0], atol=1e-12)


def test_anchored_height_resists_a_slide_and_is_forgotten_at_a_reset():
    """Estimates whose height slides up 1 m/s for 4 s over an autopilot (barometer) at a steady
    -30 m, 2 m below them: the anchor moves a fifth of the slide, a chained height all of it; a
    reset of the autopilot's estimate forgets the offset."""
    model = MotionModel(height_anchor_us=20_000_000)
    assert model.anchored_down(0) is None
    for k in range(200):  # 20 s at 10 Hz: 16 s level, then 4 s sliding
        t = k * 100_000
        model.add_local_position(t, 0.0, 0.0, -30.0, velocity=(0.0, 0.0, 0.0))
        pose = constant_velocity(0)
        pose[:, 3] = R_NED_DRB_SOUTH_BACK.T @ [0.0, 0.0, -32.0 - max(t * 1e-6 - 16.0, 0.0)]
        model.add_estimate(t, pose)
    slid = -32.0 - 3.9
    anchored = model.anchored_down(19_900_000)
    assert -32.0 > anchored > -32.0 - 0.25 * 3.9, anchored
    assert slid < anchored
    model.add_local_position(20_000_000, 0.0, 0.0, -20.0, velocity=(0.0, 0.0, 0.0))  # a 10 m snap: a reset
    assert model.autopilot_resets == 1 and model.anchored_down(20_000_000) is None


def test_gravity_in_the_camera_frame_from_roll_and_pitch():
    model = MotionModel(r_body_camera=R_BODY_CAMERA)
    assert model.gravity_camera(0) is None
    c2w = manoeuvre(300_000)
    model.add_attitude(300_000, *_ned_body(c2w, yaw_offset=1.0))  # heading does not matter
    down_map = R_NED_DRB_SOUTH_BACK.T @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(model.gravity_camera(300_000), c2w[:, :3].T @ down_map, atol=1e-12)


def test_bad_input_is_rejected():
    model = MotionModel()
    model.add_estimate(100, constant_velocity(0))
    with pytest.raises(ValueError, match="estimate t_us"):
        model.add_estimate(100, constant_velocity(0))
    with pytest.raises(ValueError, match="estimate c2w"):
        model.add_estimate(200, np.eye(4))
    with pytest.raises(ValueError, match="r_body_camera"):
        model.add_attitude(0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="attitude"):
        MotionModel(r_body_camera=np.eye(3)).add_attitude(0, float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError, match="local position t_us"):
        model.add_local_position(-1, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="r_ned_drb"):
        MotionModel(r_ned_drb=np.ones((3, 3)))
    with pytest.raises(ValueError, match="local position velocity"):
        model.add_local_position(0, 0.0, 0.0, 0.0, velocity=(0.0, float("inf"), 0.0))
    with pytest.raises(ValueError, match="jump_tolerance_m"):
        MotionModel(jump_tolerance_m=0.0)


def test_euler_helper_matches_geometry():
    # The test's ATTITUDE synthesis relies on the project's 3-2-1 convention round trip.
    rpy = torch.tensor([0.1, -0.2, 2.5], dtype=torch.float64)
    np.testing.assert_allclose(matrix_to_euler321(euler321_to_matrix(rpy)).numpy(), rpy.numpy(), atol=1e-12)


def test_carry_uses_the_autopilot_increments_alone():
    model = MotionModel(r_body_camera=R_BODY_CAMERA)
    assert model.carry(0, constant_velocity(0), 1_000_000) is None  # no samples: nothing to carry with
    for t in range(0, 2_000_001, 100_000):
        c2w = manoeuvre(t)
        model.add_attitude(t, *_ned_body(c2w))
        model.add_local_position(t, *_autopilot_position(c2w))
    np.testing.assert_allclose(model.carry(300_000, manoeuvre(300_000), 1_700_000), manoeuvre(1_700_000), atol=0.05)
    assert model.last is None  # carrying touches no estimate


def test_carry_ahead_follows_the_newest_rates_within_the_window_asked_for():
    """Samples up to 1 s (yaw rate 0.2 rad/s, velocity 4 m/s north): a pose carried 0.6 s past the
    newest one moves 2.4 m north and turns 0.12 rad about down when the window covers it, and is
    not carried with the model's default 0.3 s window."""
    model = MotionModel(r_body_camera=R_BODY_CAMERA)
    start = constant_velocity(0)
    roll, pitch, yaw = _ned_body(start)
    for k in range(11):
        t = k * 100_000
        model.add_attitude(t, roll, pitch, yaw + 0.02 * (k - 10), yaw_rate=0.2)  # at 1 s, the pose carried's heading
        model.add_local_position(t, 0.4 * k, 0.0, 0.0, velocity=(4.0, 0.0, 0.0))
    assert model.carry(1_000_000, start, 1_600_000) is None
    ahead = model.carry(1_000_000, start, 1_600_000, extrapolate_us=600_000)
    np.testing.assert_allclose(R_NED_DRB_SOUTH_BACK @ (ahead[:, 3] - start[:, 3]), [2.4, 0.0, 0.0], atol=1e-9)
    turn = R_NED_DRB_SOUTH_BACK @ ahead[:, :3] @ start[:, :3].T @ R_NED_DRB_SOUTH_BACK.T  # NED frame
    assert abs(np.arctan2(turn[1, 0], turn[0, 0]) - 0.12) < 1e-6 and abs(turn[2, 2] - 1.0) < 1e-9
    with pytest.raises(ValueError, match="extrapolate_us"):
        model.carry(1_000_000, start, 1_600_000, extrapolate_us=-1)


def test_the_autopilots_absolute_pose_through_the_mount():
    model = MotionModel(r_body_camera=R_BODY_CAMERA)
    assert model.autopilot_c2w(1_000_000) is None  # no samples
    for t in (900_000, 1_100_000):
        c2w = constant_velocity(t)
        model.add_attitude(t, *_ned_body(c2w))
        model.add_local_position(t, *(R_NED_DRB_SOUTH_BACK @ c2w[:, 3]))
    np.testing.assert_allclose(model.autopilot_c2w(1_100_000), constant_velocity(1_100_000), atol=1e-9)
    mid = model.autopilot_c2w(1_000_000)  # interpolated: position linear, rotation geodesic
    np.testing.assert_allclose(mid[:, 3], 0.5 * (constant_velocity(900_000)[:, 3] + constant_velocity(1_100_000)[:, 3]), atol=1e-9)
    assert model.autopilot_c2w(5_000_000) is None  # beyond the samples


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-4, 0.01, 0.5, 2.0, np.pi - 2e-3, np.pi - 1e-6])
def test_numpy_so3_exp_and_log_match_the_geometry_module(angle):
    """The motion model's numpy exp / log (its per-lookup fast path) against the torch ones."""
    from latitude_edge.geometry import so3_log
    from latitude_edge.tracking.motion_model import _exp, _log

    rng = np.random.default_rng(3)
    for _ in range(20):
        axis = rng.normal(size=3)
        w = angle * axis / np.linalg.norm(axis)
        r = so3_exp(torch.from_numpy(w)).numpy()
        np.testing.assert_allclose(_exp(w), r, atol=1e-12)
        np.testing.assert_allclose(_exp(_log(r)), r, atol=1e-9)
        if angle < np.pi - 1e-3:  # near pi the axis sign is arbitrary: compare rotations only
            np.testing.assert_allclose(_log(r), so3_log(torch.from_numpy(r)).numpy(), atol=1e-9)
