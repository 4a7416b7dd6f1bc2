"""The daemon end to end on loopback: real Zenoh sessions (peer, tcp/127.0.0.1, no multicast) and
real UDP MAVLink, with the output run through the consumer-side rule checker.

Timing-sensitive rule parameters (pose gaps, latency budget) are looser than an autopilot's
because two shared CPU cores can stall any thread for a while; the rules themselves are tested
exactly on synthetic streams in test_links_vpe_rules.py.
"""

from __future__ import annotations

import json
import threading
import time

import cv2
import numpy as np
import zenoh

from daemon_fixtures import (
    CAMERA,
    ORIGIN_E7_MM,
    Camera,
    FakeAutopilot,
    Scenario,
    TruthLocaliser,
    client_session,
    daemon_config,
    free_port,
    now_us,
    query_json,
    running_daemon,
)
from latitude_edge.camera import PinholeCamera
from latitude_edge.links.frame_codec import FrameEncoding, encode_frame
from latitude_edge.links.ros_cdr import encode_compressed_image, encode_rmw_attachment
from latitude_edge.maps.tile_pack import TilePackError
from latitude_edge.sim.vpe_rules import VpeRuleChecker, VpeRuleParams

LENIENT = dict(expected_origin=ORIGIN_E7_MM, max_pose_gap_ms=1500.0, jitter_budget_ms=450.0)


