"""The MAVLink link on loopback: framing, ids, heartbeat, origin, TIMESYNC, rate, reconnects."""

from __future__ import annotations

import math
import os
import select
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from daemon_fixtures import ORIGIN_E7_MM, FakeAutopilot, free_port, now_us
from latitude_edge.config import MavlinkSection
from latitude_edge.daemon.eventlog import EventLog
from latitude_edge.frames import GeoReference
from latitude_edge.links import mavlink_out
from latitude_edge.links.autopilot_boot import BootClockWatch
from latitude_edge.links.clock import Clock
from latitude_edge.links.mavlink_out import URT_DIAGONAL, MavlinkLink, VisionPose, covariance_to_urt
from latitude_edge.links.mavlink_transport import parse_connection
from latitude_edge.sim.vpe_rules import VpeRuleChecker, VpeRuleParams

GEO = GeoReference(47.3769, 8.5417, 408.0)
COV = covariance_to_urt(np.diag([0.09, 0.09, 0.16, 1e-4, 1e-4, 4e-4]))


class Alive:
    """A switchable pipeline_alive()."""

    def __init__(self) -> None:
        self.value = True

    def __call__(self) -> bool:
        return self.value


def _link(connection: str, alive: Alive | None = None, **cfg) -> MavlinkLink:
    section = MavlinkSection(connection=connection, **cfg)
    return MavlinkLink(section, Clock("unix"), GEO, alive or Alive(), lambda: 4, EventLog(rate_limit_s=0.0))


