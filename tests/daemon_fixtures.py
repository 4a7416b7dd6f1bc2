"""Test doubles for the link and daemon tests (only here, never in the package).

- :class:`TruthLocaliser`: a *test double* that reads the true pose from a side channel (the
  analytic trajectory below) instead of looking at the image. It exists only to drive the link
  layer; the real pipeline implements the same protocol.
- :class:`FakeAutopilot`: a UDP peer on 127.0.0.1 that plays the autopilot (heartbeats, origin
  ack, TIMESYNC requests) and feeds every byte it receives to a :class:`VpeRuleChecker`.
- :class:`Camera`: a Zenoh session that publishes frames to the daemon.
- ``trajectory``: a circle at 50 m, 10 m/s, heading along the track, in NED; the truth the
  checker compares against is built from it *without* the daemon's conversion code.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import zenoh
from pymavlink.dialects.v20 import common as mavlink2

from latitude_edge.camera import PinholeCamera
from latitude_edge.config import DaemonConfig, config_from_dict
from latitude_edge.daemon.localiser import FixKind, Frame, LocalisationResult, ProcessControl
from latitude_edge.daemon.service import Daemon
from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.links.frame_codec import FrameEncoding, encode_image_frame
from latitude_edge.sim.vpe_rules import Truth, VpeRuleChecker

R_BODY_CAMERA = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # nadir, image top = nose
T_BODY_CAMERA = np.array([0.10, 0.0, 0.05])
GEO = {"latitude_deg": 47.3769, "longitude_deg": 8.5417, "altitude_m": 408.0}
ORIGIN_E7_MM = (473769000, 85417000, 408000)
CAMERA = PinholeCamera(64, 48, 60.0, 60.0, 32.0, 24.0)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def now_us() -> int:
    """The daemon's default (unix) clock in microseconds."""
    return time.time_ns() // 1000


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def trajectory(usec: int) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle position in NED (m) and ``R_ned_body`` at a capture time (absolute, so any process agrees)."""
    t = (usec % 3_600_000_000) * 1e-6
    w = 0.5
    p = np.array([20.0 * math.cos(w * t), 20.0 * math.sin(w * t), -50.0])
    return p, _rz(w * t + math.pi / 2)


def c2w_from_ned(p_vehicle_ned: np.ndarray, r_ned_body: np.ndarray) -> np.ndarray:
    """The map-frame (DRB) camera pose for a vehicle pose, the mount above and the default geo-reference."""
    r_drb_ned = R_NED_DRB_SOUTH_BACK.T
    p_cam_ned = p_vehicle_ned + r_ned_body @ T_BODY_CAMERA
    return np.concatenate([r_drb_ned @ r_ned_body @ R_BODY_CAMERA, (r_drb_ned @ p_cam_ned)[:, None]], 1)


class Scenario:
    """When localisation fails and when the map frame jumps (capture times, microseconds)."""

    def __init__(self, fail: tuple[int, int] | None = None, jump_after: int | None = None,
                 jump_ned_m: tuple[float, float, float] = (40.0, 0.0, 0.0)) -> None:
        self.fail = fail
        self.jump_after = jump_after
        self.jump_ned_m = np.asarray(jump_ned_m)

    def fails(self, usec: int) -> bool:
        return self.fail is not None and self.fail[0] <= usec <= self.fail[1]

    def truth(self, usec: int) -> Truth:
        """What the daemon must report for this capture time (the vehicle point in NED)."""
        p, r = trajectory(usec)
        if self.jump_after is not None and usec > self.jump_after:
            p = p + self.jump_ned_m
        return Truth(p, r)


class TruthLocaliser:
    """TEST DOUBLE: returns the true pose for the frame's capture time (side channel, no vision)."""

    def __init__(self, scenario: Scenario | None = None, block_s: float = 0.0) -> None:
        self.scenario = scenario or Scenario()
        self.block_s = block_s
        self.resets = 0
        self.seen_usec: list[int] = []
        self._tracking = False

    def process(self, frame: Frame, control: ProcessControl) -> LocalisationResult | None:
        self.seen_usec.append(frame.capture_usec)
        if self.block_s:  # a stuck pipeline: no progress() calls, but honours cancellation
            deadline = time.monotonic() + self.block_s
            while time.monotonic() < deadline and not control.cancelled:
                time.sleep(0.01)
        if self.scenario.fails(frame.capture_usec):
            return None
        truth = self.scenario.truth(frame.capture_usec)
        kind = FixKind.TRACK if self._tracking else FixKind.GLOBAL
        self._tracking = True
        cov = np.diag([0.3**2] * 3 + [0.02**2] * 3)
        return LocalisationResult(c2w_from_ned(truth.position_ned_m, truth.r_ned_body), cov, 0.001, kind,
                                  timing_ms={"refine": 1.0})

    def reset(self) -> None:
        self.resets += 1
        self._tracking = False


def build_localiser(cfg: DaemonConfig) -> TruthLocaliser:
    """``[localiser] factory`` for subprocess tests (``daemon_fixtures:build_localiser``)."""
    return TruthLocaliser()


