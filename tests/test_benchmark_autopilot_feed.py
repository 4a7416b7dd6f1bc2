"""The simulated autopilot of offline tracking runs: its error model and what the motion model makes of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.benchmark.autopilot_feed import AutopilotNoise, TrackAutopilot
from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.geometry import matrix_to_euler321
from latitude_edge.tracking.motion_model import SOURCE_ATTITUDE, SOURCE_POSITION
from test_refine_scene import c2w_at

#: A nadir mount: image top at the nose (the demo's).
MOUNT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
TRUTHS = [c2w_at([-60.0, 0.5 * k, 1.0 * k], yaw_deg=0.5 * k) for k in range(50)]
TIMES = [100_000 * k for k in range(50)]


def _truth_rpy(c2w):
    return matrix_to_euler321(torch.from_numpy(R_NED_DRB_SOUTH_BACK @ c2w[:, :3] @ MOUNT.T)).numpy()


def test_samples_follow_the_truth_with_the_emulators_errors():
    feed = TrackAutopilot(R_NED_DRB_SOUTH_BACK, MOUNT).simulate(TRUTHS, TIMES, seed=0)
    noise = AutopilotNoise()
    rpy = np.stack([_truth_rpy(c) for c in TRUTHS])
    tilt = np.degrees(feed.rpy_rad[:, :2] - rpy[:, :2])
    assert np.allclose(tilt.mean(0), noise.attitude_bias_deg, atol=0.02) and tilt.std() < 3 * noise.attitude_noise_deg
    yaw_drift = np.degrees(feed.rpy_rad[-1, 2] - rpy[-1, 2])  # 4.9 s of a 0.002 rad/s gyro bias: 0.56 deg
    assert yaw_drift == pytest.approx(np.degrees(noise.gyro_bias_rad_s * 4.9), abs=0.1)
    ned = np.stack([R_NED_DRB_SOUTH_BACK @ c[:, 3] for c in TRUTHS])
    drift = np.linalg.norm(feed.position_ned_m - ned, axis=1)
    assert drift[0] < 0.05 and 0 < drift[-1] < 1.0  # a random walk, not a copy, and not a runaway
    again = TrackAutopilot(R_NED_DRB_SOUTH_BACK, MOUNT).simulate(TRUTHS, TIMES, seed=0)
    assert np.array_equal(again.rpy_rad, feed.rpy_rad) and np.array_equal(again.position_ned_m, feed.position_ned_m)


def test_the_motion_model_predicts_from_the_simulated_increments():
    setup = TrackAutopilot(R_NED_DRB_SOUTH_BACK, MOUNT)
    feed = setup.simulate(TRUTHS, TIMES, seed=1)
    motion = setup.motion_model()
    for k in (0, 1):
        feed.feed(motion, k)
    motion.add_estimate(TIMES[0], TRUTHS[0])
    prediction = motion.predict(TIMES[1])
    assert prediction.rotation == SOURCE_ATTITUDE and prediction.translation == SOURCE_POSITION
    assert np.linalg.norm(prediction.c2w[:, 3] - TRUTHS[1][:, 3]) < 0.05


def test_mismatched_inputs_are_refused():
    with pytest.raises(ValueError, match="as many times as poses"):
        TrackAutopilot(R_NED_DRB_SOUTH_BACK, MOUNT).simulate(TRUTHS, TIMES[:3], seed=0)
