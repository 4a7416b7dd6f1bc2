"""Missions, the kinematic vehicle, the sim clock and the camera pose of the simulated world."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from latitude_edge.config import MountSection
from latitude_edge.daemon.autopilot_pose import body_pose
from latitude_edge.frames import GeoReference
from latitude_edge.geometry import so3_exp
from latitude_edge.links.clock import Clock
from latitude_edge.sim.camera_publisher import camera_c2w
from latitude_edge.sim.mission import ALTITUDE_BAND_M, PRESETS, Mission, Waypoint, mission
from latitude_edge.sim.sim_clock import SimClock
from latitude_edge.sim.vehicle import STEP_US, YAW_RATE_LIMIT_DEG_S, attitude_from_acceleration, fly
from latitude_export import survey


@pytest.fixture(scope="module", params=sorted(PRESETS))
def flown(request):
    m = mission(request.param)
    tr = fly(m)
    return m, tr, tr.sample(tr.t_us)


def test_preset_durations_and_speeds(flown) -> None:
    m, tr, s = flown
    duration = tr.duration_us * 1e-6
    assert {"demo": (160, 200), "ci": (55, 75)}[m.name][0] <= duration <= {"demo": (160, 200), "ci": (55, 75)}[m.name][1]
    speed = np.linalg.norm(s["velocity_ned_m_s"], axis=1)
    assert speed.max() <= 8.0
    cruising = speed[speed > 0.5]
    assert np.mean((cruising >= 3.0) & (cruising <= 8.0)) > 0.8  # ramps and corners aside, 3-8 m/s
    if m.name == "demo":
        assert 4.5 <= cruising.mean() <= 5.5
    assert tr.flight_start_us == round(m.start_hover_s * 1e6)
    assert np.all(speed[: tr.flight_start_us // STEP_US] < 1e-9)  # hovering at the start
    assert speed[-1] < 1e-3


def test_altitude_band_is_the_surveys_and_clears_the_city(flown, city) -> None:
    default = survey.PRESETS["default"]
    assert ALTITUDE_BAND_M == (min(default.altitudes_m), max(default.altitudes_m))
    _, _, s = flown
    p = s["position_ned_m"][::20]
    altitude = -p[:, 2]
    assert ALTITUDE_BAND_M[0] <= altitude.min() and altitude.max() <= ALTITUDE_BAND_M[1]
    assert altitude.max() - altitude.min() >= 5.0  # it climbs and descends
    ring = np.linspace(-survey.CLEARANCE_RADIUS_M, survey.CLEARANCE_RADIUS_M, 5)
    below = city.height_at(p[:, 1, None, None] + ring[:, None], -p[:, 0, None, None] + ring[None, :]).max(axis=(1, 2))
    assert (altitude - below).min() >= survey.CLEARANCE_M
    reach = city.extent_m * (1 - survey.EDGE_MARGIN)
    assert np.abs(p[:, :2]).max() <= reach


def test_motion_is_smooth_and_consistent(flown) -> None:
    _, _, s = flown
    dt = STEP_US * 1e-6
    p, v, a = s["position_ned_m"], s["velocity_ned_m_s"], s["acceleration_ned_m_s2"]
    assert np.abs(np.diff(p, axis=0) / dt - 0.5 * (v[1:] + v[:-1])).max() < 1e-4
    assert np.abs(np.diff(v, axis=0) / dt - 0.5 * (a[1:] + a[:-1])).max() < 1e-3
    assert np.abs(np.diff(a, axis=0)).max() < 0.05  # continuous acceleration: no attitude steps
    rpy = np.degrees(s["rpy_rad"])
    assert np.abs(rpy[:, :2]).max() < 10.0
    assert np.degrees(np.abs(np.diff(s["rpy_rad"][:, :2], axis=0))).max() / dt < 10.0
    assert np.degrees(np.abs(s["yaw_rate_rad_s"])).max() <= YAW_RATE_LIMIT_DEG_S + 0.5
    assert np.abs(np.diff(s["yaw_rad"]) / dt - 0.5 * (s["yaw_rate_rad_s"][1:] + s["yaw_rate_rad_s"][:-1])).max() < 1e-3


def test_yaw_along_track_or_held() -> None:
    tr = fly(mission("ci"))
    s = tr.sample(tr.t_us)
    v = s["velocity_ned_m_s"]
    track = np.arctan2(v[:, 1], v[:, 0])
    err = np.degrees(np.abs((s["rpy_rad"][:, 2] - track + np.pi) % (2 * np.pi) - np.pi))
    t = tr.t_us * 1e-6
    first_leg = (t > 8.0) & (t < 16.0)  # cruising east, nose along the track
    assert err[first_leg].max() < 3.0
    last_leg = (t > 45.0) & (t < 52.0)  # flying west with the heading held north
    assert np.degrees(np.abs(s["rpy_rad"][last_leg, 2])).max() < 2.0
    assert np.degrees(np.abs(track[last_leg])).min() > 80.0


def test_attitude_from_acceleration() -> None:
    hover = attitude_from_acceleration(np.zeros(3), np.array(0.3))
    expected = so3_exp(torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)).numpy()
    np.testing.assert_allclose(hover, expected, atol=1e-12)
    forward = attitude_from_acceleration(np.array([2.0, 0.0, 0.0]), np.array(0.0))
    assert forward[2, 0] > 0.1  # the nose (body x) points below the horizon: pitch down to accelerate
    np.testing.assert_allclose(forward @ forward.T, np.eye(3), atol=1e-12)
    thrust_axis = -forward[:, 2]
    np.testing.assert_allclose(thrust_axis, np.array([2.0, 0.0, -9.80665]) / np.hypot(2.0, 9.80665), atol=1e-12)


def test_deterministic_interpolated_and_held() -> None:
    m = mission("ci")
    a = fly.__wrapped__(m)
    b = fly.__wrapped__(m)
    np.testing.assert_array_equal(a.position_ned_m, b.position_ned_m)
    assert a.t_us.dtype == np.int64 and a.t_us[1] == STEP_US
    mid = a.state(25 * STEP_US + STEP_US // 2)
    np.testing.assert_allclose(mid.position_ned_m, 0.5 * (a.position_ned_m[25] + a.position_ned_m[26]), atol=1e-12)
    np.testing.assert_allclose(a.state(-5_000_000).position_ned_m, a.position_ned_m[0])
    np.testing.assert_allclose(a.state(a.duration_us + 10**7).position_ned_m, a.position_ned_m[-1])


def test_mission_validation() -> None:
    wp = (Waypoint(0.0, 0.0, 70.0), Waypoint(50.0, 0.0, 70.0))
    with pytest.raises(ValueError, match=r"mission 'x' waypoint 1: altitude_m 100\.0 outside the survey band"):
        Mission("x", (wp[0], Waypoint(50.0, 0.0, 100.0)))
    with pytest.raises(ValueError, match=r"waypoint 1: speed_m_s 12\.0 outside 3-8 m/s"):
        Mission("x", (wp[0], dataclasses.replace(wp[1], speed_m_s=12.0)))
    with pytest.raises(ValueError, match="waypoints 0 and 1 coincide"):
        Mission("x", (wp[0], wp[0]))
    with pytest.raises(ValueError, match="at least 2 waypoints"):
        Mission("x", wp[:1])
    with pytest.raises(ValueError, match=r"mission: expected one of \['ci', 'demo'\]"):
        mission("long")


def test_sim_clock() -> None:
    clock = SimClock(Clock("monotonic"))
    assert clock.sim_us() == 0 and clock.start_us is None
    with pytest.raises(RuntimeError, match="has not started"):
        clock.daemon_us(0)
    start = clock.start(clock.now_us() + 1_000_000)
    assert clock.sim_us() == 0  # a start in the future: still hovering
    assert clock.daemon_us(1234) == start + 1234 and clock.sim_us(start + 1234) == 1234
    with pytest.raises(RuntimeError, match="already started"):
        clock.start()


@pytest.mark.parametrize("report_point", ["vehicle", "camera"])
def test_camera_pose_round_trips_through_the_daemon_conversion(report_point: str) -> None:
    tilt = so3_exp(torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64)).numpy()  # a camera tilted 17 deg
    nadir = np.asarray(MountSection().r_body_camera)
    mount = MountSection(r_body_camera=tuple(map(tuple, (tilt @ nadir).tolist())), t_body_camera_m=(0.2, -0.1, 0.15),
                         report_point=report_point)
    geo = GeoReference(47.0, 8.0, 400.0)
    s = fly(mission("demo")).state(60_000_000)
    pose = body_pose(camera_c2w(s.position_ned_m, s.r_ned_body, mount, geo), None, geo, mount)
    expected = s.position_ned_m + (s.r_ned_body @ np.array(mount.t_body_camera_m) if report_point == "camera" else 0.0)
    np.testing.assert_allclose(pose.position_ned_m, expected, atol=1e-9)
    np.testing.assert_allclose(pose.r_ned_body, s.r_ned_body, atol=1e-12)
    np.testing.assert_allclose(pose.rpy_rad, s.rpy_rad, atol=1e-9)
    assert math.isclose(float(camera_c2w(s.position_ned_m, s.r_ned_body, MountSection(), geo)[0, 3]), float(s.position_ned_m[2]))
