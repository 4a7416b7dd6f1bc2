"""The emulator's navigation filter: delayed fusion, gating, resets, heading wrap."""

from __future__ import annotations

import math

import numpy as np

from latitude_edge.sim.emulator_ekf import FilterParams, NavFilter

STEP_US = 20_000
SPEED = np.array([5.0, 0.0, 0.0])


def _run(delay_us: int, stamp_at_capture: bool, seconds: float = 6.0, seed: int = 0) -> float:
    """Fly straight north at 5 m/s; position fixes captured every 100 ms arrive ``delay_us``
    later and are fused at their capture time (or, wrongly, at arrival). Final position error (m)."""
    rng = np.random.default_rng(seed)
    f = NavFilter()
    pending: list[tuple[int, np.ndarray]] = []
    for k in range(int(seconds * 1e6 / STEP_US)):
        t = k * STEP_US
        f.predict(t, rng.normal(0.0, 0.05, 3), 0.0)
        if k % 5 == 0:
            pending.append((t, SPEED * t * 1e-6 + rng.normal(0.0, 0.2, 3)))
        while pending and pending[0][0] + delay_us <= t:
            capture, z = pending.pop(0)
            f.fuse_pose(capture if stamp_at_capture else t, z, None, 0.2, 0.1, reset=False)
    est = f.estimate()
    return float(np.linalg.norm(est.position_ned_m - SPEED * est.t_us * 1e-6))


def test_delayed_fixes_fused_at_their_capture_time() -> None:
    right = _run(200_000, stamp_at_capture=True)
    wrong = _run(200_000, stamp_at_capture=False)
    assert right < 0.3
    assert wrong > 0.6  # fusing a 200 ms old fix as current lags by about speed x delay (1 m)


def test_gate_reset_and_estimate() -> None:
    f = NavFilter(FilterParams(gate_sigma=5.0))
    assert f.estimate() is None
    for k in range(50):
        f.predict(k * STEP_US, np.zeros(3), 0.0)
        if k % 5 == 0:
            outcome = f.fuse_pose(k * STEP_US, np.array([10.0, 20.0, -50.0]), 0.5, 0.2, 0.1, reset=False)
            assert outcome == ("reset" if k == 0 else "fused")
    est = f.estimate()
    np.testing.assert_allclose(est.position_ned_m, [10.0, 20.0, -50.0], atol=0.05)
    assert f.fuse_pose(49 * STEP_US, np.array([60.0, 20.0, -50.0]), None, 0.2, 0.1, reset=False) == "gated"
    np.testing.assert_allclose(f.estimate().position_ned_m, est.position_ned_m, atol=1e-9)
    assert f.fuse_pose(49 * STEP_US, np.array([60.0, 20.0, -50.0]), None, 0.2, 0.1, reset=True) == "reset"
    np.testing.assert_allclose(f.estimate().position_ned_m, [60.0, 20.0, -50.0], atol=1e-9)


def test_heading_fusion_wraps_and_tracks_the_gyro_bias() -> None:
    f = NavFilter()
    yaw = math.pi - 0.05
    rate, bias = 0.02, 0.01  # the vehicle turns at 0.02 rad/s; the gyro reads 0.01 rad/s high
    for k in range(1500):
        t = k * STEP_US
        f.predict(t, np.zeros(3), rate + bias)
        if k % 5 == 0:
            truth = (yaw + rate * t * 1e-6 + math.pi) % (2 * math.pi) - math.pi  # crosses +-pi
            f.fuse_pose(t, np.zeros(3), truth, 0.2, math.radians(5), reset=False)
    truth = (yaw + rate * 1499 * STEP_US * 1e-6 + math.pi) % (2 * math.pi) - math.pi
    err = (f.estimate().yaw_rad - truth + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < math.radians(1.0)


def test_velocity_aiding_dead_reckons_then_the_first_pose_snaps() -> None:
    """Optical flow + compass before vision: a relative estimate from boot; the first absolute
    pose (fused 100 ms in the past) snaps position and heading, and the compass readings of
    the replayed steps do not pull the heading back."""
    rng = np.random.default_rng(1)
    f = NavFilter()
    compass_offset = math.radians(3.0)
    for k in range(300):  # 6 s north at 5 m/s, heading 0
        t = k * STEP_US
        f.predict(t, rng.normal(0.0, 0.05, 3), 0.0)
        if k % 5 == 0:
            f.fuse_heading(compass_offset, math.radians(1.0))
            f.fuse_velocity(SPEED + rng.normal(0.0, 0.1, 3), 0.1)
    est = f.estimate()
    assert est is not None and not f.position_initialised and f.velocity_aided
    np.testing.assert_allclose(est.position_ned_m, SPEED * est.t_us * 1e-6, atol=0.5)  # relative to where it booted
    assert abs(est.yaw_rad - compass_offset) < math.radians(0.5)
    assert f.fuse_pose(est.t_us - 100_000, np.array([100.0, 50.0, -70.0]), 0.01, 0.3, math.radians(5), reset=False) == "reset"
    after = f.estimate()
    assert f.position_initialised
    np.testing.assert_allclose(after.position_ned_m, [100.5, 50.0, -70.0], atol=0.1)  # 100 ms on at 5 m/s
    assert abs(after.yaw_rad - 0.01) < math.radians(0.1)


def test_barometer_as_height_source_keeps_the_height_off_the_poses() -> None:
    """Poses fused north/east only (``height=False``) beside barometric heights: a pose stream
    whose height slides 4 m leaves the filter at the barometer's height, while the same stream
    fused in 3D pulls it; the horizontal follows the poses either way, and a reset snaps north
    and east only."""
    finals = {}
    for height in (True, False):
        rng = np.random.default_rng(2)
        f = NavFilter()
        for k in range(500):  # 10 s north at 5 m/s at 50 m; the poses' height slides up 1 m/s from 5 s
            t = k * STEP_US
            f.predict(t, rng.normal(0.0, 0.05, 3), 0.0)
            truth = np.array([5.0 * t * 1e-6, 0.0, -50.0])
            if k % 5 == 0:
                f.fuse_velocity(SPEED + rng.normal(0.0, 0.1, 3), 0.1)
                if not height:
                    f.fuse_height(-50.0 + rng.normal(0.0, 0.15), 0.15)
            if k % 4 == 0:
                slide = np.array([0.0, 0.0, -min(max(t * 1e-6 - 5.0, 0.0), 4.0)])
                outcome = f.fuse_pose(t, truth + slide + rng.normal(0.0, 0.2, 3), None, 0.4, 0.1, reset=False, height=height)
                assert outcome != "gated" or height  # 3D, the sliding height may trip the vertical gate
        finals[height] = f.estimate().position_ned_m - truth
    assert abs(finals[False][2]) < 0.3 and finals[True][2] < -1.0, finals
    assert np.all(np.abs(finals[False][:2]) < 0.3)
    f.fuse_height(-50.0, 0.15)
    assert f.fuse_pose(f.estimate().t_us, np.array([0.0, 10.0, -80.0]), None, 0.4, 0.1, reset=True, height=False) == "reset"
    np.testing.assert_allclose(f.estimate().position_ned_m[:2], [0.0, 10.0], atol=1e-9)
    assert abs(f.estimate().position_ned_m[2] + 50.0) < 0.5
