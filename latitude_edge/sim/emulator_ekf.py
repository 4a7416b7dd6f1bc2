"""The autopilot emulator's navigation filter: a small stand-in for ArduPilot's EKF3.

States (11, local NED, SI units): position ``p`` (3, m), velocity ``v`` (3, m/s), accelerometer
bias ``b_a`` (3, m/s^2), heading ``yaw`` (rad) and yaw-gyro bias ``b_g`` (rad/s). The model is
linear, so this is a plain Kalman filter:

    p' = p + v dt + (a_m - b_a) dt^2 / 2,   v' = v + (a_m - b_a) dt,   yaw' = yaw + (w_m - b_g) dt

predicted from IMU-like samples ``a_m`` (NED acceleration, m/s^2) and ``w_m`` (heading rate,
rad/s), and corrected by external-navigation poses (position + yaw) with the noise the caller
derives from the VISION_POSITION_ESTIMATE covariance, and optionally by *aiding* at the newest
step: velocity measurements (an optical-flow sensor, :meth:`NavFilter.fuse_velocity`), compass
headings (:meth:`NavFilter.fuse_heading`) and barometric heights (:meth:`NavFilter.fuse_height`).
With a barometer as the height source (EKF3's ``EK3_SRC1_POSZ = 1``, ArduPilot's advice for
non-GPS flight) the caller fuses poses horizontally only (``fuse_pose(..., height=False)``): their
down component is neither fused nor snapped, so the filter's height never follows the poses. With velocity aiding the filter dead-reckons
a *relative* position from where it booted (its estimate exists from then on); the first
absolute pose snaps position and heading to it, as EKF3 resets to a new position source.

Delayed measurements: every prediction step is kept for ``history_us``; a measurement for time
``t`` rewinds to the last step at or before ``t`` (the oldest one if ``t`` is older, as EKF3
clamps to its oldest IMU sample), fuses there and replays the stored inputs up to now, which is
exact for a linear filter (aiding measurements are stored with their step and applied again on
the way). The innovation gate rejects position innovations beyond
``gate_sigma`` standard deviations (horizontal and vertical tested apart, as EKF3's
``EK3_POS_I_GATE``). A reset (the first sample, or a ``reset_counter`` change) snaps position and
heading to the measurement without gating, as EKF3's ``ResetPositionNE``/``ResetPositionD``.
Times are integer microseconds on the caller's clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

_P, _V, _BA, _YAW, _BG = slice(0, 3), slice(3, 6), slice(6, 9), 9, 10
_NORTH_EAST, _DOWN, _VELOCITY = [0, 1], [2], [3, 4, 5]  # state indices of the linear measurements
_N = 11


@dataclass(frozen=True)
class FilterParams:
    """Process noise (per axis, 1 sigma) and the filter's initial uncertainties."""

    accel_noise_m_s2: float = 0.05
    accel_bias_walk_m_s2_sqrt_s: float = 0.002
    gyro_noise_rad_s: float = 0.003
    gyro_bias_walk_rad_s_sqrt_s: float = 0.0002
    initial_velocity_sigma_m_s: float = 1.0
    initial_accel_bias_sigma_m_s2: float = 0.1
    initial_gyro_bias_sigma_rad_s: float = 0.01
    gate_sigma: float = 5.0
    history_us: int = 600_000


@dataclass
class _Step:
    t_us: int
    x: np.ndarray
    p: np.ndarray
    accel: np.ndarray
    yaw_rate: float
    dt_s: float
    aiding: tuple[tuple[str, np.ndarray, float], ...] = ()  # ("velocity" | "heading" | "height", value, sigma) after the step


@dataclass(frozen=True)
class Estimate:
    """The filter's current estimate: NED position (m), velocity (m/s), heading (rad, wrapped)."""

    t_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float
    position_sigma_m: np.ndarray


