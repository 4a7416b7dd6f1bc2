"""An ArduPilot-like autopilot on a real MAVLink 2 UDP endpoint, for the demo and SITL tests.

It binds ``127.0.0.1:<port>`` (the daemon's ``[mavlink] connection = "udpout:127.0.0.1:<port>"``),
learns the sender's address from its datagrams and plays a copter's flight controller:

- sends HEARTBEAT (1 Hz, ``MAV_TYPE_QUADROTOR`` / ``MAV_AUTOPILOT_ARDUPILOTMEGA``, sysid 1,
  compid 1), ATTITUDE (50 Hz, ``SRn_EXTRA1 = 50`` as a companion doing vision asks for: roll/pitch
  of the simulated vehicle, heading from its own filter once aligned), LOCAL_POSITION_NED
  (10 Hz, ``SRn_POSITION = 10``, from its own filter once it has a position)
  and a TIMESYNC request every 5 s;
- answers SET_GPS_GLOBAL_ORIGIN with GPS_GLOBAL_ORIGIN once (the altitude kept in cm, as
  ArduPilot does); a later, different origin is ignored ("once set the EKF origin cannot be
  moved"); answers TIMESYNC requests with its boot time;
- feeds every received byte to a :class:`~latitude_edge.sim.vpe_rules.VpeRuleChecker` (the
  checklist of the autopilot notes; its violations are this emulator's "rule violations");
- consumes VISION_POSITION_ESTIMATE as ArduPilot's ``AP_VisualOdom_MAV`` + EKF3 do: healthy
  while a pose arrived within ``health_timeout_ms`` (300 ms); no fusion before the origin is
  set; NaN positions dropped; the time is ArduPilot's ``JitterCorrection(500 ms, 100)`` of
  ``usec`` minus ``VISO_DELAY_MS`` (``rules.latency_min_ms``) minus half a filter step; samples
  less than 20 ms after the last fused one are dropped; the noise is ArduPilot's posErr/angErr
  (:func:`~.vpe_rules.ardupilot_noise`, shared with the checker's report); a
  ``reset_counter`` change snaps the filter to the pose; ``viso_pos_body_m`` (VISO_POS_*) is
  subtracted, rotated by the vehicle attitude, before fusion.

Its filter (:mod:`.emulator_ekf`) is predicted at ``imu_hz`` from the vehicle's true
acceleration and heading rate plus a constant bias and white noise (seeded), so its estimate
drifts without vision and can be compared with the truth. ATTITUDE's roll and pitch are the
vehicle's plus ``attitude_bias_deg`` and white ``attitude_noise_deg`` (an AHRS levels to a
fraction of a degree, not exactly).

With ``odometry`` (:class:`OdometryParams`) the copter also has a velocity sensor (optical flow
and a rangefinder: ``EK3_SRC1_VELXY = 5``) and a compass: the filter fuses their readings at
``odometry.rate_hz`` (the velocity with a horizontal scale error, rotated by the filter's
heading error as a body-frame sensor is; the compass with a constant offset) and dead-reckons a
relative position from boot, which it sends as LOCAL_POSITION_NED from then on (the origin is
where it booted, the heading the compass's), as ArduPilot does in relative aiding. The first
vision pose snaps position and heading to the map frame (a position-source change: the
LOCAL_POSITION_NED stream jumps there); the compass is not used after it (``EK3_SRC1_YAW = 6``).
With ``odometry.baro`` (:class:`BaroParams`) a barometer is the height source (``EK3_SRC1_POSZ =
1``, ArduPilot's advice for non-GPS flight): the filter fuses its heights (the true down
coordinate plus a constant offset, a random walk and white noise) and fuses vision poses north
and east only, so its height, and LOCAL_POSITION_NED's ``z``, never follow the poses sent.
The filter's estimate is recorded against the truth only once it is absolute.

Times: integer microseconds on the daemon clock (:class:`~.sim_clock.SimClock`), which is also
what the checker's arrival times use. Positions local NED metres, angles radians.
:meth:`restart` emulates a reboot: the endpoint vanishes for a while and comes back with
fresh state (no origin, no filter, a new checker); reports cover every boot.
"""

