"""The simulated world in one process: vehicle, camera publisher and (optionally) the autopilot.

The world reads the *daemon's* config (:class:`~latitude_edge.config.DaemonConfig`) to be the
vehicle that daemon is deployed on: the camera of ``[camera]`` mounted as ``[mount]`` says,
frames in ``[frames] format`` on ``[frames] key``, capture stamps on ``[daemon] clock``, the
map anchored by ``[geo_reference]``, the autopilot sysid/compid of ``[mavlink]`` and the
motion bound of ``[gate]`` for the reset checks. It does not start the daemon: the demo runs
``latitude-edge serve`` as its own process, tests may run it in a thread. The daemon connects
to the world's Zenoh session (:attr:`World.zenoh_endpoint`, loopback, multicast scouting off)
and sends MAVLink to :attr:`World.mavlink_connection` (the emulator) or to an external
autopilot.

Time: a :class:`~.sim_clock.SimClock` on the daemon's clock; :meth:`World.fly` starts the
flight (t = 0: the mission's first hover) once the emulator streams its telemetry to the
daemon (a real autopilot streams long before a flight; the daemon's motion model needs the
samples around its first frame), runs it for the requested duration with the scheduled
:class:`Faults`, then stops camera and emulator and returns a :class:`FlightRecord`.
Frames: local NED metres / body FRD for the vehicle, metric DRB for camera poses.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from ..config import DaemonConfig
from ..links.clock import Clock
from .autopilot_emulator import AutopilotEmulator, EmulatorParams, EmulatorReport
from .camera_publisher import FRAME_FORMATS, CameraPublisher, FrameRecord
from .city import City
from .emulator_ekf import heading_error_deg
from .lighting import Lighting
from .prerender import prerender_views
from .sim_clock import SimClock
from .vehicle import Trajectory
from .vpe_rules import Truth, VpeRuleParams

#: The map the demo assets are built from, and the city the vehicle flies over.
CITY_SEED, CITY_PRESET = 0, "default"
TRUTH_SAMPLE_US = 100_000
_STATUS_PERIOD_S = 1.0
#: How long a flight waits for the emulator to stream to the daemon, and how much telemetry it
#: lets through before t = 0 (seconds).
_STREAM_WAIT_S = 10.0
_STREAM_LEAD_S = 1.0


@dataclass(frozen=True)
class Faults:
    """Scheduled failures, in flight-time seconds.

    ``camera_off``: ``(start, end)`` intervals without frames; ``autopilot_restarts``:
    ``(at, down_s)`` reboots of the emulator; ``garbage_bursts``: times after which the camera
    publishes a burst of malformed frames.
    """

    camera_off: tuple[tuple[float, float], ...] = ()
    autopilot_restarts: tuple[tuple[float, float], ...] = ()
    garbage_bursts: tuple[float, ...] = ()


@dataclass(frozen=True)
class CameraOptions:
    """Camera rate (Hz), render scale (0-1], readout latency (ms) and the lighting seed.

    ``render_scale = None``: the largest scale whose render takes at most ``render_budget``
    of a frame period on this machine (measured once before the flight).
    ``prerender_s > 0``: the views of the first ``prerender_s`` seconds of flight are rendered
    before it on ``prerender_workers`` processes (:mod:`.prerender`) and the camera stops
    after them; ``render_scale`` must then be given.
    """

    rate_hz: float = 10.0
    render_scale: float | None = 1.0
    readout_ms: float = 20.0
    lighting_seed: int = 0
    render_budget: float = 0.6
    prerender_s: float = 0.0
    prerender_workers: int = 2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.prerender_s) and self.prerender_s >= 0):
            raise ValueError(f"camera prerender_s: expected seconds >= 0, got {self.prerender_s!r}")
        if self.prerender_s > 0 and self.render_scale is None:
            raise ValueError("camera: a pre-rendered flight needs an explicit render_scale (the live budget does not apply)")


@dataclass
class PoseMessage:
    """A pose document the daemon published on its pose key, when it arrived (daemon clock), and
    its errors against the truth of the reported point (metres, heading degrees; set by
    :meth:`World.fly`)."""

    arrival_us: int
    doc: dict
    position_error_m: float = float("nan")
    yaw_error_deg: float = float("nan")


@dataclass
class FlightRecord:
    """What a flight produced (see :mod:`.flight_report` for the summary)."""

    mission: str
    duration_s: float
    start_us: int
    truth: dict[str, np.ndarray]
    frames: list[FrameRecord]
    camera: dict
    poses: list[PoseMessage]
    emulator: EmulatorReport | None
    daemon_status: dict | None
    faults: Faults
    report_point: str
    events: list[tuple[float, str]] = field(default_factory=list)


def flight_lighting(seed: int = 0) -> Lighting:
    """The lighting a flight's camera renders under (``CameraOptions.lighting_seed``): "test"
    kind, no shadows."""
    return Lighting.sample(np.random.default_rng([seed, 5]), "test")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rule_params(cfg: DaemonConfig, viso_delay_ms: float, jitter_budget_ms: float, position_tolerance_m: float,
                attitude_tolerance_deg: float) -> VpeRuleParams:
    """The consumer's expectations for a daemon running ``cfg`` (ids, origin, motion bound)."""
    geo = cfg.geo_reference.to_geo_reference()
    origin = (round(geo.latitude_deg * 1e7), round(geo.longitude_deg * 1e7), round(geo.altitude_m * 1000))
    return VpeRuleParams(
        autopilot_sysid=cfg.mavlink.target_system, expected_compid=cfg.mavlink.source_component,
        latency_min_ms=viso_delay_ms, jitter_budget_ms=jitter_budget_ms, same_clock=True,
        max_speed_m_s=cfg.gate.max_speed_m_s, max_angular_rate_deg_s=cfg.gate.max_angular_rate_deg_s,
        motion_slack_m=cfg.gate.motion_slack_m, motion_slack_deg=cfg.gate.motion_slack_deg,
        position_tolerance_m=position_tolerance_m, attitude_tolerance_deg=attitude_tolerance_deg,
        require_origin=cfg.mavlink.send_origin, expected_origin=origin)


