"""The MAVLink 2 link to the autopilot: VISION_POSITION_ESTIMATE, HEARTBEAT, origin, TIMESYNC.

What goes out, and the rules it keeps (``docs/daemon.md``; the autopilot notes' checklist):

- Every frame is MAVLink 2 (STX 0xFD), built with ``pymavlink.dialects.v20.common`` directly,
  so the extension fields (covariance, reset_counter) can never silently vanish. ``MAVLINK20=1``
  is also set before pymavlink is imported, for anyone in the process who uses ``mavutil``.
- Ids: ``source_system`` (the autopilot's sysid) / ``source_component`` (197 by default).
- VISION_POSITION_ESTIMATE (:meth:`MavlinkLink.send_pose`): only what the daemon hands over
  (nothing while not localised), ``usec`` strictly increasing, never closer than 20 ms
  (EKF3 fuses at most 50 Hz) in ``usec`` or in send time, and on average at most
  ``max_rate_hz``: a token bucket on the stamps (2 poses deep) lets a camera running at
  exactly that rate through despite jitter, and thins a faster one. Refused while the link is down.
- HEARTBEAT at 1 Hz, ``MAV_TYPE_ONBOARD_CONTROLLER`` / ``MAV_AUTOPILOT_INVALID``, sent from the
  I/O thread only while ``pipeline_alive()`` says the pipeline makes progress.
- SET_GPS_GLOBAL_ORIGIN from the map geo-reference once the autopilot is heard, repeated every
  2 s (at most 5 times per connection) until GPS_GLOBAL_ORIGIN comes back; all of that again
  after an autopilot reboot, which a reconnect or the autopilot's ``time_boot_ms`` going
  backwards reveals (:mod:`.autopilot_boot`: a reboot shorter than ``link_timeout_s`` keeps the
  link up, and the rebooted autopilot has no origin).
- TIMESYNC requests (``tc1 == 0``) are answered at once with ``tc1`` = the daemon clock in ns
  (the clock behind ``usec``), ``ts1`` echoed, addressed to the requester.
- Link loss (transport error, EOF, or no autopilot HEARTBEAT for ``link_timeout_s`` after one
  was seen) closes the transport; it is reopened with a back-off up to 2 s.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before any pymavlink import (mavutil picks its dialect from it)

import logging  # noqa: E402
import math  # noqa: E402
import select  # noqa: E402
import struct  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ..config import MavlinkSection  # noqa: E402
from ..daemon.eventlog import EventLog  # noqa: E402
from ..frames import GeoReference  # noqa: E402
from .autopilot_boot import BootClockWatch  # noqa: E402
from .clock import Clock  # noqa: E402
from .mavlink_transport import LinkDown, Transport, open_transport, parse_connection  # noqa: E402

#: Indices of the diagonal (xx, yy, zz, roll, pitch, yaw) in the 21-float upper-right triangle.
URT_DIAGONAL = (0, 6, 11, 15, 18, 20)

_HEARTBEAT_PERIOD_S = 1.0
_ORIGIN_PERIOD_S = 2.0
_ORIGIN_TRIES = 5
_SELECT_S = 0.05
_MAX_BACKOFF_S = 2.0
_MIN_GAP_US = 20_000  # EKF3 drops ExtNav samples closer than 20 ms
_RATE_BURST = 2.0


def covariance_to_urt(cov: np.ndarray | None) -> tuple[float, ...]:
    """6x6 covariance of (x, y, z, roll, pitch, yaw) -> 21 floats, row-major upper-right triangle.

    ``None`` (unknown) gives all NaN, so ``cov[0]`` is NaN as MAVLink asks.
    """
    if cov is None:
        return (math.nan,) * 21
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6):
        raise ValueError(f"covariance: expected a 6x6 matrix, got shape {c.shape}")
    return tuple(float(c[i, j]) for i in range(6) for j in range(i, 6))


@dataclass(frozen=True)
class VisionPose:
    """One VISION_POSITION_ESTIMATE: ``usec`` (capture time, daemon clock), local NED metres,
    body FRD 3-2-1 Euler angles (radians), the 21-float covariance and ``reset_counter``."""

    usec: int
    position_ned_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    covariance_urt: tuple[float, ...]
    reset_counter: int


class _TimesyncReply(mavlink2.MAVLink_timesync_message):
    """TIMESYNC with the ``target_system``/``target_component`` extensions of current common.xml,
    which the dialect shipped with pymavlink 2.4.50 predates (same CRC_EXTRA: extensions are not
    part of it)."""

    def __init__(self, tc1: int, ts1: int, target_system: int, target_component: int) -> None:
        super().__init__(tc1, ts1)
        self.target_system = target_system
        self.target_component = target_component

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<qqBB", self.tc1, self.ts1, self.target_system, self.target_component)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=False)


class MavlinkLink:
    """Owns the transport and an I/O thread (receive, heartbeat, origin, reconnect).

    ``pipeline_alive()`` gates the heartbeat; ``system_status()`` gives its MAV_STATE.
    :meth:`send_pose` may be called from another thread. ``on_message(type, msg, received_us)``,
    if given, is called on the I/O thread for every message from the autopilot
    (``target_system``), ``received_us`` on ``clock`` (the localiser's autopilot hook).
    """

    def __init__(self, cfg: MavlinkSection, clock: Clock, geo: GeoReference,
                 pipeline_alive: Callable[[], bool], system_status: Callable[[], int], events: EventLog,
                 on_message: Callable[[str, Any, int], None] | None = None) -> None:
        self._cfg = cfg
        self._endpoint = parse_connection(cfg.connection, cfg.baud)
        self._clock = clock
        self._origin = (round(geo.latitude_deg * 1e7), round(geo.longitude_deg * 1e7), round(geo.altitude_m * 1000))
        self._pipeline_alive = pipeline_alive
        self._system_status = system_status
        self._events = events
        self._on_message = on_message
        self._rate_credit = _RATE_BURST
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._transport: Transport | None = None
        self._broken: str | None = None
        self._mav = mavlink2.MAVLink(None, srcSystem=cfg.source_system, srcComponent=cfg.source_component)
        self._parser = self._new_parser()
        self._last_pose_usec = -1
        self._last_pose_mono = -math.inf
        self._autopilot_seen_mono: float | None = None
        self._boot_clock = BootClockWatch()
        self._autopilot_reboots = 0
        self._forget_origin()
        self._heartbeat_last_mono = -math.inf
        self._opens = 0
        self._sent: Counter[str] = Counter()
        self._dropped: Counter[str] = Counter()
        self._received: Counter[str] = Counter()
        self._link_losses = 0
        self._thread = threading.Thread(target=self._run, name="latitude-mavlink", daemon=True)

    # -- public -------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the I/O thread (it opens the transport)."""
        self._thread.start()

    def close(self) -> None:
        """Stop the I/O thread and close the transport (heartbeats stop with it)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        with self._lock:
            self._close_transport()

    @property
    def running(self) -> bool:
        """Whether the I/O thread is alive (False after :meth:`close` or a crash)."""
        return self._thread.is_alive()

    def send_pose(self, pose: VisionPose) -> str:
        """Send one pose; returns ``"sent"`` or why it was dropped (``not_monotonic``, ``rate``, ``no_link``)."""
        now = time.monotonic()
        with self._lock:
            elapsed_us = pose.usec - self._last_pose_usec
            credit = min(self._rate_credit + elapsed_us * 1e-6 * self._cfg.max_rate_hz, _RATE_BURST)
            if pose.usec <= self._last_pose_usec:
                reason = "not_monotonic"
            elif elapsed_us < _MIN_GAP_US or now - self._last_pose_mono < _MIN_GAP_US * 1e-6 or credit < 1.0:
                reason = "rate"
            else:
                msg = self._mav.vision_position_estimate_encode(pose.usec, *pose.position_ned_m, *pose.rpy_rad,
                                                                list(pose.covariance_urt), pose.reset_counter % 256)
                reason = "sent" if self._write_locked(msg) else "no_link"
            if reason == "sent":
                self._last_pose_usec = pose.usec
                self._last_pose_mono = now
                self._rate_credit = credit - 1.0
                self._sent["VISION_POSITION_ESTIMATE"] += 1
            else:
                self._dropped[reason] += 1
        return reason

    def snapshot(self) -> dict[str, Any]:
        """Link status for the status queryable (JSON-ready)."""
        with self._lock:
            connected = self._transport is not None and self._broken is None
            seen = self._autopilot_seen_mono
            return {
                "connection": str(self._endpoint),
                "connected": connected,
                "autopilot_heartbeat_age_s": None if seen is None else round(time.monotonic() - seen, 3),
                "reconnects": max(self._opens - 1, 0),
                "link_losses": self._link_losses,
                "autopilot_reboots": self._autopilot_reboots,
                "origin": self._origin_state,
                "sent": dict(self._sent),
                "dropped": dict(self._dropped),
                "received": dict(self._received),
            }

    # -- I/O thread ---------------------------------------------------------------------------

    def _new_parser(self) -> mavlink2.MAVLink:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        return parser

    def _run(self) -> None:
        backoff = 0.1
        while not self._stop.is_set():
            if self._transport is None:
                if not self._open():
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, _MAX_BACKOFF_S)
                    continue
                backoff = 0.1
            try:
                self._poll()
            except LinkDown as e:
                with self._lock:
                    self._broken = str(e)
            if self._broken is not None:
                self._lost(self._broken)

    def _open(self) -> bool:
        try:
            transport = open_transport(self._endpoint)
        except LinkDown as e:
            self._events.event(logging.WARNING, "mavlink_connect_failed", connection=str(self._endpoint), error=str(e))
            return False
        with self._lock:
            self._transport = transport
            self._broken = None
            self._parser = self._new_parser()
            self._opens += 1
        self._events.event(logging.INFO, "mavlink_open", connection=str(self._endpoint), opens=self._opens)
        return True

    def _lost(self, reason: str) -> None:
        # Forget the autopilot here, not at the reopen: until then the status must not report the
        # lost link's last heartbeat, nor an origin the next connection has not acknowledged.
        with self._lock:
            self._close_transport()
            self._link_losses += 1
            self._autopilot_seen_mono = None
            self._boot_clock.forget()
            self._forget_origin()
        self._events.event(logging.WARNING, "mavlink_link_lost", connection=str(self._endpoint), reason=reason)

    def _forget_origin(self) -> None:
        """The autopilot no longer holds our origin (new link, reboot): send it again at once (under the lock)."""
        self._origin_state = "pending"
        self._origin_tries = 0
        self._origin_last_mono = -math.inf

    def _close_transport(self) -> None:
        if self._transport is not None:
            self._transport.close()
        self._transport = None
        self._broken = None

    def _poll(self) -> None:
        readable, _, _ = select.select([self._transport.fileno()], [], [], _SELECT_S)
        if readable:
            for msg in self._parser.parse_buffer(self._transport.read()) or ():
                self._handle(msg)
        now = time.monotonic()
        if now - self._heartbeat_last_mono >= _HEARTBEAT_PERIOD_S:
            if not self._pipeline_alive():
                self._heartbeat_last_mono = now
                self._count(self._dropped, "heartbeat_pipeline_stalled")
            elif self._write(self._mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID,
                                                         0, 0, self._system_status())):
                self._heartbeat_last_mono = now
                self._count(self._sent, "HEARTBEAT")
        seen = self._autopilot_seen_mono
        if seen is not None and now - seen > self._cfg.link_timeout_s:
            raise LinkDown(f"no autopilot HEARTBEAT for {now - seen:.1f} s")
        if (self._cfg.send_origin and seen is not None and self._origin_state == "pending"
                and self._origin_tries < _ORIGIN_TRIES and now - self._origin_last_mono >= _ORIGIN_PERIOD_S):
            msg = self._mav.set_gps_global_origin_encode(self._cfg.target_system, *self._origin, self._clock.now_us())
            if self._write(msg):
                self._origin_tries += 1
                self._origin_last_mono = now
                self._count(self._sent, "SET_GPS_GLOBAL_ORIGIN")

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        kind = msg.get_type()
        self._count(self._received, kind)
        src = msg.get_srcSystem()
        if (src, msg.get_srcComponent()) == (self._cfg.source_system, self._cfg.source_component):
            return  # our own frames echoed back (broadcast or routed setups)
        if self._on_message is not None and src == self._cfg.target_system:
            try:
                self._on_message(kind, msg, self._clock.now_us())
            except Exception as e:  # a consumer's bug must not stop the link
                self._events.event(logging.ERROR, "mavlink_listener_error", reason=type(e).__name__, error=str(e))
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and (src, msg.get_srcComponent()) == (self._cfg.target_system, self._cfg.target_component):
            previous_ms = self._boot_clock.last_ms
            if self._boot_clock.observe(boot_ms):
                self._autopilot_rebooted(previous_ms, boot_ms)
        if kind == "HEARTBEAT" and src == self._cfg.target_system and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
            if self._autopilot_seen_mono is None:
                self._events.event(logging.INFO, "mavlink_autopilot_seen", sysid=src, compid=msg.get_srcComponent())
            self._autopilot_seen_mono = time.monotonic()
        elif kind == "TIMESYNC" and msg.tc1 == 0 and self._cfg.answer_timesync:
            if self._write(_TimesyncReply(self._clock.now_ns(), msg.ts1, src, msg.get_srcComponent())):
                self._count(self._sent, "TIMESYNC")
        elif kind == "GPS_GLOBAL_ORIGIN" and src == self._cfg.target_system:
            self._check_origin(msg)

    def _autopilot_rebooted(self, previous_ms: int, boot_ms: int) -> None:
        """The autopilot rebooted without the link timing out: it has no origin any more."""
        with self._lock:
            self._autopilot_reboots += 1
            self._forget_origin()
        self._events.event(logging.WARNING, "mavlink_autopilot_rebooted", previous_time_boot_ms=previous_ms, time_boot_ms=boot_ms)

    def _check_origin(self, msg: mavlink2.MAVLink_message) -> None:
        lat, lon, alt = self._origin
        # ArduPilot keeps the altitude in cm: allow the mm -> cm -> mm round trip.
        matches = abs(msg.latitude - lat) <= 1 and abs(msg.longitude - lon) <= 1 and abs(msg.altitude - alt) <= 10
        state = "acked" if matches else "mismatch"
        if state != self._origin_state:
            level = logging.INFO if matches else logging.ERROR
            self._events.event(level, "mavlink_origin_" + state, ours=[lat, lon, alt], autopilot=[msg.latitude, msg.longitude, msg.altitude])
        self._origin_state = state

    def _count(self, counter: Counter[str], key: str) -> None:
        with self._lock:
            counter[key] += 1

    def _write(self, msg: mavlink2.MAVLink_message) -> bool:
        with self._lock:
            return self._write_locked(msg)

    def _write_locked(self, msg: mavlink2.MAVLink_message) -> bool:
        if self._transport is None or self._broken is not None:
            return False
        try:
            ok = self._transport.write(msg.pack(self._mav))
        except LinkDown as e:
            self._broken = str(e)
            return False
        if ok:
            self._mav.seq = (self._mav.seq + 1) % 256
        return ok