from __future__ import annotations

import math
import select
import socket
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .emulator_ekf import FilterParams, NavFilter, heading_error_deg, wrap_angle
from .sim_clock import SimClock
from .vehicle import Trajectory
from .vpe_rules import (URT_DIAGONAL, JitterCorrection, Truth, Violation, VpeReport, VpeRuleChecker, VpeRuleParams,
                        ardupilot_noise)

_MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class BaroParams:
    """The barometer (read with the velocity sensor): its height (local NED down, metres) is the
    true one plus ``offset_m`` (the launch site's height error), a random walk of
    ``walk_m_sqrt_s`` (m/sqrt(s): weather and temperature) and white ``noise_m`` per reading."""

    noise_m: float = 0.15
    offset_m: float = 0.3
    walk_m_sqrt_s: float = 0.01


@dataclass(frozen=True)
class OdometryParams:
    """The velocity sensor, compass and barometer of a copter flying without GPS (see the module
    docstring).

    ``rate_hz``: readings per second; ``velocity_noise_m_s``: white noise per axis;
    ``scale_error``: horizontal velocity scale error (flow scaled by the rangefinder's error);
    ``compass_offset_deg`` / ``compass_noise_deg``: heading error and noise of the compass;
    ``baro``: the barometer as the height source, or ``None`` (vision poses are the height source).
    """

    rate_hz: float = 10.0
    velocity_noise_m_s: float = 0.1
    scale_error: float = 0.01
    compass_offset_deg: float = 3.0
    compass_noise_deg: float = 1.0
    baro: BaroParams | None = field(default_factory=BaroParams)


@dataclass(frozen=True)
class EmulatorParams:
    """Autopilot parameters, message rates and the simulated IMU.

    ``rules``: what the consumer-side checker expects (its ``latency_min_ms`` is VISO_DELAY_MS,
    ``viso_pos_m_nse``/``viso_yaw_m_nse`` the noise floors). ``viso_pos_body_m``: VISO_POS_X/Y/Z
    (body FRD, metres): zero when the sender reports the vehicle point. ``odometry``: the
    velocity sensor and compass, or ``None`` (IMU only: no LOCAL_POSITION_NED before vision).
    """

    rules: VpeRuleParams = field(default_factory=VpeRuleParams)
    sysid: int = 1
    compid: int = 1
    viso_pos_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    health_timeout_ms: float = 300.0
    ext_nav_interval_min_ms: float = 20.0
    imu_hz: float = 50.0
    heartbeat_hz: float = 1.0
    attitude_hz: float = 50.0
    local_position_hz: float = 10.0
    timesync_period_s: float = 5.0
    estimate_log_hz: float = 10.0
    accel_bias_m_s2: tuple[float, float, float] = (0.04, -0.03, 0.02)
    gyro_bias_rad_s: float = 0.002
    attitude_bias_deg: tuple[float, float] = (0.05, -0.05)
    attitude_noise_deg: float = 0.03
    odometry: OdometryParams | None = None
    filter: FilterParams = field(default_factory=FilterParams)


@dataclass(frozen=True)
class VpeRecord:
    """One received VISION_POSITION_ESTIMATE and what the emulator did with it.

    ``outcome``: ``reset``/``fused``/``gated`` (filter), or why it was not fused: ``no_origin``,
    ``nan``, ``too_soon``. Errors against the truth of the reported point at ``usec`` (NaN when
    unknown): position metres, heading and attitude degrees.
    """

    boot: int
    usec: int
    arrival_us: int
    position_ned_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    covariance_diagonal: tuple[float, ...]
    reset_counter: int
    outcome: str
    position_error_m: float
    yaw_error_deg: float