def _wait(predicate, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def _pose(usec: int, i: int = 0) -> VisionPose:
    """The i-th pose of a slow walk north (each one different, as real estimates are)."""
    return VisionPose(usec, (1.0 + 0.01 * i, -2.0, -50.0), (0.01, -0.02, 1.5), COV, 0)


def test_covariance_urt_layout() -> None:
    full = np.arange(36, dtype=float).reshape(6, 6)
    urt = covariance_to_urt(full)
    assert len(urt) == 21 and urt[:6] == (0, 1, 2, 3, 4, 5) and urt[6:11] == (7, 8, 9, 10, 11) and urt[20] == 35
    assert [urt[i] for i in URT_DIAGONAL] == [0, 7, 14, 21, 28, 35]
    unknown = covariance_to_urt(None)
    assert len(unknown) == 21 and math.isnan(unknown[0])
    with pytest.raises(ValueError, match="6x6"):
        covariance_to_urt(np.eye(3))


def test_connection_strings() -> None:
    assert str(parse_connection("udpout:127.0.0.1:14550")) == "udpout:127.0.0.1:14550"
    assert parse_connection("serial:/dev/ttyAMA0:57600").baud == 57600
    assert parse_connection("serial:/dev/ttyAMA0", 921600).baud == 921600
    for bad in ("udp:1.2.3.4:5", "tcp:host", "tcp:host:0", "udpin::14550", "serial:", "serial:/dev/x:fast"):
        with pytest.raises(ValueError, match="connection"):
            parse_connection(bad)


def test_pose_heartbeat_origin_and_timesync_pass_the_consumer_rules() -> None:
    checker = VpeRuleChecker(VpeRuleParams(expected_origin=ORIGIN_E7_MM, jitter_budget_ms=400, max_pose_gap_ms=1000))
    ap = FakeAutopilot(checker)
    link = _link(f"udpout:127.0.0.1:{ap.port}")
    link.start()
    try:
        assert _wait(lambda: link.snapshot()["origin"] == "acked"), link.snapshot()
        ap.send_timesync_request()
        for i in range(8):
            usec = now_us()
            assert link.send_pose(_pose(usec, i)) == "sent"
            time.sleep(0.04)
        assert _wait(lambda: len(ap.messages("VISION_POSITION_ESTIMATE")) == 8 and ap.messages("TIMESYNC"))
    finally:
        link.close()
        ap.close()
    report = checker.finish(now_us())
    assert report.ok, report.summary()
    assert report.timesync_replies == 1 and report.counts["SET_GPS_GLOBAL_ORIGIN"] == 1
    vpe = ap.messages("VISION_POSITION_ESTIMATE")[0]
    assert vpe.get_msgbuf()[0] == 0xFD and (vpe.get_srcSystem(), vpe.get_srcComponent()) == (1, 197)
    assert (vpe.x, vpe.y, vpe.z) == pytest.approx((1.0, -2.0, -50.0)) and vpe.covariance[0] == pytest.approx(0.09)
    hb = ap.messages("HEARTBEAT")[0]
    assert (hb.type, hb.autopilot, hb.system_status) == (18, 8, 4)
    origin = ap.messages("SET_GPS_GLOBAL_ORIGIN")[0]
    assert (origin.target_system, origin.latitude, origin.longitude, origin.altitude) == (1, *ORIGIN_E7_MM)
    assert link.snapshot()["sent"]["TIMESYNC"] == 1


def test_rate_and_order_are_enforced() -> None:
    ap = FakeAutopilot()
    link = _link(f"udpout:127.0.0.1:{ap.port}", max_rate_hz=50.0)
    link.start()
    try:
        assert _wait(lambda: link.snapshot()["connected"])
        t = now_us()
        assert link.send_pose(_pose(t)) == "sent"
        assert link.send_pose(_pose(t)) == "not_monotonic"
        assert link.send_pose(_pose(t - 1000)) == "not_monotonic"
        assert link.send_pose(_pose(t + 19_000)) == "rate"   # 19 ms after: more than 50 Hz
        assert link.send_pose(_pose(t + 40_000)) == "rate"   # stamps far enough apart, but sent at once
        time.sleep(0.025)
        assert link.send_pose(_pose(t + 40_000)) == "sent"
        assert link.snapshot()["dropped"] == {"not_monotonic": 2, "rate": 2}
    finally:
        link.close()
        ap.close()


def test_rate_limit_passes_a_jittery_camera_at_the_limit_and_thins_a_faster_one() -> None:
    ap = FakeAutopilot()
    link = _link(f"udpout:127.0.0.1:{ap.port}", max_rate_hz=10.0)
    link.start()
    rng = np.random.default_rng(0)
    try:
        assert _wait(lambda: link.snapshot()["connected"])
        t = now_us()
        at_limit = []
        for i in range(20):  # 10 Hz stamps with +-5 ms jitter: all pass
            at_limit.append(link.send_pose(_pose(t + i * 100_000 + int(rng.integers(-5000, 5000)), i)))
            time.sleep(0.021)
        assert at_limit.count("sent") == 20
        t += 3_000_000
        faster = []
        for i in range(20):  # 20 Hz stamps: after the 2-deep burst, every other one
            faster.append(link.send_pose(_pose(t + i * 50_000, i)))
            time.sleep(0.021)
        assert faster.count("sent") == 11, faster
    finally:
        link.close()
        ap.close()


def test_heartbeat_stops_while_the_pipeline_is_stalled() -> None:
    ap, alive = FakeAutopilot(), Alive()
    link = _link(f"udpout:127.0.0.1:{ap.port}", alive)
    link.start()
    try:
        assert _wait(lambda: len(ap.messages("HEARTBEAT")) >= 1)
        alive.value = False
        n = len(ap.messages("HEARTBEAT"))
        time.sleep(1.3)
        assert len(ap.messages("HEARTBEAT")) <= n + 1  # at most one already on its way
        stalled = len(ap.messages("HEARTBEAT"))
        time.sleep(1.1)
        assert len(ap.messages("HEARTBEAT")) == stalled
        assert link.snapshot()["dropped"]["heartbeat_pipeline_stalled"] >= 1
        alive.value = True
        assert _wait(lambda: len(ap.messages("HEARTBEAT")) > stalled, 2.0)
    finally:
        link.close()
        ap.close()
    assert not link.running


def test_origin_is_retried_until_acknowledged(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mavlink_out, "_ORIGIN_PERIOD_S", 0.1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink2.MAVLink(None)
    link = _link(f"udpout:127.0.0.1:{sock.getsockname()[1]}")
    link.start()
    origins = 0
    try:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and origins < 5:  # a silent autopilot: heartbeats but no ack
            if select.select([sock], [], [], 0.05)[0]:
                data, peer = sock.recvfrom(65535)
                origins += sum(m.get_type() == "SET_GPS_GLOBAL_ORIGIN" for m in parser.parse_buffer(data) or ())
                sock.sendto(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav), peer)
        time.sleep(0.4)
        assert origins == 5 and link.snapshot()["origin"] == "pending"  # five tries, then it gives up
        assert link.snapshot()["sent"]["SET_GPS_GLOBAL_ORIGIN"] == 5
    finally:
        link.close()
        sock.close()


def test_udp_link_lost_and_back() -> None:
    ap = FakeAutopilot()
    link = _link(f"udpout:127.0.0.1:{ap.port}", link_timeout_s=0.4)
    link.start()
    try:
        assert _wait(lambda: link.snapshot()["autopilot_heartbeat_age_s"] is not None)
        ap.pause()
        assert _wait(lambda: link.snapshot()["link_losses"] >= 1, 3.0)
        ap.resume()
        assert _wait(lambda: link.snapshot()["autopilot_heartbeat_age_s"] is not None, 3.0)
        before = len(ap.messages("VISION_POSITION_ESTIMATE"))
        assert link.send_pose(_pose(now_us())) == "sent"
        assert _wait(lambda: len(ap.messages("VISION_POSITION_ESTIMATE")) == before + 1)
        snap = link.snapshot()
        assert snap["reconnects"] >= 1 and snap["connected"]
    finally:
        link.close()
        ap.close()


def test_a_lost_link_forgets_the_autopilot_before_it_reconnects() -> None:
    # Between the loss and the next connection the status must not report the lost link's last
    # heartbeat (a caller waiting for a fresh one would send into no link) or its acknowledged origin.
    port = free_port()
    server = socket.create_server(("127.0.0.1", port))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    link = _link(f"tcp:127.0.0.1:{port}")
    link.start()
    try:
        conn, _ = server.accept()
        conn.sendall(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav) + mav.gps_global_origin_encode(*ORIGIN_E7_MM, 0).pack(mav))
        assert _wait(lambda: (s := link.snapshot())["autopilot_heartbeat_age_s"] is not None and s["origin"] == "acked", 3.0)
        conn.close()
        server.close()  # connects are refused from here on: the link stays lost
        assert _wait(lambda: link.snapshot()["link_losses"] >= 1, 3.0)
        snap = link.snapshot()
        assert (snap["connected"], snap["autopilot_heartbeat_age_s"], snap["origin"]) == (False, None, "pending")
    finally:
        link.close()
        server.close()


