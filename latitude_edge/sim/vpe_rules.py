"""Consumer-side checker of what an autopilot demands of a vision-pose sender.

It plays the autopilot's side of the link: feed it every byte the sender wrote (with the
arrival time on the consumer's clock) and it enforces the checklist of the autopilot notes
(``docs/autopilot.md`` of the project notes, "Rules a faithful test consumer must enforce")
for our message set, VISION_POSITION_ESTIMATE + HEARTBEAT + SET_GPS_GLOBAL_ORIGIN + TIMESYNC.
Each :class:`Violation` carries the rule number of that list:

1. MAVLink 2 framing only (STX 0xFD); 2. frames decode with the v2.0 common dialect (CRC);
3. sysid = the autopilot's and not 255, compid not 0/1, stable (197 expected by default);
4. HEARTBEAT from the same ids, gaps <= 3 s, ONBOARD_CONTROLLER + AUTOPILOT_INVALID, and none
   once the pipeline is declared dead (after a grace period);
5. ``usec`` strictly increasing; 6. one clock domain (UNIX vs boot time, by magnitude);
7. ArduPilot's JitterCorrection(500 ms, 100) never clamps, and with one clock on both ends the
   latency arrival - usec lies in [L_min, L_min + jitter budget];
8. TIMESYNC replies echo ``ts1``, put ``tc1`` (ns) on the clock of ``usec`` and target the requester;
9. consecutive poses <= 200 ms apart outside announced silences (11: gaps > 300 / 400 ms are
   reported as ArduPilot "not healthy" / PX4 "vision data stopped"); 10. >= 20 ms apart (usec);
12. finite position/attitude, inside the box, Euler ranges, and matching ground truth when given;
14. covariance: ``cov[0]`` NaN (unknown) or all six diagonals finite and > 0;
15. ArduPilot posErr/angErr and PX4 variances, reported;
16. ``reset_counter`` changes exactly when the position or attitude step exceeds the motion bound;
18. silence where localisation is impossible, and no identical pose re-sent with a new stamp;
21. SET_GPS_GLOBAL_ORIGIN sent, to the autopilot sysid, valid degE7 / mm, never a different one.

Rules 13 (lever arm) is covered by the ground truth the caller gives for the configured point;
17, 19, 20 and 22 concern the autopilot's own parameters or ODOMETRY, not this message set.
Positions are local NED metres, attitudes body FRD 3-2-1 Euler radians, times microseconds.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from pymavlink.dialects.v20 import common as mavlink2

from ..geometry import euler321_to_matrix, geodesic_angle

#: xx, yy, zz, roll, pitch, yaw in the 21-float upper-right triangle of a VPE covariance.
URT_DIAGONAL = (0, 6, 11, 15, 18, 20)
_MIN_YAW_SIGMA_RAD = math.radians(5.0)
_UNIX_MIN_US = 10**15  # ~2001-09 in UNIX microseconds; boot times stay far below
_STX_V1, _STX_V2 = 0xFE, 0xFD


@dataclass(frozen=True)
class VpeRuleParams:
    """What the consumer expects (autopilot parameters and the test's tolerances).

    ``latency_min_ms`` is L_min (VISO_DELAY_MS / EKF2_EV_DELAY); ``same_clock``: the arrival
    times fed in are on the sender's clock (one host), which enables the latency and TIMESYNC
    clock checks. The motion bound is ``motion_slack_m + max_speed_m_s * dt`` (and the angular
    analogue), as the sender's ``[gate]`` uses it.
    """

    autopilot_sysid: int = 1
    expected_compid: int | None = 197
    heartbeat_max_gap_s: float = 3.0
    heartbeat_stop_grace_s: float = 7.0
    max_pose_gap_ms: float = 200.0
    min_pose_gap_ms: float = 20.0
    latency_min_ms: float = 0.0
    jitter_budget_ms: float = 100.0
    same_clock: bool = True
    timesync_tolerance_ms: float = 100.0
    max_speed_m_s: float = 20.0
    max_angular_rate_deg_s: float = 180.0
    motion_slack_m: float = 2.0
    motion_slack_deg: float = 5.0
    bounds_ned_min_m: tuple[float, ...] = ()
    bounds_ned_max_m: tuple[float, ...] = ()
    position_tolerance_m: float = 0.5
    attitude_tolerance_deg: float = 2.0
    viso_pos_m_nse: float = 0.2
    viso_yaw_m_nse: float = 0.2
    ekf2_evp_noise_m: float = 0.1
    require_origin: bool = True
    expected_origin: tuple[int, int, int] | None = None


def ardupilot_noise(cov: Sequence[float], pos_floor_m: float, yaw_floor_rad: float) -> tuple[float, float]:
    """EKF3's position sigma (m) and yaw sigma (rad) for a VPE ``cov`` (21 floats, URT).

    ArduPilot's ``posErr = clamp(cbrt(c0^2 + c6^2 + c11^2), VISO_POS_M_NSE, 100)``, fused as
    ``clamp(posErr, 0.01, 10)``; ``angErr = clamp(cbrt(c15^2 + c18^2 + c20^2), VISO_YAW_M_NSE,
    1.5)``, the yaw sigma ``max(angErr, 5 deg)``. ``cov[0]`` NaN (unknown) counts as zeros, so
    both sit at their floors (``pos_floor_m``, ``yaw_floor_rad``); a NaN among the other
    diagonals gives ``(nan, nan)`` (unusable).
    """
    if math.isnan(cov[0]):
        pos_err, ang_err = 0.0, 0.0
    else:
        d = [cov[i] for i in URT_DIAGONAL]
        pos_err = math.cbrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        ang_err = math.cbrt(d[3] ** 2 + d[4] ** 2 + d[5] ** 2)
    if math.isnan(pos_err) or math.isnan(ang_err):
        return math.nan, math.nan
    pos_err = min(max(pos_err, pos_floor_m), 100.0)
    ang_err = min(max(ang_err, yaw_floor_rad), 1.5)
    return min(max(pos_err, 0.01), 10.0), max(ang_err, _MIN_YAW_SIGMA_RAD)


@dataclass(frozen=True)
class Truth:
    """Ground truth at a capture time: the reported point in NED (m) and ``r_ned_body`` (3, 3)."""

    position_ned_m: np.ndarray
    r_ned_body: np.ndarray


@dataclass(frozen=True)
class Violation:
    """A broken rule (its number in the checklist), what happened, and when it arrived."""

    rule: int
    message: str
    arrival_us: int


@dataclass
class VpeReport:
    """Everything the checker found; ``ok`` when there is no violation."""

    violations: list[Violation]
    counts: dict[str, int]
    max_pose_gap_ms: float
    gaps_over_300ms: int
    gaps_over_400ms: int
    latency_ms: tuple[float, float]
    ardupilot_pos_err_m: tuple[float, float]
    ardupilot_ang_err_rad: tuple[float, float]
    px4_min_position_variance: float
    reset_counter_changes: int
    timesync_replies: int

    @property
    def ok(self) -> bool:
        """No rule broken."""
        return not self.violations

    def summary(self) -> str:
        """A few lines for test failures and reports."""
        lines = [f"{len(self.violations)} violation(s); counts {self.counts}; max pose gap {self.max_pose_gap_ms:.0f} ms; "
                 f"latency {self.latency_ms[0]:.1f}..{self.latency_ms[1]:.1f} ms; posErr {self.ardupilot_pos_err_m}; "
                 f"resets {self.reset_counter_changes}; timesync replies {self.timesync_replies}"]
        lines += [f"  rule {v.rule}: {v.message} (at {v.arrival_us} us)" for v in self.violations[:20]]
        return "\n".join(lines)


class JitterCorrection:
    """ArduPilot's offboard-timestamp corrector (AP_RTC JitterCorrection), microseconds.

    ``offset = min(local - offboard)``: lowered at once when a sample implies the future, re-based
    to the window minimum every ``convergence_loops`` samples; the estimate ``offboard + offset``
    is clamped to no older than ``local - max_lag``.
    """

    def __init__(self, max_lag_ms: float = 500.0, convergence_loops: int = 100) -> None:
        self._max_lag_us = int(max_lag_ms * 1000)
        self._loops = convergence_loops
        self._offset: int | None = None
        self._window_min = 0
        self._count = 0

    def correct(self, offboard_us: int, local_us: int) -> tuple[int, bool]:
        """The corrected time of a sample and whether the clamp was hit."""
        diff = local_us - offboard_us
        if self._offset is None or diff < self._offset:
            self._offset = diff
        self._window_min = diff if self._count == 0 else min(self._window_min, diff)
        self._count += 1
        if self._count == self._loops:
            self._offset, self._count = self._window_min, 0
        estimate = offboard_us + self._offset
        if estimate < local_us - self._max_lag_us:
            return local_us - self._max_lag_us, True
        return estimate, False


@dataclass
class _Pose:
    usec: int
    arrival_us: int
    position: np.ndarray
    rpy: np.ndarray
    reset_counter: int


@dataclass
class _Stats:
    gaps_ms: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    pos_err: list[float] = field(default_factory=list)
    ang_err: list[float] = field(default_factory=list)
    px4_var: list[float] = field(default_factory=list)
    resets: int = 0
    timesync_replies: int = 0


class VpeRuleChecker:
    """Feed it the sender's bytes; :meth:`finish` returns the :class:`VpeReport`.

    ``truth(usec)`` gives the ground truth for a capture time, or ``None`` when unknown.
    """

    def __init__(self, params: VpeRuleParams = VpeRuleParams(), truth: Callable[[int], Truth | None] | None = None) -> None:
        self.params = params
        self._truth = truth
        self._buf = bytearray()
        self._buf_arrival = 0
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._violations: list[Violation] = []
        self._counts: Counter[str] = Counter()
        self._ids: tuple[int, int] | None = None
        self._last_heartbeat_us: int | None = None
        self._dead_us: int | None = None
        self._last_pose: _Pose | None = None
        self._jitter = JitterCorrection()
        self._domain: str | None = None
        self._origin: tuple[int, int, int] | None = None
        self._silences: list[tuple[int, int]] = []
        self._timesync_requests: dict[int, tuple[int, int]] = {}
        self._stats = _Stats()

    # -- inputs -------------------------------------------------------------------------------

    def mark_silence(self, from_usec: int, to_usec: int) -> None:
        """Capture times in ``[from_usec, to_usec]`` cannot be localised: no pose may carry them,
        and the pose-gap rule does not apply across them."""
        self._silences.append((from_usec, to_usec))

    def mark_pipeline_dead(self, arrival_us: int) -> None:
        """From now on the sender's pipeline is dead: its heartbeats must stop (after the grace)."""
        self._dead_us = arrival_us

    def note_timesync_request(self, ts1_ns: int, sysid: int, compid: int) -> None:
        """The consumer sent TIMESYNC(tc1=0, ts1) from ``sysid``/``compid``."""
        self._timesync_requests[ts1_ns] = (sysid, compid)

    def feed(self, data: bytes, arrival_us: int) -> None:
        """Bytes the sender wrote (a datagram or a stream chunk), arrived at ``arrival_us``."""
        if not self._buf:
            self._buf_arrival = arrival_us
        self._buf += data
        while self._buf:
            start = next((i for i, b in enumerate(self._buf) if b in (_STX_V1, _STX_V2)), len(self._buf))
            if start:
                self._violate(1, f"{start} byte(s) outside any MAVLink frame", arrival_us)
                del self._buf[:start]
                continue
            if len(self._buf) < 3:
                return
            stx, length = self._buf[0], self._buf[1]
            total = 8 + length if stx == _STX_V1 else 12 + length + (13 if self._buf[2] & 1 else 0)
            if len(self._buf) < total:
                return
            frame = bytes(self._buf[:total])
            del self._buf[:total]
            self._frame(frame, arrival_us)

    # -- per frame ----------------------------------------------------------------------------

    def _violate(self, rule: int, message: str, arrival_us: int) -> None:
        self._violations.append(Violation(rule, message, arrival_us))

    def _frame(self, frame: bytes, arrival_us: int) -> None:
        if frame[0] == _STX_V1:
            self._counts["mavlink1_frames"] += 1
            self._violate(1, f"MAVLink 1 frame (STX 0xFE, msgid {frame[5]}): extensions such as covariance would be lost", arrival_us)
            return
        msgs = self._parser.parse_buffer(frame) or []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self._counts["bad_frames"] += 1
                self._violate(2, f"frame does not decode with the v2.0 common dialect ({msg.reason})", arrival_us)
                continue
            self._counts[msg.get_type()] += 1
            self._check_ids(msg, arrival_us)
            handler = getattr(self, "_on_" + msg.get_type().lower(), None)
            if handler is not None:
                handler(msg, arrival_us)

    def _check_ids(self, msg: mavlink2.MAVLink_message, arrival_us: int) -> None:
        p = self.params
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if ids[0] != p.autopilot_sysid or ids[0] == 255:
            self._violate(3, f"{msg.get_type()} from sysid {ids[0]}, expected the autopilot's {p.autopilot_sysid} (never 255)", arrival_us)
        if ids[1] in (0, 1) or (p.expected_compid is not None and ids[1] != p.expected_compid):
            self._violate(3, f"{msg.get_type()} from compid {ids[1]} (expected {p.expected_compid}, never 0 or 1)", arrival_us)
        if self._ids is not None and ids != self._ids:
            self._violate(3, f"ids changed from {self._ids} to {ids}", arrival_us)
        self._ids = self._ids or ids

    def _check_domain(self, usec: int, what: str, arrival_us: int) -> None:
        domain = "unix" if usec >= _UNIX_MIN_US else "boot"
        if self._domain is None:
            self._domain = domain
        elif domain != self._domain:
            self._violate(6, f"{what} {usec} us is {domain} time, earlier stamps were {self._domain} time", arrival_us)

    def _on_heartbeat(self, msg: mavlink2.MAVLink_message, arrival_us: int) -> None:
        if msg.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER or msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
            self._violate(4, f"HEARTBEAT type {msg.type} autopilot {msg.autopilot}, expected 18 (ONBOARD_CONTROLLER) and 8 (INVALID)", arrival_us)
        if self._dead_us is not None and arrival_us > self._dead_us + self.params.heartbeat_stop_grace_s * 1e6:
            self._violate(4, f"HEARTBEAT {(arrival_us - self._dead_us) / 1e6:.1f} s after the pipeline died (zombie heartbeat)", arrival_us)
        self._check_heartbeat_gap(arrival_us)
        self._last_heartbeat_us = arrival_us

    def _check_heartbeat_gap(self, now_us: int) -> None:
        last = self._last_heartbeat_us
        if last is not None and (self._dead_us is None or now_us <= self._dead_us):
            gap_s = (now_us - last) / 1e6
            if gap_s > self.params.heartbeat_max_gap_s:
                self._violate(4, f"no HEARTBEAT for {gap_s:.1f} s (> {self.params.heartbeat_max_gap_s:g} s)", now_us)

    def _on_timesync(self, msg: mavlink2.MAVLink_message, arrival_us: int) -> None:
        if msg.tc1 == 0:
            return  # a request from the sender; nothing to check
        self._stats.timesync_replies += 1
        requester = self._timesync_requests.get(msg.ts1)
        if requester is None:
            self._violate(8, f"TIMESYNC reply echoes ts1={msg.ts1}, which no request carried", arrival_us)
        buf = bytes(msg.get_msgbuf())
        payload = buf[10:10 + buf[1]].ljust(18, b"\x00")
        target = (payload[16], payload[17])
        if requester is not None and target != requester:
            self._violate(8, f"TIMESYNC reply targets {target}, the request came from {requester}", arrival_us)
        self._check_domain(msg.tc1 // 1000, "TIMESYNC tc1", arrival_us)
        if self.params.same_clock and abs(msg.tc1 / 1000 - arrival_us) > self.params.timesync_tolerance_ms * 1000:
            self._violate(8, f"TIMESYNC tc1 is {(msg.tc1 / 1000 - arrival_us) / 1000:.0f} ms off the clock of usec", arrival_us)

    def _on_set_gps_global_origin(self, msg: mavlink2.MAVLink_message, arrival_us: int) -> None:
        p = self.params
        origin = (msg.latitude, msg.longitude, msg.altitude)
        if msg.target_system != p.autopilot_sysid:
            self._violate(21, f"SET_GPS_GLOBAL_ORIGIN targets sysid {msg.target_system}, not {p.autopilot_sysid}", arrival_us)
        if not (abs(msg.latitude) <= 90 * 10**7 and abs(msg.longitude) <= 180 * 10**7) or (msg.latitude, msg.longitude) == (0, 0):
            self._violate(21, f"SET_GPS_GLOBAL_ORIGIN lat/lon {msg.latitude}, {msg.longitude} degE7 are invalid", arrival_us)
        if not -10**6 <= msg.altitude <= 10**7:
            self._violate(21, f"SET_GPS_GLOBAL_ORIGIN altitude {msg.altitude} mm is implausible (mm expected)", arrival_us)
        if p.expected_origin is not None and origin != tuple(p.expected_origin):
            self._violate(21, f"origin {origin} differs from the map's {tuple(p.expected_origin)}", arrival_us)
        if self._origin is not None and origin != self._origin:
            self._violate(21, f"a second, different origin {origin} after {self._origin}", arrival_us)
        self._origin = self._origin or origin
        if msg.time_usec:
            self._check_domain(msg.time_usec, "SET_GPS_GLOBAL_ORIGIN time_usec", arrival_us)

    def _on_vision_position_estimate(self, msg: mavlink2.MAVLink_message, arrival_us: int) -> None:
        pose = _Pose(msg.usec, arrival_us, np.array([msg.x, msg.y, msg.z], dtype=np.float64),
                     np.array([msg.roll, msg.pitch, msg.yaw], dtype=np.float64), msg.reset_counter)
        self._check_timing(pose)
        self._check_content(pose)
        self._check_covariance(list(msg.covariance), arrival_us)
        prev = self._last_pose
        if prev is not None:
            self._check_reset(prev, pose)
            if np.array_equal(prev.position, pose.position) and np.array_equal(prev.rpy, pose.rpy) and pose.usec != prev.usec:
                self._violate(18, f"the pose at usec {prev.usec} was re-sent with a new stamp {pose.usec}", arrival_us)
        if any(a <= pose.usec <= b for a, b in self._silences):
            self._violate(18, f"pose for capture time {pose.usec} sent although localisation was impossible then", arrival_us)
        self._last_pose = pose

    def _check_timing(self, pose: _Pose) -> None:
        p, prev, arrival = self.params, self._last_pose, pose.arrival_us
        self._check_domain(pose.usec, "VISION_POSITION_ESTIMATE usec", arrival)
        if prev is not None:
            if pose.usec <= prev.usec:
                self._violate(5, f"usec {pose.usec} does not increase (previous {prev.usec})", arrival)
            elif pose.usec - prev.usec < p.min_pose_gap_ms * 1000:
                self._violate(10, f"poses {(pose.usec - prev.usec) / 1000:.1f} ms apart (< {p.min_pose_gap_ms:g} ms): EKF3 drops them", arrival)
            gap_ms = (arrival - prev.arrival_us) / 1000
            self._stats.gaps_ms.append(gap_ms)
            silenced = any(a <= pose.usec and prev.usec <= b for a, b in self._silences)
            if gap_ms > p.max_pose_gap_ms and not silenced:
                self._violate(9, f"{gap_ms:.0f} ms between poses (> {p.max_pose_gap_ms:g} ms)", arrival)
        _, clamped = self._jitter.correct(pose.usec, arrival)
        if clamped:
            self._violate(7, f"pose usec {pose.usec} is > 500 ms late for ArduPilot's JitterCorrection (clamped)", arrival)
        if p.same_clock:
            latency_ms = (arrival - pose.usec) / 1000
            self._stats.latency_ms.append(latency_ms)
            if not p.latency_min_ms <= latency_ms <= p.latency_min_ms + p.jitter_budget_ms:
                self._violate(7, f"latency {latency_ms:.1f} ms outside [{p.latency_min_ms:g}, {p.latency_min_ms + p.jitter_budget_ms:g}] ms "
                                 "(stamp is not the capture time, or too late)", arrival)

    def _check_content(self, pose: _Pose) -> None:
        p, arrival = self.params, pose.arrival_us
        roll, pitch, yaw = pose.rpy
        if not (np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.rpy))):
            self._violate(12, f"non-finite pose {pose.position.tolist()} {pose.rpy.tolist()}", arrival)
            return
        if abs(roll) > math.pi or abs(yaw) > math.pi or abs(pitch) > math.pi / 2:
            self._violate(12, f"Euler angles {pose.rpy.tolist()} out of range (roll, yaw in [-pi, pi], pitch in [-pi/2, pi/2])", arrival)
        if p.bounds_ned_min_m and (np.any(pose.position < p.bounds_ned_min_m) or np.any(pose.position > p.bounds_ned_max_m)):
            self._violate(12, f"position {np.round(pose.position, 2).tolist()} m outside the map box", arrival)
        truth = self._truth(pose.usec) if self._truth is not None else None
        if truth is None:
            return
        err_m = float(np.linalg.norm(pose.position - truth.position_ned_m))
        r = euler321_to_matrix(torch.from_numpy(pose.rpy))
        err_deg = math.degrees(float(geodesic_angle(r, torch.from_numpy(np.asarray(truth.r_ned_body, np.float64)))))
        if err_m > p.position_tolerance_m or err_deg > p.attitude_tolerance_deg:
            self._violate(12, f"pose off ground truth by {err_m:.2f} m / {err_deg:.2f} deg at usec {pose.usec}", arrival)

    def _check_covariance(self, cov: list[float], arrival_us: int) -> None:
        p = self.params
        if len(cov) != 21:
            self._violate(14, f"covariance has {len(cov)} floats, expected 21", arrival_us)
            return
        if math.isnan(cov[0]):
            return  # unknown, as MAVLink allows
        diag = [cov[i] for i in URT_DIAGONAL]
        if not all(math.isfinite(d) and d > 0 for d in diag):
            what = "all zero (claims perfect certainty)" if not any(cov) else f"diagonal {diag}"
            self._violate(14, f"covariance {what}: every variance must be finite and > 0 when cov[0] is set", arrival_us)
            return
        pos_sigma, yaw_sigma = ardupilot_noise(cov, p.viso_pos_m_nse, p.viso_yaw_m_nse)
        self._stats.pos_err.append(pos_sigma)
        self._stats.ang_err.append(yaw_sigma)
        self._stats.px4_var.append(min(max(d, p.ekf2_evp_noise_m ** 2, 0.01 ** 2) for d in diag[:3]))

    def _check_reset(self, prev: _Pose, pose: _Pose) -> None:
        p = self.params
        dt = max((pose.usec - prev.usec) / 1e6, 0.0)
        step_m = float(np.linalg.norm(pose.position - prev.position))
        r0 = euler321_to_matrix(torch.from_numpy(prev.rpy))
        r1 = euler321_to_matrix(torch.from_numpy(pose.rpy))
        step_deg = math.degrees(float(geodesic_angle(r0, r1)))
        jumped = step_m > p.motion_slack_m + p.max_speed_m_s * dt or step_deg > p.motion_slack_deg + p.max_angular_rate_deg_s * dt
        changed = pose.reset_counter != prev.reset_counter
        if changed:
            self._stats.resets += 1
            if (pose.reset_counter - prev.reset_counter) % 256 != 1:
                self._violate(16, f"reset_counter went {prev.reset_counter} -> {pose.reset_counter} (one increment per reset)", pose.arrival_us)
        if jumped and not changed:
            self._violate(16, f"pose jumped {step_m:.1f} m / {step_deg:.1f} deg in {dt:.2f} s without a reset_counter change", pose.arrival_us)
        if changed and not jumped:
            self._violate(16, f"reset_counter changed without a jump ({step_m:.1f} m / {step_deg:.1f} deg in {dt:.2f} s)", pose.arrival_us)

    # -- end ----------------------------------------------------------------------------------

    def finish(self, end_us: int) -> VpeReport:
        """Close the capture at ``end_us`` (consumer clock) and report."""
        if self._buf:
            self._violate(1, f"{len(self._buf)} byte(s) of an unfinished frame at the end", end_us)
        if self._last_heartbeat_us is None:
            self._violate(4, "no HEARTBEAT at all", end_us)
        else:
            self._check_heartbeat_gap(end_us)
        if self.params.require_origin and self._origin is None:
            self._violate(21, "no SET_GPS_GLOBAL_ORIGIN was sent", end_us)
        s = self._stats
        span = lambda v: (min(v), max(v)) if v else (math.nan, math.nan)  # noqa: E731
        return VpeReport(
            violations=list(self._violations), counts=dict(self._counts),
            max_pose_gap_ms=max(s.gaps_ms, default=0.0),
            gaps_over_300ms=sum(g > 300 for g in s.gaps_ms), gaps_over_400ms=sum(g > 400 for g in s.gaps_ms),
            latency_ms=span(s.latency_ms), ardupilot_pos_err_m=span(s.pos_err), ardupilot_ang_err_rad=span(s.ang_err),
            px4_min_position_variance=min(s.px4_var, default=math.nan), reset_counter_changes=s.resets,
            timesync_replies=s.timesync_replies,
        )