@dataclass(frozen=True)
class EstimateRecord:
    """The emulator filter's estimate at daemon time ``t_us`` against the vehicle's truth."""

    boot: int
    t_us: int
    position_ned_m: tuple[float, float, float]
    yaw_rad: float
    position_error_m: float
    yaw_error_deg: float


@dataclass(frozen=True)
class HealthChange:
    """The vision sensor became ``healthy`` (or not) at daemon time ``t_us``, and why."""

    boot: int
    t_us: int
    healthy: bool
    reason: str


@dataclass
class EmulatorReport:
    """Everything the emulator saw, over all boots."""

    checker_reports: list[VpeReport]
    violations: list[tuple[int, Violation]]
    health: list[HealthChange]
    outcomes: dict[str, int]
    vpe: list[VpeRecord]
    estimates: list[EstimateRecord]
    origins: list[tuple[int, tuple[int, int, int]]]
    boots: int


class _Boot:
    """The state of one autopilot boot (everything a reboot forgets)."""

    def __init__(self, index: int, params: EmulatorParams, truth: Callable[[int], Truth | None] | None, started_us: int,
                 silences: list[tuple[int, int]]) -> None:
        self.index = index
        self.started_us = started_us
        self.checker = VpeRuleChecker(params.rules, truth)
        for a, b in silences:
            self.checker.mark_silence(a, b)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav = mavlink2.MAVLink(None, srcSystem=params.sysid, srcComponent=params.compid)
        self.filter = NavFilter(params.filter)
        self.filter.predict(started_us, np.zeros(3), 0.0)  # anchors the filter's time at boot
        self.jitter = JitterCorrection()
        self.origin: tuple[int, int, int] | None = None
        self.peer: tuple[str, int] | None = None
        self.last_fused_ms: int | None = None
        self.last_reset_counter: int | None = None
        self.last_vpe_arrival_us: int | None = None
        self.healthy = False
        self.next_send: dict[str, int] = {}
        self.baro_walk_m = 0.0
        self.last_aid_us: int | None = None