def _wait(predicate, timeout_s: float = 10.0, period_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def _status(session) -> dict:
    return query_json(session, "latitude/status") or {}


def _counter(session, name: str) -> int:
    return _status(session).get("counters", {}).get(name, 0)


def test_frames_in_vision_position_estimates_out() -> None:
    scenario = Scenario()
    checker = VpeRuleChecker(VpeRuleParams(**LENIENT), truth=scenario.truth)
    ap = FakeAutopilot(checker)
    zport = free_port()
    localiser = TruthLocaliser(scenario)
    poses: list[dict] = []
    try:
        with running_daemon(daemon_config(zport, ap.port), localiser):
            session = client_session(zport)
            try:
                session.declare_subscriber("latitude/pose", lambda s: poses.append(json.loads(s.payload.to_string())))
                assert _wait(lambda: (_status(session).get("mavlink") or {}).get("origin") == "acked"), _status(session)
                alive = [str(r.ok.key_expr) for r in session.liveliness().get("latitude/alive", timeout=2.0) if r.ok]
                assert alive == ["latitude/alive"]
                camera = Camera(session)
                start = now_us()
                scenario.fail = (start + 800_000, start + 1_300_000)  # localisation impossible: > lost_after frames
                scenario.jump_after = start + 1_300_000  # then the map frame jumps 40 m north
                checker.mark_silence(*scenario.fail)
                sent = camera.stream(2.2, 30.0, on_frame=lambda u: ap.send_timesync_request() if u - start > 1_500_000 and not ap.messages("TIMESYNC") else None)
                assert _wait(lambda: _status(session)["counters"].get("frames_received", 0) + _status(session)["counters"].get("frames_dropped", 0) >= sent)
                status = _status(session)
            finally:
                session.close()
    finally:
        ap.close()
    report = checker.finish(now_us())
    assert report.ok, report.summary()
    c = status["counters"]
    assert report.counts["VISION_POSITION_ESTIMATE"] == c["poses_sent"] >= 0.5 * (sent - 15), (report.summary(), c)
    assert report.reset_counter_changes == 1 and status["reset_counter"] == 1
    assert report.timesync_replies >= 1 and report.counts["HEARTBEAT"] >= 2
    assert c["lost_events"] == 1 and c["localiser_no_result"] >= 5 and localiser.resets == 1
    assert status["state"] == "TRACKING" and status["mavlink"]["connected"]
    usecs = [p["usec"] for p in poses]
    assert usecs == sorted(set(usecs)) and poses[-1]["reset_counter"] == 1 and poses[0]["kind"] == "global"
    assert not any(scenario.fail[0] <= u <= scenario.fail[1] for u in usecs)


def test_bad_frames_are_rejected_counted_and_survived() -> None:
    checker = VpeRuleChecker(VpeRuleParams(**LENIENT))
    ap = FakeAutopilot(checker)
    zport = free_port()
    cfg = daemon_config(zport, ap.port, frames={"width": 64, "height": 48, "max_payload_bytes": 1_000_000})
    try:
        with running_daemon(cfg, TruthLocaliser()):
            session = client_session(zport)
            try:
                assert _wait(lambda: bool(_status(session)))
                camera = Camera(session)

                def inject(make_payload, counter: str) -> None:
                    before = _counter(session, counter)
                    camera.put(make_payload())  # built now: a fresh stamp and sequence number
                    assert _wait(lambda: _counter(session, counter) == before + 1), (counter, _status(session))
                    camera.stream(0.2, 20.0)  # good frames in between keep the daemon tracking

                def jpeg_garbage() -> bytes:
                    good = camera.frame()
                    return good[:96] + b"\x00" * (len(good) - 96)

                def truncated() -> bytes:
                    data = camera.frame()[96:]
                    return encode_frame(camera.seq, now_us(), CAMERA, FrameEncoding.JPEG, data[: len(data) // 2])

                def nan_fy() -> bytes:
                    frame = bytearray(camera.frame())
                    frame[40:48] = np.float64(np.nan).tobytes()
                    return bytes(frame)

                small = PinholeCamera(32, 24, 30.0, 30.0, 16.0, 12.0)
                camera.stream(0.3, 20.0)
                inject(lambda: b"\xde\xad\xbe\xef" * 10, "rejected_malformed")
                inject(jpeg_garbage, "rejected_decode_error")
                inject(truncated, "rejected_decode_error")
                inject(lambda: camera.frame(camera=small), "rejected_wrong_size")
                inject(nan_fy, "rejected_bad_intrinsics")
                inject(lambda: bytes(100 * 1024 * 1024), "rejected_oversize")  # 100 MB: refused on its length
                inject(lambda: camera.frame(usec=now_us() - 5_000_000), "rejected_stale")
                before = _counter(session, "poses_sent")
                camera.stream(0.3, 20.0)
                assert _wait(lambda: _counter(session, "poses_sent") > before)
                status = _status(session)
            finally:
                session.close()
    finally:
        ap.close()
    assert status["state"] == "TRACKING"  # (a LOST in between is legitimate: the 100 MB transfer can starve frames)
    report = checker.finish(now_us())
    assert report.ok, report.summary()


def test_a_200_hz_flood_keeps_only_the_latest_frame() -> None:
    zport = free_port()
    localiser = TruthLocaliser(block_s=0.02)  # ~20 ms per frame: the daemon cannot keep up with 200 Hz
    with running_daemon(daemon_config(zport, None), localiser):
        session = client_session(zport)
        try:
            assert _wait(lambda: bool(_status(session)))
            camera = Camera(session)
            # One frame first, received before the flood: sequence gaps are counted from the first
            # frame the daemon gets, so a flood whose first frames are superseded in the ring
            # before the daemon's first read would leave those uncounted.
            first = now_us()
            camera.put(camera.frame(first))
            assert _wait(lambda: _counter(session, "frames_received") == 1)
            published: list[int] = [first]
            camera.stream(1.0, 200.0, on_frame=published.append)
            assert _wait(lambda: localiser.seen_usec and localiser.seen_usec[-1] == published[-1], 5.0)
            status = _status(session)
        finally:
            session.close()
    c = status["counters"]
    assert c["frames_dropped"] > 0.3 * len(published), c
    assert c["frames_received"] + c["frames_dropped"] == len(published) == camera.seq  # every frame accounted for
    assert localiser.seen_usec == sorted(set(localiser.seen_usec))  # processed stamps strictly increase
    assert c.get("rejected_out_of_order", 0) == 0


def test_autopilot_link_lost_and_back() -> None:
    ap = FakeAutopilot()
    zport = free_port()
    cfg = daemon_config(zport, ap.port, mavlink={"link_timeout_s": 0.4})
    try:
        with running_daemon(cfg, TruthLocaliser()):
            session = client_session(zport)
            try:
                assert _wait(lambda: (_status(session).get("mavlink") or {}).get("autopilot_heartbeat_age_s") is not None)
                camera = Camera(session)
                stop = threading.Event()
                streamer = threading.Thread(target=lambda: [camera.stream(0.1, 20.0) for _ in iter(stop.is_set, True)])
                streamer.start()
                try:
                    assert _wait(lambda: len(ap.messages("VISION_POSITION_ESTIMATE")) > 3)
                    ap.pause()
                    assert _wait(lambda: _status(session)["mavlink"]["link_losses"] >= 1, 5.0)
                    ap.resume()
                    n = len(ap.messages("VISION_POSITION_ESTIMATE"))
                    assert _wait(lambda: len(ap.messages("VISION_POSITION_ESTIMATE")) > n + 3, 5.0)
                finally:
                    stop.set()
                    streamer.join()
                status = _status(session)
            finally:
                session.close()
    finally:
        ap.close()
    assert status["mavlink"]["reconnects"] >= 1 and status["mavlink"]["connected"]
    assert status["state"] == "TRACKING"  # the link, not localisation, was lost


def test_stalled_pipeline_stops_heartbeats_while_status_still_answers() -> None:
    ap = FakeAutopilot()
    zport = free_port()
    cfg = daemon_config(zport, ap.port, daemon={"watchdog_timeout_s": 0.3})
    localiser = TruthLocaliser(block_s=2.5)  # stuck without calling control.progress()
    try:
        with running_daemon(cfg, localiser):
            session = client_session(zport)
            try:
                assert _wait(lambda: len(ap.messages("HEARTBEAT")) >= 1)
                Camera(session).put(Camera(session).frame())
                assert _wait(lambda: _status(session).get("pipeline_alive") is False, 3.0)
                n = len(ap.messages("HEARTBEAT"))
                time.sleep(1.2)
                assert len(ap.messages("HEARTBEAT")) == n  # no zombie heartbeat
                assert _status(session)["mavlink"]["dropped"]["heartbeat_pipeline_stalled"] >= 1
            finally:
                session.close()
    finally:
        ap.close()


class _FlakyTiles(TruthLocaliser):
    """The first frames hit a corrupt tile (TilePackError from the maps package), then it works."""

    def __init__(self, bad_frames: int) -> None:
        super().__init__()
        self.bad_frames = bad_frames

    def process(self, frame, control):
        if self.bad_frames > 0:
            self.bad_frames -= 1
            raise TilePackError("tiles/t_3_4/cell_0.safetensors: sha256 mismatch")
        return super().process(frame, control)


def test_ros_compressed_images_from_rmw_zenoh_and_tile_errors() -> None:
    zport = free_port()
    cfg = daemon_config(zport, None, frames={"format": "ros_compressed_image", "key": "camera/image_raw/compressed",
                                             "require_rmw_attachment": True},
                        camera={"width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0})
    image = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", image)[1].tobytes()
    with running_daemon(cfg, _FlakyTiles(bad_frames=3)):
        session = client_session(zport)
        try:
            assert _wait(lambda: bool(_status(session)))
            pub = session.declare_publisher("camera/image_raw/compressed", congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(encode_compressed_image(now_us() * 1000, "cam", "jpeg", jpeg))  # no attachment: rejected
            assert _wait(lambda: _counter(session, "rejected_no_attachment") == 1)
            for seq in range(1, 13):
                t_ns = now_us() * 1000
                pub.put(encode_compressed_image(t_ns, "cam", "jpeg", jpeg), attachment=encode_rmw_attachment(seq, t_ns, bytes(16)))
                time.sleep(0.05)
            assert _wait(lambda: _counter(session, "poses_sent") == 0 and _counter(session, "poses_accepted") >= 5)
            status = _status(session)
        finally:
            session.close()
    c = status["counters"]
    assert c["rejected_no_attachment"] == 1 and c["tile_errors"] == 3 and c["localiser_errors"] == 0
    assert status["last_pose"]["mavlink"] == "disabled" and status["state"] == "TRACKING"


class _SlowFix(TruthLocaliser):
    """Every global fix takes ``fix_s`` (reporting progress, as the real pipeline does); tracking is instant."""

    def __init__(self, fix_s: float) -> None:
        super().__init__()
        self.fix_s = fix_s
        self.fixes = 0

    def process(self, frame, control):
        if not self._tracking:
            self.fixes += 1
            deadline = time.monotonic() + self.fix_s
            while time.monotonic() < deadline and not control.cancelled:
                control.progress()
                time.sleep(0.02)
        return super().process(frame, control)


def test_a_global_fix_slower_than_the_frame_timeout_then_tracks() -> None:
    ap = FakeAutopilot()
    zport = free_port()
    cfg = daemon_config(zport, ap.port)  # default [gate] frame_timeout_s = 1 s
    localiser = _SlowFix(fix_s=1.5)
    try:
        with running_daemon(cfg, localiser):
            session = client_session(zport)
            try:
                assert _wait(lambda: bool(_status(session)))
                Camera(session).stream(3.5, 20.0)
                status = _status(session)
            finally:
                session.close()
    finally:
        ap.close()
    c = status["counters"]
    assert cfg.gate.frame_timeout_s < localiser.fix_s
    assert localiser.fixes == 1 and localiser.resets == 0 and c["lost_events"] == 0, (localiser.fixes, c)
    assert status["state"] == "TRACKING" and c["poses_sent"] >= 10
    # The fix's own pose is 1.5 s old when it is ready: dropped, never sent with a fresh stamp.
    assert c["poses_too_late"] == 1
    assert localiser.seen_usec[0] not in {m.usec for m in ap.messages("VISION_POSITION_ESTIMATE")}
