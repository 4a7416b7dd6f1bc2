"""A simulated autopilot for offline tracking runs: ATTITUDE and LOCAL_POSITION_NED from true poses.

The daemon always tracks with the autopilot's attitude (tilt prior, gyro-driven rotation
increments) and delta odometry (position increments, height prior); a benchmark that tracks
without them measures a tracker nobody flies. :class:`SimulatedAutopilot` turns the true camera
poses of a video into what the autopilot emulator (:mod:`latitude_edge.sim.autopilot_emulator`)
would stream, with its error model and defaults:

- ATTITUDE roll / pitch: the truth plus a constant bias (``attitude_bias_deg``) and white noise
  (``attitude_noise_deg``); yaw: the truth plus the drift of a biased gyro
  (``gyro_bias_rad_s`` x time since the first frame) and white gyro noise integrated per frame;
  yawspeed: that yaw's rate (central differences);
- LOCAL_POSITION_NED: the truth plus a random walk of the optical-flow velocity noise
  (``velocity_noise_m_s`` white per axis, integrated over the frame interval) and its horizontal
  scale error (``scale_error`` x distance flown), with the velocity from the true motion.

Frames: true poses are metric DRB c2w (3, 4); ``r_ned_drb`` (3, 3) DRB -> NED;
``r_body_camera`` (3, 3) camera axes -> body FRD (the daemon's ``[mount]``). Times microseconds.
Everything is seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import matrix_to_euler321
from ..sim.autopilot_emulator import EmulatorParams, OdometryParams
from ..sim.emulator_ekf import FilterParams
from ..tracking import MotionModel

_EMULATOR, _ODOMETRY, _FILTER = EmulatorParams(), OdometryParams(), FilterParams()


@dataclass(frozen=True)
class AutopilotNoise:
    """The error model (see the module docstring); defaults are the demo emulator's."""

    attitude_bias_deg: tuple[float, float] = _EMULATOR.attitude_bias_deg
    attitude_noise_deg: float = _EMULATOR.attitude_noise_deg
    gyro_bias_rad_s: float = _EMULATOR.gyro_bias_rad_s
    gyro_noise_rad_s: float = _FILTER.gyro_noise_rad_s
    velocity_noise_m_s: float = _ODOMETRY.velocity_noise_m_s
    scale_error: float = _ODOMETRY.scale_error

    def to_dict(self) -> dict[str, float | list[float]]:
        """JSON-ready form."""
        return {"attitude_bias_deg": list(self.attitude_bias_deg), "attitude_noise_deg": self.attitude_noise_deg,
                "gyro_bias_rad_s": self.gyro_bias_rad_s, "gyro_noise_rad_s": self.gyro_noise_rad_s,
                "velocity_noise_m_s": self.velocity_noise_m_s, "scale_error": self.scale_error}


@dataclass(frozen=True)
class TrackAutopilot:
    """What a tracking run needs to simulate the autopilot: the map's ``r_ned_drb`` and the
    camera mount ``r_body_camera`` (both (3, 3), from a daemon config) and the ``noise``."""

    r_ned_drb: np.ndarray
    r_body_camera: np.ndarray
    noise: AutopilotNoise = AutopilotNoise()

    def motion_model(self) -> MotionModel:
        """An empty motion model with these frames."""
        return MotionModel(self.r_ned_drb, self.r_body_camera)

    def simulate(self, truths: list[np.ndarray], times_us: list[int], seed: int) -> SimulatedAutopilot:
        """The autopilot's samples along ``truths`` at ``times_us``."""
        return SimulatedAutopilot(truths, times_us, self.r_ned_drb, self.r_body_camera, self.noise, seed)


class SimulatedAutopilot:
    """The autopilot's samples at the times ``times_us`` (N,) of the true poses ``truths`` (N, 3, 4)."""

    def __init__(self, truths: list[np.ndarray], times_us: list[int], r_ned_drb: np.ndarray, r_body_camera: np.ndarray,
                 noise: AutopilotNoise = AutopilotNoise(), seed: int = 0) -> None:
        if len(truths) != len(times_us) or len(truths) < 2:
            raise ValueError(f"simulated autopilot: expected as many times as poses (>= 2), got {len(times_us)} and {len(truths)}")
        rng = np.random.default_rng([seed, 7])
        t_s = (np.asarray(times_us, dtype=np.float64) - times_us[0]) * 1e-6
        dt = np.diff(t_s, prepend=t_s[0])
        ned = np.stack([r_ned_drb @ c2w[:, 3] for c2w in truths])
        step = np.diff(ned, axis=0, prepend=ned[:1])
        walk = rng.normal(0.0, 1.0, ned.shape) * (noise.velocity_noise_m_s * dt)[:, None]
        walk[:, :2] += noise.scale_error * step[:, :2]
        self.position_ned_m = ned + np.cumsum(walk, axis=0)
        self.velocity_ned_m_s = np.gradient(ned, t_s, axis=0)
        rpy = np.stack([matrix_to_euler321(torch.from_numpy(r_ned_drb @ c2w[:, :3] @ r_body_camera.T)).numpy() for c2w in truths])
        rpy[:, :2] += np.radians(noise.attitude_bias_deg) + rng.normal(0.0, np.radians(noise.attitude_noise_deg), (len(truths), 2))
        gyro_walk = np.cumsum(rng.normal(0.0, 1.0, len(truths)) * noise.gyro_noise_rad_s * dt)
        rpy[:, 2] = (rpy[:, 2] + noise.gyro_bias_rad_s * t_s + gyro_walk + np.pi) % (2 * np.pi) - np.pi
        self.rpy_rad = rpy
        self.yaw_rate_rad_s = np.gradient(np.unwrap(rpy[:, 2]), t_s) if len(t_s) > 1 else np.zeros(len(t_s))  # ATTITUDE's yawspeed
        self.times_us = [int(t) for t in times_us]

    def feed(self, motion: MotionModel, k: int) -> None:
        """Hand the motion model the samples of pose ``k`` (what has arrived when frame ``k`` is processed)."""
        t = self.times_us[k]
        motion.add_attitude(t, *(float(v) for v in self.rpy_rad[k]), yaw_rate=float(self.yaw_rate_rad_s[k]))
        motion.add_local_position(t, *(float(v) for v in self.position_ned_m[k]), velocity=tuple(float(v) for v in self.velocity_ned_m_s[k]))