class AutopilotEmulator:
    """The emulated autopilot; :meth:`start`, then :meth:`stop` and :meth:`report`."""

    def __init__(self, trajectory: Trajectory, clock: SimClock, params: EmulatorParams = EmulatorParams(),
                 truth: Callable[[int], Truth | None] | None = None, seed: int = 0, port: int = 0) -> None:
        self._trajectory = trajectory
        self._clock = clock
        self.params = params
        self._truth = truth
        self._rng = np.random.default_rng([seed, 17])
        self._sock = self._bind(port)
        self.port = self._sock.getsockname()[1]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._restart_s: float | None = None
        self._silences: list[tuple[int, int]] = []
        self._boot = _Boot(0, params, truth, clock.now_us(), self._silences)
        self._reports: list[VpeReport] = []
        self._violations: list[tuple[int, Violation]] = []
        self._health: list[HealthChange] = []
        self._outcomes: Counter[str] = Counter()
        self._vpe: list[VpeRecord] = []
        self._estimates: list[EstimateRecord] = []
        self._origins: list[tuple[int, tuple[int, int, int]]] = []
        self._thread = threading.Thread(target=self._run, name="autopilot-emulator", daemon=True)

    # -- control ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start answering on :attr:`port`."""
        self._thread.start()

    def stop(self) -> None:
        """Stop, close the endpoint and close the current boot's checker."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        with self._lock:
            if self._sock is not None:
                self._finish_boot()
                self._sock.close()
                self._sock = None

    def restart(self, down_s: float) -> None:
        """Reboot: vanish for ``down_s`` seconds (no messages, datagrams lost), come back fresh."""
        with self._lock:
            self._restart_s = float(down_s)

    def mark_silence(self, from_us: int, to_us: int) -> None:
        """Capture times in ``[from_us, to_us]`` (daemon clock) cannot be localised (camera off):
        the checker expects no pose for them and excuses the gap (kept across reboots)."""
        with self._lock:
            self._silences.append((int(from_us), int(to_us)))
            self._boot.checker.mark_silence(int(from_us), int(to_us))

    # -- status -------------------------------------------------------------------------------

    @property
    def streaming(self) -> bool:
        """Whether the emulator knows the companion's address (it streams its telemetry to it)."""
        with self._lock:
            return self._boot.peer is not None

    def status(self) -> dict:
        """A snapshot: boot, health, origin, filter state and its current errors."""
        now = self._clock.now_us()
        with self._lock:
            b = self._boot
            est = b.filter.estimate()
            last = self._estimates[-1] if self._estimates and self._estimates[-1].boot == b.index else None
            return {
                "boot": b.index, "healthy": b.healthy, "origin_set": b.origin is not None,
                "filter_initialised": est is not None,
                "last_vpe_age_ms": None if b.last_vpe_arrival_us is None else (now - b.last_vpe_arrival_us) / 1000.0,
                "outcomes": dict(self._outcomes),
                "estimate_error_m": None if last is None else last.position_error_m,
                "estimate_yaw_error_deg": None if last is None else last.yaw_error_deg,
            }

    def report(self) -> EmulatorReport:
        """Everything so far (call after :meth:`stop` for the final word)."""
        with self._lock:
            return EmulatorReport(list(self._reports), list(self._violations), list(self._health), dict(self._outcomes),
                                  list(self._vpe), list(self._estimates), list(self._origins), self._boot.index + 1)

    # -- the I/O thread -----------------------------------------------------------------------

    @staticmethod
    def _bind(port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", port))
        sock.setblocking(False)
        return sock

    def _run(self) -> None:
        tick_us = round(1e6 / self.params.imu_hz)
        next_tick = self._clock.now_us()
        while not self._stop.is_set():
            if self._restart_s is not None:
                self._reboot()
                next_tick = self._clock.now_us()
                continue
            timeout = max(0.0, (next_tick - self._clock.now_us()) * 1e-6)
            if select.select([self._sock], [], [], timeout)[0]:
                self._receive()
            now = self._clock.now_us()
            if now >= next_tick:
                next_tick += tick_us * max(1, (now - next_tick) // tick_us + 1)
                with self._lock:
                    self._tick(now)

    def _reboot(self) -> None:
        with self._lock:
            down_s, self._restart_s = self._restart_s, None
            self._finish_boot()
            self._sock.close()
            self._sock = None
        if self._stop.wait(down_s):
            return  # stopped while down: nothing left to close or report
        with self._lock:
            self._sock = self._bind(self.port)
            self._boot = _Boot(self._boot.index + 1, self.params, self._truth, self._clock.now_us(), self._silences)

    def _finish_boot(self) -> None:
        report = self._boot.checker.finish(self._clock.now_us())
        self._reports.append(report)
        self._violations += [(self._boot.index, v) for v in report.violations]

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return
            arrival = self._clock.now_us()
            with self._lock:
                b = self._boot
                b.peer = addr
                b.checker.feed(data, arrival)
                for msg in b.parser.parse_buffer(data) or ():
                    if msg.get_type() != "BAD_DATA":
                        self._handle(b, msg, arrival)

    def _handle(self, b: _Boot, msg: mavlink2.MAVLink_message, arrival: int) -> None:
        kind = msg.get_type()
        if kind == "VISION_POSITION_ESTIMATE":
            self._on_vpe(b, msg, arrival)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            self._on_origin(b, msg)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(b, b.mav.timesync_encode((arrival - b.started_us) * 1000, msg.ts1))

    def _on_origin(self, b: _Boot, msg: mavlink2.MAVLink_message) -> None:
        valid = abs(msg.latitude) <= 90 * 10**7 and abs(msg.longitude) <= 180 * 10**7 and (msg.latitude, msg.longitude) != (0, 0)
        if msg.target_system != self.params.sysid or not valid or b.origin is not None:
            return
        b.origin = (msg.latitude, msg.longitude, int(msg.altitude / 10) * 10)  # ArduPilot keeps cm
        self._origins.append((b.index, b.origin))
        self._send(b, b.mav.gps_global_origin_encode(*b.origin, self._clock.now_us()))

    def _on_vpe(self, b: _Boot, msg: mavlink2.MAVLink_message, arrival: int) -> None:
        position = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        rpy = np.array([msg.roll, msg.pitch, msg.yaw], dtype=np.float64)
        cov = list(msg.covariance)
        b.last_vpe_arrival_us = arrival
        corrected_us, _ = b.jitter.correct(msg.usec, arrival)
        outcome = self._fuse(b, msg.usec, corrected_us, position, float(msg.yaw), cov, msg.reset_counter)
        self._outcomes[outcome] += 1
        truth = self._truth(msg.usec) if self._truth is not None else None
        err_m, err_yaw = math.nan, math.nan
        if truth is not None and np.all(np.isfinite(position)):
            err_m = float(np.linalg.norm(position - truth.position_ned_m))
            err_yaw = heading_error_deg(float(msg.yaw), truth.r_ned_body)
        self._vpe.append(VpeRecord(b.index, msg.usec, arrival, tuple(position.tolist()), tuple(rpy.tolist()),
                                   tuple(cov[i] for i in URT_DIAGONAL), msg.reset_counter, outcome, err_m, err_yaw))
        self._update_health(b, arrival)

    def _fuse(self, b: _Boot, usec: int, corrected_us: int, position: np.ndarray, yaw: float, cov: list[float], reset_counter: int) -> str:
        p = self.params
        if b.origin is None:
            return "no_origin"
        pos_sigma, yaw_sigma = ardupilot_noise(cov, p.rules.viso_pos_m_nse, p.rules.viso_yaw_m_nse)
        if not np.all(np.isfinite(position)) or math.isnan(pos_sigma):
            return "nan"
        t_ms = corrected_us // 1000
        if b.last_fused_ms is not None and t_ms - b.last_fused_ms < p.ext_nav_interval_min_ms:
            return "too_soon"
        b.last_fused_ms = t_ms
        reset = b.last_reset_counter is not None and reset_counter != b.last_reset_counter
        b.last_reset_counter = reset_counter
        t_fuse = corrected_us - round(p.rules.latency_min_ms * 1000) - round(0.5e6 / p.imu_hz)
        if any(p.viso_pos_body_m):
            position = position - self._trajectory.state(self._clock.sim_us(usec)).r_ned_body @ np.asarray(p.viso_pos_body_m)
        baro = p.odometry is not None and p.odometry.baro is not None
        return b.filter.fuse_pose(t_fuse, position, yaw if math.isfinite(yaw) else None, pos_sigma, yaw_sigma, reset,
                                  height=not baro)

    def _update_health(self, b: _Boot, now: int) -> None:
        age_ms = math.inf if b.last_vpe_arrival_us is None else (now - b.last_vpe_arrival_us) / 1000.0
        healthy = age_ms <= self.params.health_timeout_ms
        if healthy != b.healthy:
            reason = "VISION_POSITION_ESTIMATE arriving" if healthy else \
                f"VisOdom: not healthy (no VISION_POSITION_ESTIMATE for {age_ms:.0f} ms > {self.params.health_timeout_ms:g} ms)"
            self._health.append(HealthChange(b.index, now, healthy, reason))
            b.healthy = healthy

    def _tick(self, now: int) -> None:
        b, p = self._boot, self.params
        state = self._trajectory.state(self._clock.sim_us(now))
        accel = state.acceleration_ned_m_s2 + np.asarray(p.accel_bias_m_s2) + self._rng.normal(0.0, p.filter.accel_noise_m_s2, 3)
        yaw_rate = state.yaw_rate_rad_s + p.gyro_bias_rad_s + self._rng.normal(0.0, p.filter.gyro_noise_rad_s)
        b.filter.predict(now, accel, yaw_rate)
        if p.odometry is not None and self._due(b, "odometry", now, p.odometry.rate_hz):
            self._aid(b, state, now)
        self._update_health(b, now)
        est = b.filter.estimate()
        if self._due(b, "estimate", now, p.estimate_log_hz) and est is not None and b.filter.position_initialised:
            err_yaw = heading_error_deg(est.yaw_rad, state.r_ned_body) if b.filter.yaw_initialised else math.nan
            self._estimates.append(EstimateRecord(b.index, now, tuple(est.position_ned_m.tolist()), est.yaw_rad,
                                                  float(np.linalg.norm(est.position_ned_m - state.position_ned_m)), err_yaw))
        if b.peer is None:
            return
        boot_ms = (now - b.started_us) // 1000
        if self._due(b, "heartbeat", now, p.heartbeat_hz):
            self._send(b, b.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, mavlink2.MAV_STATE_ACTIVE))
        if self._due(b, "attitude", now, p.attitude_hz):
            yaw = est.yaw_rad if est is not None and b.filter.yaw_initialised else wrap_angle(state.yaw_rad)
            tilt_error = np.radians(np.asarray(p.attitude_bias_deg) + self._rng.normal(0.0, p.attitude_noise_deg, 2))
            roll, pitch = state.rpy_rad[:2] + tilt_error
            self._send(b, b.mav.attitude_encode(boot_ms, float(roll), float(pitch), float(yaw), 0.0, 0.0, state.yaw_rate_rad_s))
        if est is not None and self._due(b, "local_position", now, p.local_position_hz):
            self._send(b, b.mav.local_position_ned_encode(boot_ms, *(float(v) for v in est.position_ned_m),
                                                          *(float(v) for v in est.velocity_ned_m_s)))
        if self._due(b, "timesync", now, 1.0 / p.timesync_period_s):
            ts1 = now * 1000
            b.checker.note_timesync_request(ts1, p.sysid, p.compid)
            self._send(b, b.mav.timesync_encode(0, ts1))

    def _aid(self, b: _Boot, state, now: int) -> None:
        """One reading of the velocity sensor, the barometer and, before the first vision pose, the compass."""
        o = self.params.odometry
        f = b.filter
        if o.baro is not None:
            dt_s = 0.0 if b.last_aid_us is None else (now - b.last_aid_us) * 1e-6
            b.baro_walk_m += self._rng.normal(0.0, o.baro.walk_m_sqrt_s * math.sqrt(dt_s))
            f.fuse_height(float(state.position_ned_m[2]) + o.baro.offset_m + b.baro_walk_m + self._rng.normal(0.0, o.baro.noise_m),
                          o.baro.noise_m)
        b.last_aid_us = now
        if not f.position_initialised:
            f.fuse_heading(wrap_angle(state.yaw_rad + math.radians(o.compass_offset_deg + self._rng.normal(0.0, o.compass_noise_deg))),
                           math.radians(o.compass_noise_deg))
        est = f.estimate()
        heading_error = 0.0 if est is None else wrap_angle(est.yaw_rad - state.yaw_rad)
        c, s = math.cos(heading_error), math.sin(heading_error)
        measured = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ (
            state.velocity_ned_m_s * np.array([1.0 + o.scale_error, 1.0 + o.scale_error, 1.0]))
        f.fuse_velocity(measured + self._rng.normal(0.0, o.velocity_noise_m_s, 3), o.velocity_noise_m_s)

    @staticmethod
    def _due(b: _Boot, what: str, now: int, rate_hz: float) -> bool:
        if now < b.next_send.get(what, 0):
            return False
        b.next_send[what] = now + round(1e6 / rate_hz)
        return True

    def _send(self, b: _Boot, msg: mavlink2.MAVLink_message) -> None:
        if b.peer is None:
            return
        try:
            self._sock.sendto(msg.pack(b.mav), b.peer)
        except OSError:  # the peer's port is gone (it reconnects from a new one)
            return
        b.mav.seq = (b.mav.seq + 1) % 256