def reported_point_truth(trajectory: Trajectory, clock: SimClock, cfg: DaemonConfig) -> Callable[[int], Truth]:
    """``truth(usec)``: the point the daemon reports (``[mount] report_point``) at capture time ``usec``."""
    t_body_camera = np.asarray(cfg.mount.t_body_camera_m, dtype=np.float64)
    camera_point = cfg.mount.report_point == "camera"

    def truth(usec: int) -> Truth:
        s = trajectory.state(clock.sim_us(usec))
        p = s.position_ned_m + (s.r_ned_body @ t_body_camera if camera_point else 0.0)
        return Truth(p, s.r_ned_body)
    return truth


def _session(listen: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class World:
    """Vehicle + camera + emulator for one flight; a context manager that closes everything."""

    def __init__(self, cfg: DaemonConfig, trajectory: Trajectory, camera: CameraOptions = CameraOptions(),
                 emulator: EmulatorParams | None = None, faults: Faults = Faults(), city: City | None = None, seed: int = 0,
                 prerender_progress: Callable[[int, int], None] | None = None) -> None:
        if not cfg.camera.configured:
            raise ValueError(f"{cfg.source}: [camera]: the simulated camera needs the calibration (width, height, fx, fy, cx, cy)")
        if cfg.frames.format not in FRAME_FORMATS:
            raise ValueError(f"{cfg.source}: [frames] format {cfg.frames.format!r}: the simulated camera publishes {list(FRAME_FORMATS)}")
        self.cfg, self.trajectory, self.faults = cfg, trajectory, faults
        self.city = city or City.generate(CITY_SEED, CITY_PRESET)
        self.clock = SimClock(Clock(cfg.daemon.clock))
        self.truth = reported_point_truth(trajectory, self.clock, cfg)
        self.lighting = flight_lighting(camera.lighting_seed)
        self._poses: list[PoseMessage] = []
        self._lock = threading.Lock()
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = _session(self.zenoh_endpoint)
        try:
            self._pose_sub = self.session.declare_subscriber(cfg.zenoh.pose_key, self._on_pose)
            to_us = lambda s: round(s * 1e6)  # noqa: E731
            self.publisher = CameraPublisher(
                self.session, cfg.frames.key, self.city, cfg.camera.to_camera(), trajectory, self.clock,
                cfg.geo_reference.to_geo_reference(), cfg.mount, self.lighting, camera.rate_hz, camera.render_scale or 1.0,
                cfg.frames.format, camera.readout_ms, [(to_us(a), to_us(b)) for a, b in faults.camera_off],
                [to_us(t) for t in faults.garbage_bursts], seed=seed)
            if camera.render_scale is None:
                self.publisher.choose_render_scale(1000.0 * camera.render_budget / camera.rate_hz)
            #: Seconds spent rendering the views before the flight (0: rendered live).
            self.prerender_s = 0.0
            if camera.prerender_s > 0:
                t0 = time.monotonic()
                views = prerender_views(self.city, self.publisher.camera, self.publisher.view_poses(camera.prerender_s),
                                        self.lighting, self.publisher.render_scale, camera.prerender_workers, prerender_progress)
                self.publisher.use_views(views)
                self.prerender_s = time.monotonic() - t0
                self.render_ms = float(np.median([v.render_ms for v in views.values()]))
            else:
                self.render_ms = self.publisher.warm_up()
        except Exception:
            self.session.close()
            raise
        self.emulator: AutopilotEmulator | None = None
        if emulator is not None:
            self.emulator = AutopilotEmulator(trajectory, self.clock, emulator, self.truth, seed=seed)
            self.emulator.start()
        self.events: list[tuple[float, str]] = []

    @property
    def mavlink_connection(self) -> str | None:
        """The ``[mavlink] connection`` that reaches the emulator (``None`` without one)."""
        return None if self.emulator is None else f"udpout:127.0.0.1:{self.emulator.port}"

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self._poses.append(PoseMessage(self.clock.now_us(), doc))

    def wait_for_daemon(self, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> bool:
        """Wait until the daemon's liveliness token is visible (``alive()`` False stops early)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and alive():
            replies = list(self.session.liveliness().get(self.cfg.zenoh.liveliness_key, timeout=0.5))
            if any(r.ok is not None for r in replies):
                return True
            time.sleep(0.2)
        return False

    def daemon_status(self, timeout_s: float = 0.5) -> dict | None:
        """The daemon's status document (its queryable), or ``None`` when it does not answer."""
        for reply in self.session.get(self.cfg.zenoh.status_key, timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return json.loads(reply.ok.payload.to_bytes())
                except ValueError:
                    return None
        return None

    def poses(self) -> list[PoseMessage]:
        """Pose documents received so far."""
        with self._lock:
            return list(self._poses)

    def fly(self, duration_s: float, on_status: Callable[[dict], None] | None = None,
            keep_going: Callable[[], bool] = lambda: True) -> FlightRecord:
        """Fly ``duration_s`` seconds of the trajectory (at most its length) and return the record.

        ``on_status(snapshot)`` is called about once a second (see :meth:`snapshot`);
        ``keep_going()`` returning False ends the flight early (e.g. the daemon died).
        """
        duration_s = min(float(duration_s), self.trajectory.duration_us * 1e-6)
        f = self.faults
        if self.emulator is not None:
            deadline = time.monotonic() + _STREAM_WAIT_S
            while not self.emulator.streaming and time.monotonic() < deadline and keep_going():
                time.sleep(0.05)
            time.sleep(_STREAM_LEAD_S)
        start = self.clock.start()
        to_us = lambda s: round(s * 1e6)  # noqa: E731
        for a, b in f.camera_off:
            if self.emulator is not None:
                self.emulator.mark_silence(self.clock.daemon_us(to_us(a)), self.clock.daemon_us(to_us(b)) - 1)
        self.publisher.start()
        restarts = sorted(f.autopilot_restarts)
        next_status = time.monotonic()
        try:
            while self.clock.sim_us() < to_us(duration_s) and keep_going():
                t = self.clock.sim_us() * 1e-6
                while restarts and restarts[0][0] <= t:
                    at, down = restarts.pop(0)
                    if self.emulator is not None:
                        self.emulator.restart(down)
                    self.events.append((at, f"autopilot restart ({down:g} s down)"))
                if on_status is not None and time.monotonic() >= next_status:
                    next_status += _STATUS_PERIOD_S
                    on_status(self.snapshot())
                time.sleep(0.05)
        finally:
            self.publisher.stop()
        status = self.daemon_status()
        if self.emulator is not None:
            self.emulator.stop()
        samples = self.trajectory.sample(np.arange(0, to_us(duration_s) + 1, TRUTH_SAMPLE_US))
        poses = self.poses()
        for p in poses:
            p.position_error_m, p.yaw_error_deg = self._errors(p.doc)
        return FlightRecord(self.trajectory.mission, duration_s, start, samples, list(self.publisher.frames),
                            {**self.publisher.stats(), "prerender_s": self.prerender_s}, poses, None if self.emulator is None else self.emulator.report(),
                            status, f, self.cfg.mount.report_point, list(self.events))

    def _errors(self, doc: dict) -> tuple[float, float]:
        """Position (m) and heading (deg) error of a pose document against the truth at its ``usec``."""
        try:
            position = np.asarray(doc["position_ned_m"], dtype=np.float64)
            yaw, usec = float(doc["rpy_rad"][2]), int(doc["usec"])
        except (KeyError, TypeError, ValueError, IndexError):
            return float("nan"), float("nan")
        truth = self.truth(usec)
        return float(np.linalg.norm(position - truth.position_ned_m)), heading_error_deg(yaw, truth.r_ned_body)

    def snapshot(self) -> dict:
        """Live numbers: flight time, daemon state, VPE rate and latency over the last 2 s, current
        errors (VPE and emulator filter), health."""
        now = self.clock.now_us()
        status = self.daemon_status(0.3)
        recent = [p for p in self.poses() if now - p.arrival_us <= 2_000_000]
        out = {"t_s": self.clock.sim_us(now) * 1e-6, "state": None if status is None else status.get("state"),
               "vpe_hz": len(recent) / 2.0, "latency_ms": None, "error_m": None, "ekf_error_m": None, "healthy": None}
        if recent:
            last = recent[-1]
            out["latency_ms"] = (last.arrival_us - last.doc.get("usec", last.arrival_us)) / 1000.0
            out["error_m"] = self._errors(last.doc)[0]
        if self.emulator is not None:
            s = self.emulator.status()
            out["healthy"], out["ekf_error_m"] = s["healthy"], s["estimate_error_m"]
        return out

    def close(self) -> None:
        """Stop whatever still runs and close the Zenoh session."""
        self.publisher.stop()
        if self.emulator is not None:
            self.emulator.stop()
        self._pose_sub.undeclare()
        self.session.close()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

