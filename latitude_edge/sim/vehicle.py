"""A kinematic multirotor flying a :class:`~.mission.Mission`: the ground-truth trajectory.

Frames and units: local NED at the map origin (metres, m/s, m/s^2), body FRD, Euler 3-2-1
``(roll, pitch, yaw)`` radians with ``R_ned_body = Rz Ry Rx``; time in integer microseconds
since the flight start (``t_us = 0`` is the start of the mission's initial hover).

The model, deterministic and free of randomness:

1. *Carrot path*: the waypoint polyline with every corner replaced by a quadratic Bezier curve
   (tangent-continuous) of leg ``r tan(theta / 2)``, ``r = v^2 / LATERAL_ACCEL_M_S2``.
2. *Carrot speed* along it: the legs' speeds, at most ``sqrt(LATERAL_ACCEL_M_S2 / curvature)``,
   ramped at ``ALONG_ACCEL_M_S2``; the carrot starts and ends at rest.
3. *Carrot heading*: the track's heading, or the leg's held heading, turned at most
   ``YAW_RATE_LIMIT_DEG_S``.
4. *Vehicle* = three cascaded first-order lags of the carrot (``TAU_S``; heading ``TAU_YAW_S``),
   integrated with RK4 at ``STEP_US``. Position, velocity and acceleration are continuous, so
   the attitude is smooth.
5. *Attitude* from the thrust direction (differential flatness): the body down axis is
   ``-(a - g)`` normalised, the nose points at the heading as closely as the tilt allows.

Between samples (``STEP_US`` apart) the state is interpolated linearly; before the start and
after the end it is held (hover, zero acceleration at the start).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import matrix_to_euler321
from .mission import Mission

GRAVITY_M_S2 = 9.80665
LATERAL_ACCEL_M_S2 = 1.2
ALONG_ACCEL_M_S2 = 0.8
YAW_RATE_LIMIT_DEG_S = 20.0
TAU_S = 0.35
TAU_YAW_S = 0.8
STEP_US = 10_000
_PATH_STEP_M = 0.25
_CORNER_FRACTION = 0.4  # a corner uses at most this fraction of either adjacent leg


@dataclass(frozen=True)
class VehicleState:
    """The vehicle at ``t_us``: NED position (m), velocity (m/s), acceleration (m/s^2), heading
    ``yaw_rad`` and its rate (rad/s), ``r_ned_body`` (3, 3) and ``rpy_rad`` (3,) (3-2-1)."""

    t_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    r_ned_body: np.ndarray
    rpy_rad: np.ndarray


def attitude_from_acceleration(acceleration_ned_m_s2: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """``R_ned_body`` (..., 3, 3) of a multirotor accelerating at (..., 3) NED m/s^2 with heading (...)."""
    a = np.asarray(acceleration_ned_m_s2, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    thrust = a - np.array([0.0, 0.0, GRAVITY_M_S2])
    z_b = -thrust / np.linalg.norm(thrust, axis=-1, keepdims=True)
    x_c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b, axis=-1, keepdims=True)
    x_b = np.cross(y_b, z_b)
    return np.stack([x_b, y_b, z_b], -1)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples every ``STEP_US`` from ``t_us = 0``: position, velocity, acceleration (N, 3) NED,
    unwrapped ``yaw_rad`` (N,) and ``yaw_rate_rad_s`` (N,). ``flight_start_us``: when the vehicle
    leaves the first waypoint (the end of the initial hover)."""

    mission: str
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    flight_start_us: int

    @property
    def duration_us(self) -> int:
        """Time of the last sample (the vehicle hovers at the last waypoint from then on)."""
        return (len(self.yaw_rad) - 1) * STEP_US

    @property
    def t_us(self) -> np.ndarray:
        """Sample times (N,) int64 microseconds."""
        return np.arange(len(self.yaw_rad), dtype=np.int64) * STEP_US

    def _weights(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.clip(np.asarray(t_us, dtype=np.float64) / STEP_US, 0.0, len(self.yaw_rad) - 1)
        i0 = np.minimum(np.floor(x).astype(np.int64), len(self.yaw_rad) - 2)
        return i0, i0 + 1, x - i0

    def sample(self, t_us: np.ndarray) -> dict[str, np.ndarray]:
        """Interpolated states at times ``t_us`` (M,): the :class:`VehicleState` fields as arrays
        (``position_ned_m`` (M, 3), ..., ``r_ned_body`` (M, 3, 3), ``rpy_rad`` (M, 3))."""
        i0, i1, w = self._weights(t_us)
        lerp = lambda a: a[i0] + (a[i1] - a[i0]) * (w[:, None] if a.ndim == 2 else w)  # noqa: E731
        acc, yaw = lerp(self.acceleration_ned_m_s2), lerp(self.yaw_rad)
        r = attitude_from_acceleration(acc, yaw)
        return {
            "t_us": np.asarray(t_us, dtype=np.int64),
            "position_ned_m": lerp(self.position_ned_m), "velocity_ned_m_s": lerp(self.velocity_ned_m_s),
            "acceleration_ned_m_s2": acc, "yaw_rad": yaw, "yaw_rate_rad_s": lerp(self.yaw_rate_rad_s),
            "r_ned_body": r, "rpy_rad": matrix_to_euler321(torch.from_numpy(r)).numpy(),
        }

    def state(self, t_us: int) -> VehicleState:
        """The interpolated state at ``t_us`` (held before 0 and after :attr:`duration_us`)."""
        s = self.sample(np.array([int(t_us)]))
        return VehicleState(int(t_us), s["position_ned_m"][0], s["velocity_ned_m_s"][0], s["acceleration_ned_m_s2"][0],
                            float(s["yaw_rad"][0]), float(s["yaw_rate_rad_s"][0]), s["r_ned_body"][0], s["rpy_rad"][0])


@functools.lru_cache(maxsize=4)
def fly(mission: Mission) -> Trajectory:
    """Fly ``mission`` (deterministic; cached per mission)."""
    points, speed_limit, held_yaw = _carrot_path(mission)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    speed = _speed_profile(seg, np.minimum(speed_limit, _curvature_limit(points, seg)))
    path_t = np.concatenate([[0.0], np.cumsum(2 * seg / np.maximum(speed[1:] + speed[:-1], 1e-9))])
    heading = _carrot_heading(points, held_yaw)
    start_s = mission.start_hover_s
    end_s = start_s + path_t[-1] + 10 * max(TAU_S, TAU_YAW_S)
    t = np.arange(0.0, end_s + STEP_US * 1e-6, STEP_US * 1e-6)
    tau = np.array([TAU_S] * 3 + [TAU_YAW_S])
    carrot = np.stack([np.interp(t - start_s, path_t, c) for c in (*points.T, heading)], -1)
    carrot[:, 3] = _rate_limited(carrot[:, 3], math.radians(YAW_RATE_LIMIT_DEG_S) * STEP_US * 1e-6)
    p, v, a = _cascade(carrot, tau, STEP_US * 1e-6)
    return Trajectory(mission.name, p[:, :3], v[:, :3], a[:, :3], p[:, 3], v[:, 3], round(start_s * 1e6))


def _carrot_path(mission: Mission) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense points (M, 3) NED of the rounded polyline, each point's speed limit (M,) and held
    heading (M,) radians (NaN: along the track)."""
    wps = mission.waypoints
    verts = np.array([[w.north_m, w.east_m, -w.altitude_m] for w in wps])
    legs = np.diff(verts, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    dirs = legs / lengths[:, None]
    speeds = np.array([w.speed_m_s for w in wps[1:]])
    yaws = np.array([math.nan if w.yaw_deg is None else math.radians(w.yaw_deg) for w in wps[1:]])
    cut = np.zeros(len(verts))  # how far before/after each vertex the corner starts/ends
    for i in range(1, len(verts) - 1):
        theta = math.acos(float(np.clip(dirs[i - 1] @ dirs[i], -1.0, 1.0)))
        r = min(speeds[i - 1], speeds[i]) ** 2 / LATERAL_ACCEL_M_S2
        cut[i] = min(r * math.tan(theta / 2), _CORNER_FRACTION * min(lengths[i - 1], lengths[i]))
    pieces, limit, held = [], [], []
    for k in range(len(legs)):
        a = verts[k] + cut[k] * dirs[k]
        b = verts[k + 1] - cut[k + 1] * dirs[k]
        n = max(int(np.linalg.norm(b - a) / _PATH_STEP_M), 1)
        u = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
        pieces.append(a + u * (b - a))
        limit.append(np.full(n, speeds[k]))
        held.append(np.full(n, yaws[k]))
        if k + 1 < len(legs):  # corner at vertex k+1: Bezier from b via the vertex to the next leg
            c = verts[k + 1] + cut[k + 1] * dirs[k + 1]
            m = max(int(2 * cut[k + 1] / _PATH_STEP_M), 2)
            u = np.linspace(0.0, 1.0, m, endpoint=False)[:, None]
            pieces.append((1 - u) ** 2 * b + 2 * u * (1 - u) * verts[k + 1] + u ** 2 * c)
            limit.append(np.full(m, min(speeds[k], speeds[k + 1])))
            held.append(np.where(u[:, 0] < 0.5, yaws[k], yaws[k + 1]))
    pieces.append(verts[-1:])
    limit.append(speeds[-1:])
    held.append(yaws[-1:])
    return np.concatenate(pieces), np.concatenate(limit), np.concatenate(held)


def _curvature_limit(points: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """``sqrt(LATERAL_ACCEL / curvature)`` per point (inf on straight stretches)."""
    d = np.diff(points, axis=0) / np.maximum(seg, 1e-12)[:, None]
    turn = np.arccos(np.clip((d[1:] * d[:-1]).sum(1), -1.0, 1.0))
    kappa = np.concatenate([[0.0], turn / np.maximum(0.5 * (seg[1:] + seg[:-1]), 1e-9), [0.0]])
    kappa = np.convolve(kappa, np.ones(5) / 5, mode="same")
    return np.sqrt(LATERAL_ACCEL_M_S2 / np.maximum(kappa, 1e-9))


def _speed_profile(seg: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Speeds (M,) at most ``limit``, ramped at ``ALONG_ACCEL_M_S2``, zero at both ends."""
    v = np.array(limit, dtype=np.float64)
    v[0] = v[-1] = 0.0
    for j in range(1, len(v)):
        v[j] = min(v[j], math.sqrt(v[j - 1] ** 2 + 2 * ALONG_ACCEL_M_S2 * seg[j - 1]))
    for j in range(len(v) - 2, -1, -1):
        v[j] = min(v[j], math.sqrt(v[j + 1] ** 2 + 2 * ALONG_ACCEL_M_S2 * seg[j]))
    return v


def _carrot_heading(points: np.ndarray, held_yaw: np.ndarray) -> np.ndarray:
    """Unwrapped heading (M,) radians: the track's, or the held one (nearest turn to the track)."""
    d = np.diff(points, axis=0)
    track = np.arctan2(d[:, 1], d[:, 0])
    track = np.unwrap(np.concatenate([track, track[-1:]]))
    out = np.where(np.isnan(held_yaw), track, held_yaw)
    # Unwrap the held headings onto the running value so the carrot never spins the long way.
    for j in range(1, len(out)):
        out[j] = out[j - 1] + (out[j] - out[j - 1] + math.pi) % (2 * math.pi) - math.pi
    return out


def _rate_limited(x: np.ndarray, max_step: float) -> np.ndarray:
    """``x`` (N,) followed with steps of at most ``max_step``."""
    out = np.empty_like(x)
    out[0] = x[0]
    for k in range(1, len(x)):
        out[k] = out[k - 1] + min(max(x[k] - out[k - 1], -max_step), max_step)
    return out


def _cascade(u: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three first-order lags in series, input ``u`` (N, C) sampled every ``dt`` s, time
    constants ``tau`` (C,), starting at rest on ``u[0]``; RK4 with the input linearly
    interpolated. Returns the output, its first and second derivatives, each (N, C)."""
    def deriv(x: np.ndarray, ui: np.ndarray) -> np.ndarray:
        return (np.stack([ui, x[0], x[1]]) - x) / tau

    x = np.stack([u[0]] * 3)
    out_p, out_v, out_a = (np.empty_like(u) for _ in range(3))
    for k in range(len(u)):
        dx = deriv(x, u[k])
        out_p[k], out_v[k], out_a[k] = x[2], dx[2], (dx[1] - dx[2]) / tau
        if k + 1 == len(u):
            break
        mid = 0.5 * (u[k] + u[k + 1])
        k1 = dx
        k2 = deriv(x + 0.5 * dt * k1, mid)
        k3 = deriv(x + 0.5 * dt * k2, mid)
        k4 = deriv(x + dt * k3, u[k + 1])
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out_p, out_v, out_a