def test_tcp_link_reconnects_after_the_peer_goes_away() -> None:
    port = free_port()
    server = socket.create_server(("127.0.0.1", port))
    link = _link(f"tcp:127.0.0.1:{port}")
    link.start()
    try:
        conn, _ = server.accept()
        conn.settimeout(2.0)
        assert conn.recv(4096)[0] == 0xFD  # the first heartbeat
        conn.close()
        server.close()  # nobody listens: connects are refused until it is back
        assert _wait(lambda: link.snapshot()["link_losses"] >= 1, 3.0)
        assert link.send_pose(_pose(now_us())) == "no_link"
        server = socket.create_server(("127.0.0.1", port))
        server.settimeout(5.0)
        conn, _ = server.accept()
        assert _wait(lambda: link.snapshot()["connected"], 3.0)
        time.sleep(0.05)
        assert link.send_pose(_pose(now_us())) == "sent"
        conn.settimeout(2.0)
        data = b""
        while b"\xfd" not in data[:1] or len(data) < 40:
            data += conn.recv(4096)
        msgs = mavlink2.MAVLink(None).parse_buffer(data) or []
        assert "VISION_POSITION_ESTIMATE" in {m.get_type() for m in msgs}
        assert link.snapshot()["reconnects"] >= 1
        conn.close()
    finally:
        link.close()
        server.close()


def test_udpin_answers_the_peer_it_heard() -> None:
    port = free_port(socket.SOCK_DGRAM)
    link = _link(f"udpin:127.0.0.1:{port}")
    link.start()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        assert _wait(lambda: link.snapshot()["connected"])  # bound
        assert link.send_pose(_pose(now_us())) == "no_link"  # nobody heard yet
        peer.sendto(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav), ("127.0.0.1", port))
        assert _wait(lambda: link.snapshot()["autopilot_heartbeat_age_s"] is not None)
        assert link.send_pose(_pose(now_us())) == "sent"
        peer.settimeout(2.0)
        kinds = set()
        while "VISION_POSITION_ESTIMATE" not in kinds:
            kinds |= {m.get_type() for m in mavlink2.MAVLink(None).parse_buffer(peer.recv(65535)) or ()}
    finally:
        link.close()
        peer.close()