def wrap_angle(a: float) -> float:
    """``a`` radians wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading_error_deg(yaw_rad: float, r_ned_body: np.ndarray) -> float:
    """|``yaw_rad`` - the heading of ``r_ned_body``| in degrees (wrapped, 0..180)."""
    return abs(math.degrees(wrap_angle(yaw_rad - math.atan2(r_ned_body[1, 0], r_ned_body[0, 0]))))


class NavFilter:
    """Prediction from IMU samples, delayed pose fusion, resets; not thread-safe."""

    def __init__(self, params: FilterParams = FilterParams()) -> None:
        self.params = params
        self._history: deque[_Step] = deque()
        self.position_initialised = False
        self.yaw_initialised = False
        self.velocity_aided = False

    def predict(self, t_us: int, accel_ned_m_s2: np.ndarray, yaw_rate_rad_s: float) -> None:
        """Advance to ``t_us`` with the IMU sample taken there (the first call only anchors time)."""
        accel = np.asarray(accel_ned_m_s2, dtype=np.float64)
        if not self._history:
            x, p = np.zeros(_N), self._initial_covariance()
            self._history.append(_Step(int(t_us), x, p, accel, float(yaw_rate_rad_s), 0.0))
            return
        last = self._history[-1]
        dt = max((t_us - last.t_us) * 1e-6, 0.0)
        x, p = self._propagate(last.x, last.p, accel, float(yaw_rate_rad_s), dt)
        self._history.append(_Step(int(t_us), x, p, accel, float(yaw_rate_rad_s), dt))
        while self._history[-1].t_us - self._history[0].t_us > self.params.history_us:
            self._history.popleft()

    def fuse_pose(self, t_us: int, position_ned_m: np.ndarray, yaw_rad: float | None, position_sigma_m: float,
                  yaw_sigma_rad: float, reset: bool, height: bool = True) -> str:
        """Fuse a pose measured at ``t_us``; returns ``reset``, ``fused`` or ``gated``.

        ``reset`` (or the first position) snaps position (and yaw, when given) to the measurement.
        ``yaw_rad = None`` fuses the position only; ``height = False`` its north and east only
        (another sensor is the height source).
        """
        if not self._history:
            raise RuntimeError("NavFilter.fuse_pose: predict() must run first")
        z = np.asarray(position_ned_m, dtype=np.float64)
        idx = max((i for i, s in enumerate(self._history) if s.t_us <= t_us), default=0)
        step = self._history[idx]
        x, p = step.x.copy(), step.p.copy()
        r_pos = position_sigma_m ** 2
        axes = _NORTH_EAST + _DOWN if height else _NORTH_EAST
        outcome = "fused"
        reset = reset or not self.position_initialised  # the first absolute position snaps position and heading
        if reset:
            x[axes], outcome = z[axes], "reset"
            p[axes, :], p[:, axes] = 0.0, 0.0
            p[axes, axes] = r_pos
            self.position_initialised = True
        else:
            x, p, gated = _update_position(x, p, z[axes], axes, r_pos, self.params.gate_sigma)
            if gated:
                outcome = "gated"
        if yaw_rad is not None:
            if reset or not self.yaw_initialised:
                x[_YAW] = yaw_rad
                p[_YAW, :], p[:, _YAW] = 0.0, 0.0
                p[_YAW, _YAW] = yaw_sigma_rad ** 2
                self.yaw_initialised = True
            elif outcome != "gated":
                x, p = _update_yaw(x, p, yaw_rad, yaw_sigma_rad ** 2)
        self._history[idx] = _Step(step.t_us, x, p, step.accel, step.yaw_rate, step.dt_s, step.aiding)
        for i in range(idx + 1, len(self._history)):
            s = self._history[i]
            x, p = self._propagate(x, p, s.accel, s.yaw_rate, s.dt_s)
            # After a snap the pose source owns the heading: compass readings since are dropped.
            aiding = tuple(a for a in s.aiding if not (reset and yaw_rad is not None and a[0] == "heading"))
            for kind, value, sigma in aiding:
                x, p = self._aid(x, p, kind, value, sigma)
            self._history[i] = _Step(s.t_us, x, p, s.accel, s.yaw_rate, s.dt_s, aiding)
        return outcome

    def fuse_velocity(self, velocity_ned_m_s: np.ndarray, sigma_m_s: float) -> None:
        """Fuse a velocity measurement (NED m/s, per-axis sigma) at the newest step."""
        self._add_aiding("velocity", np.asarray(velocity_ned_m_s, dtype=np.float64), sigma_m_s)
        self.velocity_aided = True

    def fuse_height(self, down_m: float, sigma_m: float) -> None:
        """Fuse a barometric height (NED down, metres) at the newest step."""
        self._add_aiding("height", np.array([float(down_m)]), sigma_m)

    def fuse_heading(self, yaw_rad: float, sigma_rad: float) -> None:
        """Fuse a compass heading (radians) at the newest step; the first one sets the heading."""
        if not self._history:
            raise RuntimeError("NavFilter.fuse_heading: predict() must run first")
        if not self.yaw_initialised:
            last = self._history[-1]
            last.x[_YAW] = yaw_rad
            last.p[_YAW, :], last.p[:, _YAW] = 0.0, 0.0
            last.p[_YAW, _YAW] = sigma_rad ** 2
            self.yaw_initialised = True
            return
        self._add_aiding("heading", np.array([yaw_rad]), sigma_rad)

    def _add_aiding(self, kind: str, value: np.ndarray, sigma: float) -> None:
        if not self._history:
            raise RuntimeError(f"NavFilter.fuse_{kind}: predict() must run first")
        last = self._history[-1]
        x, p = self._aid(last.x, last.p, kind, value, sigma)
        self._history[-1] = _Step(last.t_us, x, p, last.accel, last.yaw_rate, last.dt_s, last.aiding + ((kind, value, sigma),))

    @staticmethod
    def _aid(x: np.ndarray, p: np.ndarray, kind: str, value: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        if kind == "heading":
            return _update_yaw(x, p, float(value[0]), sigma ** 2)
        if kind == "height":
            return _update_linear(x, p, _DOWN, value, sigma ** 2)
        return _update_linear(x, p, _VELOCITY, value, sigma ** 2)

    def estimate(self) -> Estimate | None:
        """The current estimate, or ``None`` until a position has been fused (or, with velocity
        aiding, dead-reckoned: see :attr:`position_initialised` for whether it is absolute)."""
        if not self._history or not (self.position_initialised or self.velocity_aided):
            return None
        s = self._history[-1]
        return Estimate(s.t_us, s.x[_P].copy(), s.x[_V].copy(), wrap_angle(float(s.x[_YAW])),
                        np.sqrt(np.diag(s.p)[_P]))

    def _initial_covariance(self) -> np.ndarray:
        q = self.params
        diag = np.zeros(_N)
        diag[_P] = 1e6
        diag[_V] = q.initial_velocity_sigma_m_s ** 2
        diag[_BA] = q.initial_accel_bias_sigma_m_s2 ** 2
        diag[_YAW] = math.pi ** 2
        diag[_BG] = q.initial_gyro_bias_sigma_rad_s ** 2
        return np.diag(diag)

    def _propagate(self, x: np.ndarray, p: np.ndarray, accel: np.ndarray, yaw_rate: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        q = self.params
        f = np.eye(_N)
        f[_P, _V] = np.eye(3) * dt
        f[_P, _BA] = -np.eye(3) * 0.5 * dt * dt
        f[_V, _BA] = -np.eye(3) * dt
        f[_YAW, _BG] = -dt
        x = f @ x  # the bias terms; the inputs follow
        x[_P] += 0.5 * dt * dt * accel
        x[_V] += dt * accel
        x[_YAW] += dt * yaw_rate
        qd = np.zeros(_N)
        qd[_P] = (0.5 * dt * dt * q.accel_noise_m_s2) ** 2
        qd[_V] = (dt * q.accel_noise_m_s2) ** 2
        qd[_BA] = q.accel_bias_walk_m_s2_sqrt_s ** 2 * dt
        qd[_YAW] = (dt * q.gyro_noise_rad_s) ** 2
        qd[_BG] = q.gyro_bias_walk_rad_s_sqrt_s ** 2 * dt
        return x, f @ p @ f.T + np.diag(qd)


def _update_position(x: np.ndarray, p: np.ndarray, z: np.ndarray, axes: list[int], r: float,
                     gate: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """Position update of the state's ``axes`` (north and east, and down when given), gated."""
    innovation = z - x[axes]
    var = p[axes, axes] + r
    horizontal = (innovation[0] ** 2 + innovation[1] ** 2) / (gate ** 2 * (var[0] + var[1]))
    vertical = innovation[2] ** 2 / (gate ** 2 * var[2]) if len(axes) == 3 else 0.0
    if horizontal > 1.0 or vertical > 1.0:
        return x, p, True
    x, p = _update_linear(x, p, axes, z, r)
    return x, p, False


def _update_linear(x: np.ndarray, p: np.ndarray, axes: list[int], z: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with a direct measurement ``z`` of the state's ``axes`` (noise variance ``r`` each)."""
    h = np.zeros((len(axes), _N))
    h[np.arange(len(axes)), axes] = 1.0
    s = h @ p @ h.T + np.eye(len(axes)) * r
    k = p @ h.T @ np.linalg.inv(s)
    x = x + k @ (z - x[axes])
    p = (np.eye(_N) - k @ h) @ p
    return x, 0.5 * (p + p.T)


def _update_yaw(x: np.ndarray, p: np.ndarray, yaw: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    innovation = wrap_angle(yaw - x[_YAW])
    s = p[_YAW, _YAW] + r
    k = p[:, _YAW] / s
    x = x + k * innovation
    p = p - np.outer(k, p[_YAW, :])
    return x, 0.5 * (p + p.T)