def daemon_config(zenoh_port: int, mav_port: int | None, **tables: dict) -> DaemonConfig:
    """A config for tests: Zenoh listening on loopback, MAVLink udpout to ``mav_port``."""
    data: dict = {
        "daemon": {"log_rate_limit_s": 0.2, "status_log_period_s": 60.0},
        "mount": {"r_body_camera": R_BODY_CAMERA.tolist(), "t_body_camera_m": T_BODY_CAMERA.tolist()},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"], "multicast_scouting": False},
        "mavlink": ({"connection": f"udpout:127.0.0.1:{mav_port}", "link_timeout_s": 1.0} if mav_port else {"enabled": False}),
        "geo_reference": dict(GEO),
        "localiser": {"factory": "daemon_fixtures:build_localiser"},
    }
    for name, table in tables.items():
        data.setdefault(name, {}).update(table)
    return config_from_dict(data, "test.toml")


def client_session(zenoh_port: int) -> zenoh.Session:
    """A peer session connected to the daemon's loopback endpoint, multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{zenoh_port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def query_json(session: zenoh.Session, key: str, timeout_s: float = 2.0) -> dict | None:
    """The first OK reply of a get, parsed as JSON, or None."""
    import json

    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
    return None


@contextmanager
def running_daemon(cfg: DaemonConfig, localiser: TruthLocaliser) -> Iterator[Daemon]:
    """Run a :class:`Daemon` in a thread; stop it (and re-raise its error) on exit."""
    stop = threading.Event()
    daemon = Daemon(cfg, localiser)
    errors: list[BaseException] = []

    def target() -> None:
        try:
            daemon.run(stop)
        except BaseException as e:  # surfaced in the test thread below
            errors.append(e)
            daemon.ready.set()

    thread = threading.Thread(target=target, name="test-daemon")
    thread.start()
    assert daemon.ready.wait(20.0), "daemon did not start"
    try:
        if errors:
            raise errors[0]
        yield daemon
    finally:
        stop.set()
        thread.join(timeout=10.0)
        assert not thread.is_alive(), "daemon did not stop"
    if errors:
        raise errors[0]


class Camera:
    """Publishes latitude frames (64x48 JPEG noise, seeded) to the daemon over Zenoh."""

    def __init__(self, session: zenoh.Session, key: str = "latitude/camera/frame") -> None:
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._rng = np.random.default_rng(0)
        self._image = self._rng.integers(0, 255, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
        self.seq = 0

    def frame(self, usec: int | None = None, camera: PinholeCamera = CAMERA, encoding: FrameEncoding = FrameEncoding.JPEG) -> bytes:
        self.seq += 1
        image = self._image if camera == CAMERA else self._rng.integers(0, 255, (camera.height, camera.width, 3), dtype=np.uint8)
        return encode_image_frame(self.seq, now_us() if usec is None else usec, camera, image, encoding)

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)

    def stream(self, seconds: float, rate_hz: float, on_frame: Callable[[int], None] | None = None) -> int:
        """Publish at ``rate_hz`` for ``seconds``; returns how many frames were sent."""
        n, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:
            usec = now_us()
            self.put(self.frame(usec))
            if on_frame is not None:
                on_frame(usec)
            n += 1
            time.sleep(max(0.0, start + n / rate_hz - time.monotonic()))
        return n


class FakeAutopilot:
    """A UDP 'autopilot' on 127.0.0.1: heartbeats at 5 Hz, origin ack, TIMESYNC requests, pause/resume."""

    def __init__(self, checker: VpeRuleChecker | None = None, port: int | None = None) -> None:
        self.port = port or free_port(socket.SOCK_DGRAM)
        self.checker = checker
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: list[tuple[int, mavlink2.MAVLink_message]] = []
        self._lock = threading.Lock()
        self._peer: tuple[str, int] | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.resume()

    def resume(self) -> None:
        """(Re)bind the port and start answering."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", self.port))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fake-autopilot", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        """Vanish: stop heartbeats and close the socket (datagrams sent meanwhile are lost)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    close = pause

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        if self._peer is not None:
            self._sock.sendto(msg.pack(self._mav), self._peer)
            self._mav.seq = (self._mav.seq + 1) % 256

    def send_timesync_request(self) -> int:
        """Send TIMESYNC(tc1=0, ts1=now ns); returns ts1 (noted with the checker)."""
        ts1 = time.time_ns()
        if self.checker is not None:
            self.checker.note_timesync_request(ts1, 1, 1)
        with self._lock:
            self._send(self._mav.timesync_encode(0, ts1))
        return ts1

    def messages(self, kind: str) -> list[mavlink2.MAVLink_message]:
        with self._lock:
            return [m for _, m in self.received if m.get_type() == kind]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if select.select([self._sock], [], [], 0.02)[0]:
                data, addr = self._sock.recvfrom(65535)
                arrival = now_us()
                with self._lock:
                    self._peer = addr
                    if self.checker is not None:
                        self.checker.feed(data, arrival)
                    for msg in self._parser.parse_buffer(data) or ():
                        self.received.append((arrival, msg))
                        if msg.get_type() == "SET_GPS_GLOBAL_ORIGIN":
                            self._send(self._mav.gps_global_origin_encode(msg.latitude, msg.longitude, msg.altitude, msg.time_usec))
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.2
                with self._lock:
                    self._send(self._mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4))