def test_serial_link_over_a_pty() -> None:
    master, slave = os.openpty()
    link = _link(f"serial:{os.ttyname(slave)}:115200")
    link.start()
    try:
        checker = VpeRuleChecker(VpeRuleParams(require_origin=False))
        data = b""
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and b"\xfd" not in data:
            if select.select([master], [], [], 0.05)[0]:
                data += os.read(master, 4096)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        os.write(master, mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav))
        assert _wait(lambda: link.snapshot()["autopilot_heartbeat_age_s"] is not None)
        assert link.send_pose(_pose(now_us())) == "sent"
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and b"\x66\x00\x00" not in data:  # msgid 102 little-endian
            if select.select([master], [], [], 0.05)[0]:
                data += os.read(master, 4096)
        checker.feed(data, now_us())
        report = checker.finish(now_us())
        assert report.ok, report.summary()
        assert report.counts["VISION_POSITION_ESTIMATE"] == 1 and report.counts["HEARTBEAT"] >= 1
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_close_stops_the_io_thread_and_its_heartbeats() -> None:
    ap = FakeAutopilot()
    link = _link(f"udpout:127.0.0.1:{ap.port}")
    link.start()
    assert _wait(lambda: link.snapshot()["connected"] and ap.messages("HEARTBEAT"))
    link.close()  # joins the I/O thread (it selects 50 ms at a time)
    assert not link.running and not link.snapshot()["connected"]
    n = len(ap.messages("HEARTBEAT"))
    time.sleep(1.2)
    ap.close()
    assert len(ap.messages("HEARTBEAT")) == n


def test_boot_clock_watch() -> None:
    watch = BootClockWatch(tolerance_ms=1000)
    assert not watch.observe(60_000) and not watch.observe(60_100)
    assert not watch.observe(59_200)  # reordered or stamped a little earlier: within the tolerance
    assert watch.observe(800) and watch.last_ms == 800  # the count restarted: a reboot
    assert not watch.observe(900)  # the new boot is the reference now
    watch.forget()
    assert not watch.observe(10)  # a new connection starts afresh
    with pytest.raises(ValueError, match="tolerance_ms"):
        BootClockWatch(-1)


class _BootingAutopilot:
    """A UDP autopilot (1, 1) streaming HEARTBEAT and ATTITUDE every 50 ms and acknowledging origins;
    a gimbal (1, 154) with its own, younger boot clock streams ATTITUDE too."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gimbal = mavlink2.MAVLink(None, srcSystem=1, srcComponent=154)
        self.parser = mavlink2.MAVLink(None)
        self.peer: tuple[str, int] | None = None
        self.boot_ms = 60_000  # up for a minute when the daemon starts
        self.origins = 0

    def serve(self, seconds: float, until=lambda: False) -> None:
        deadline = time.monotonic() + seconds
        next_send = 0.0
        while time.monotonic() < deadline and not until():
            if select.select([self.sock], [], [], 0.01)[0]:
                data, self.peer = self.sock.recvfrom(65535)
                for m in self.parser.parse_buffer(data) or ():
                    if m.get_type() == "SET_GPS_GLOBAL_ORIGIN":
                        self.origins += 1
                        self.send(self.mav.gps_global_origin_encode(m.latitude, m.longitude, m.altitude, m.time_usec))
            if time.monotonic() >= next_send:
                next_send = time.monotonic() + 0.05
                self.boot_ms += 50
                self.send(self.mav.heartbeat_encode(2, 3, 0, 0, 4))
                self.send(self.mav.attitude_encode(self.boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                self.send(self.gimbal.attitude_encode(self.boot_ms % 700, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), self.gimbal)

    def send(self, msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink | None = None) -> None:
        mav = mav or self.mav
        if self.peer is not None:
            self.sock.sendto(msg.pack(mav), self.peer)
            mav.seq = (mav.seq + 1) % 256


def test_a_reboot_shorter_than_the_link_timeout_gets_the_origin_again() -> None:
    ap = _BootingAutopilot()
    link = _link(f"udpout:127.0.0.1:{ap.port}")  # link_timeout_s = 3 s
    link.start()
    try:
        ap.serve(5.0, until=lambda: link.snapshot()["origin"] == "acked")
        assert ap.origins == 1 and link.snapshot()["origin"] == "acked"
        ap.serve(0.5)  # the gimbal's clock wraps every 0.7 s: another component's, ignored
        assert link.snapshot()["autopilot_reboots"] == 0 and ap.origins == 1
        time.sleep(0.5)  # the reboot: silent for far less than link_timeout_s ...
        ap.boot_ms = 300  # ... and the boot clock starts again
        ap.serve(5.0, until=lambda: ap.origins == 2 and link.snapshot()["origin"] == "acked")
        snap = link.snapshot()
        assert snap["autopilot_reboots"] == 1 and ap.origins == 2 and snap["origin"] == "acked"
        assert snap["link_losses"] == 0  # the link never timed out
    finally:
        link.close()
        ap.sock.close()
