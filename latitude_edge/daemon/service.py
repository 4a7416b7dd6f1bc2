"""The serve loop: Zenoh frame -> intake -> localiser -> gate -> NED/FRD -> MAVLink + Zenoh.

One thread does the pipeline (:meth:`Daemon.run`); the MAVLink link and the status queryable
have their own I/O threads. Per iteration the loop kicks the watchdog (the heartbeat gate),
takes the newest frame (waiting at most 50 ms), checks the frame timeout (counted from when the
localiser last handed a result back, so a slow global fix is not a missing frame) and, every
``status_log_period_s``, logs a status line. Poses are stamped with their frame's capture time
and dropped, never re-stamped, when they are older than ``max_pose_age_ms`` at send time.

Shutdown: set the ``stop`` event (the serve command does it on SIGTERM/SIGINT). The loop
leaves within one iteration (the localiser sees ``control.cancelled``), the MAVLink link stops
(heartbeats end), then the liveliness token and the Zenoh session go.

Hook for autopilot data: a localiser with an ``on_mavlink_message(type, msg, received_us)``
method gets every message from the autopilot, on the MAVLink I/O thread.

Hook for tile packs: when ``latitude_edge.maps.tile_pack`` exists, a ``TilePackError`` from
the localiser (missing or corrupt tile) is counted as ``tile_errors`` and the frame is
skipped; any other localiser exception is counted as ``localiser_errors``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any

from .. import __version__
from ..config import DaemonConfig
from ..links.clock import Clock
from ..links.mavlink_out import MavlinkLink, VisionPose, covariance_to_urt
from ..links.zenoh_io import ZenohLinks
from .autopilot_pose import body_pose, floor_covariance
from .eventlog import EventLog
from . import frame_intake, quality
from .frame_intake import FrameIntake, FrameRejected
from .localiser import Frame, LocalisationResult, Localiser, ProcessControl, Watchdog
from .state import NO_RESULT, State, Tracker

_TAKE_TIMEOUT_S = 0.05
#: Every counter of the status document (all present from the start, zero until they happen).
COUNTERS = ("frames_received", "frames_accepted", *(f"rejected_{r}" for r in frame_intake.REASONS),
            "localiser_no_result", "localiser_errors", "tile_errors",
            *(f"gate_rejected_{r}" for r in (*quality.REASONS, NO_RESULT.reason)),
            "poses_accepted", "poses_sent", "poses_too_late", "lost_events")
# MAV_STATE for the heartbeat: STANDBY while acquiring, ACTIVE while tracking, CRITICAL when lost.
_MAV_STATE = {State.ACQUIRING: 3, State.TRACKING: 4, State.LOST: 5}


def _tile_errors() -> tuple[type[BaseException], ...]:
    """``TilePackError`` of the maps package once it exists; until then nothing matches."""
    try:
        from ..maps.tile_pack import TilePackError
    except ImportError:
        return ()
    return (TilePackError,)


class Daemon:
    """The localisation service around one :class:`Localiser`."""

    def __init__(self, cfg: DaemonConfig, localiser: Localiser, events: EventLog | None = None) -> None:
        self._cfg = cfg
        self._localiser = localiser
        self._clock = Clock(cfg.daemon.clock)
        self._geo = cfg.geo_reference.to_geo_reference()
        self._events = events or EventLog(rate_limit_s=cfg.daemon.log_rate_limit_s)
        self._watchdog = Watchdog(cfg.daemon.watchdog_timeout_s)
        self._tracker = Tracker(cfg.gate)
        self._intake = FrameIntake(cfg.frames, cfg.camera, self._clock)
        self._tile_errors = _tile_errors()
        self._counters: Counter[str] = Counter(dict.fromkeys(COUNTERS, 0))
        self._lock = threading.Lock()
        self._last_pose: dict[str, Any] | None = None
        self._timing_ms: dict[str, float] = {}
        self._started = time.monotonic()
        self._mav: MavlinkLink | None = None
        self._zenoh: ZenohLinks | None = None
        self.ready = threading.Event()

    # -- status -------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The status document (what the queryable answers; ``docs/daemon.md`` lists the fields)."""
        with self._lock:
            counters = dict(self._counters)
            last_pose = self._last_pose
            timing = dict(self._timing_ms)
        counters["frames_dropped"] = self._intake.dropped
        mav = self._mav
        return {
            "name": self._cfg.daemon.name,
            "version": __version__,
            "state": self._tracker.state.value,
            "reset_counter": self._tracker.reset_counter,
            "uptime_s": round(time.monotonic() - self._started, 3),
            "pipeline_alive": self._watchdog.alive(),
            "clock": self._clock.name,
            "counters": counters,
            "timing_ms": timing,
            "last_pose": last_pose,
            "mavlink": None if mav is None else mav.snapshot(),
            "localiser": self._localiser.status() if hasattr(self._localiser, "status") else None,
        }

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[key] += n

    # -- loop ---------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; raises if a link cannot be opened or a thread dies."""
        control = ProcessControl(stop, self._watchdog, self._clock.now_us, self._cfg.mavlink.max_pose_age_ms)
        with ZenohLinks(self._cfg.zenoh, self._cfg.frames.key, self.status) as zl:
            self._zenoh = zl
            if self._cfg.mavlink.enabled:
                self._mav = MavlinkLink(self._cfg.mavlink, self._clock, self._geo, self._watchdog.alive,
                                        lambda: _MAV_STATE[self._tracker.state], self._events,
                                        on_message=getattr(self._localiser, "on_mavlink_message", None))
                self._mav.start()
            self._events.event(logging.INFO, "daemon_started", name=self._cfg.daemon.name, config=self._cfg.source,
                               frames=self._cfg.frames.key, mavlink=self._cfg.mavlink.connection if self._mav else "disabled")
            self.ready.set()
            next_status = time.monotonic() + self._cfg.daemon.status_log_period_s
            try:
                while not stop.is_set():
                    self._watchdog.kick()
                    if self._mav is not None and not self._mav.running:
                        raise RuntimeError("the MAVLink I/O thread stopped unexpectedly")
                    sample = zl.frames.take(_TAKE_TIMEOUT_S, stop)
                    if self._tracker.on_idle(self._clock.now_us()):
                        self._lost("frame_timeout")
                    if sample is not None and not stop.is_set():
                        self._step(sample, control)
                    if time.monotonic() >= next_status:
                        next_status = time.monotonic() + self._cfg.daemon.status_log_period_s
                        self._log_status()
            finally:
                if self._mav is not None:
                    self._mav.close()
                self._events.event(logging.INFO, "daemon_stopping", state=self._tracker.state.value)

    def _step(self, sample: Any, control: ProcessControl) -> None:
        t0 = time.perf_counter()
        self._count("frames_received")
        self._tracker.begin_frame()
        try:
            frame = self._intake.accept(sample.payload, sample.attachment, str(sample.key_expr))
        except FrameRejected as e:
            self._count("rejected_" + e.reason)
            self._events.event(logging.WARNING, "frame_rejected", reason=e.reason, detail=e.detail)
            return
        self._count("frames_accepted")
        t1 = time.perf_counter()
        result = self._localise(frame, control)
        if control.cancelled:
            return
        t2 = time.perf_counter()
        verdict = self._tracker.on_result(frame.capture_usec, result, self._clock.now_us())
        if not verdict.ok:
            self._count("gate_rejected_" + verdict.reason)
            self._events.event(logging.INFO, "gate_rejected", reason=verdict.reason, detail=verdict.detail, state=self._tracker.state.value)
            if self._tracker.state is State.LOST:
                self._lost("gate")
            return
        self._count("poses_accepted")
        self._output(frame, result)
        t3 = time.perf_counter()
        with self._lock:
            self._timing_ms = {"intake": 1e3 * (t1 - t0), "localise": 1e3 * (t2 - t1), "output": 1e3 * (t3 - t2),
                               "total": 1e3 * (t3 - t0), **{f"localiser_{k}": float(v) for k, v in result.timing_ms.items()}}

    def _localise(self, frame: Frame, control: ProcessControl) -> LocalisationResult | None:
        try:
            result = self._localiser.process(frame, control)
        except self._tile_errors as e:
            self._count("tile_errors")
            self._events.event(logging.ERROR, "tile_error", reason=type(e).__name__, error=str(e))
            return None
        except Exception as e:  # a pipeline bug must not take the link down; it is counted and logged
            self._count("localiser_errors")
            self._events.event(logging.ERROR, "localiser_error", reason=type(e).__name__, error=str(e))
            return None
        if result is None:
            self._count("localiser_no_result")
        return result

    def _output(self, frame: Frame, result: LocalisationResult) -> None:
        mav_cfg = self._cfg.mavlink
        pose = body_pose(result.c2w, result.covariance, self._geo, self._cfg.mount)
        cov = floor_covariance(pose.covariance, mav_cfg.position_sigma_floor_m, mav_cfg.angle_sigma_floor_rad)
        age_ms = (self._clock.now_us() - frame.capture_usec) / 1000.0
        if age_ms > mav_cfg.max_pose_age_ms:
            self._count("poses_too_late")
            self._events.event(logging.WARNING, "pose_too_late", reason="age", age_ms=round(age_ms, 1), limit_ms=mav_cfg.max_pose_age_ms)
            return
        vision = VisionPose(frame.capture_usec, tuple(float(v) for v in pose.position_ned_m), tuple(float(v) for v in pose.rpy_rad),
                            covariance_to_urt(cov), self._tracker.reset_counter)
        outcome = "disabled" if self._mav is None else self._mav.send_pose(vision)
        if outcome == "sent":
            self._tracker.mark_sent(frame.capture_usec, result)
            self._count("poses_sent")
        doc = {
            "usec": frame.capture_usec, "seq": frame.seq, "state": self._tracker.state.value, "kind": result.kind.value,
            "reset_counter": vision.reset_counter, "report_point": self._cfg.mount.report_point,
            "position_ned_m": list(vision.position_ned_m), "rpy_rad": list(vision.rpy_rad),
            "covariance_urt": list(vision.covariance_urt), "c2w_drb": result.c2w.tolist(),
            "residual": float(result.residual), "age_ms": round(age_ms, 3), "mavlink": outcome,
        }
        self._zenoh.pose.publish(doc)
        with self._lock:
            self._last_pose = doc

    def _lost(self, reason: str) -> None:
        self._count("lost_events")
        self._events.event(logging.WARNING, "state_lost", reason=reason, reset_counter=self._tracker.reset_counter)
        try:
            self._localiser.reset()
        except Exception as e:  # same policy as process(): count, log, keep serving
            self._count("localiser_errors")
            self._events.event(logging.ERROR, "localiser_error", reason=type(e).__name__, error=str(e))

    def _log_status(self) -> None:
        s = self.status()
        c = s["counters"]
        self._events.event(logging.INFO, "status", state=s["state"], reset_counter=s["reset_counter"],
                           received=c.get("frames_received", 0), dropped=c.get("frames_dropped", 0),
                           accepted=c.get("frames_accepted", 0), sent=c.get("poses_sent", 0),
                           rejected=sum(v for k, v in c.items() if k.startswith("rejected_")),
                           mavlink_connected=None if s["mavlink"] is None else s["mavlink"]["connected"])
