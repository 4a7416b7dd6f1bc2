"""The simulated camera: capture stamps on the tick grid, payloads, images of the true view, faults."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
import zenoh

from latitude_edge.camera import PinholeCamera
from latitude_edge.config import CameraSection, FramesSection, MountSection
from latitude_edge.daemon.frame_intake import FrameIntake, FrameRejected
from latitude_edge.frames import GeoReference
from latitude_edge.links import frame_codec, ros_cdr
from latitude_edge.links.clock import Clock
from latitude_edge.sim.camera_publisher import CameraPublisher, camera_c2w, encode_payload, garbage_frames
from latitude_edge.sim.camera_view import fit_to_camera, render_native, render_view
from latitude_edge.sim.lighting import Lighting
from latitude_edge.sim.mission import mission
from latitude_edge.sim.prerender import RenderedView, prerender_views
from latitude_edge.sim.sim_clock import SimClock
from latitude_edge.sim.vehicle import fly

CAMERA = PinholeCamera(64, 32, 45.7, 45.7, 32.0, 16.0)
GEO = GeoReference(47.3769, 8.5417, 408.0)
MOUNT = MountSection(t_body_camera_m=(0.1, 0.0, 0.05))
LIGHT = Lighting.sample(np.random.default_rng(0), "test")


def _isolated_session() -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def test_frames_are_stamped_at_the_exposure_tick_and_show_the_true_view(city) -> None:
    trajectory = fly(mission("ci"))
    clock = SimClock(Clock("unix"))
    received: list[tuple[int, bytes]] = []
    lock = threading.Lock()
    with _isolated_session() as session:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                received.append((clock.now_us(), sample.payload.to_bytes()))

        sub = session.declare_subscriber("sim/cam", on_sample)
        pub = CameraPublisher(session, "sim/cam", city, CAMERA, trajectory, clock, GEO, MOUNT, LIGHT, rate_hz=10.0,
                              readout_ms=20.0, off=[(500_000, 800_000)])
        pub.warm_up()
        start = clock.start()
        pub.start()
        threading.Event().wait(1.6)
        pub.stop()
        sub.undeclare()
    assert len(received) >= 6 and len(pub.frames) == len(received)
    ticks = []
    for arrival, payload in received:
        header, data = frame_codec.decode_frame(payload)
        k = header.seq
        ticks.append(k)
        assert header.capture_usec == start + k * 100_000  # the exposure instant of tick k
        assert arrival - header.capture_usec >= 20_000  # published after the readout, never before
        assert (header.width, header.height, header.intrinsics) == (64, 32, (45.7, 45.7, 32.0, 16.0))
        assert not 500_000 <= k * 100_000 < 800_000, "a frame inside the camera-off interval"
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    header, data = frame_codec.decode_frame(received[-1][1])
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    s = trajectory.state(header.capture_usec - start)
    expected = render_view(city, CAMERA, camera_c2w(s.position_ned_m, s.r_ned_body, MOUNT, GEO), LIGHT)
    assert np.abs(image.astype(int) - expected).mean() < 4.0  # JPEG of the true view at the capture time
    other = trajectory.state(header.capture_usec - start + 2_000_000)
    elsewhere = render_view(city, CAMERA, camera_c2w(other.position_ned_m, other.r_ned_body, MOUNT, GEO), LIGHT)
    assert np.abs(image.astype(int) - elsewhere).mean() > 8.0  # ... and not of a view 2 s (about 10 m) away


def test_ros_image_payload() -> None:
    image = np.random.default_rng(1).integers(0, 255, (32, 64, 3), dtype=np.uint8)
    msg = ros_cdr.decode_image(encode_payload("ros_image", 7, 1_797_000_000_123_456, CAMERA, image, "cam"))
    assert msg.stamp_usec == 1_797_000_000_123_456 and msg.frame_id == "cam"
    assert (msg.width, msg.height, msg.encoding, msg.step) == (64, 32, "rgb8", 192)
    assert bytes(msg.data) == image.tobytes()
    with pytest.raises(ValueError, match="frame format"):
        encode_payload("ros_compressed_image", 7, 0, CAMERA, image)


def test_garbage_frames_are_rejected_for_the_stated_reasons() -> None:
    clock = Clock("unix")
    intake = FrameIntake(FramesSection(width=64, height=32), CameraSection(), clock)
    image = np.random.default_rng(2).integers(0, 255, (32, 64, 3), dtype=np.uint8)
    capture = clock.now_us() - 10_000
    good = encode_payload("latitude", 5, capture, CAMERA, image)
    intake.accept(zenoh.ZBytes(good), None, "k")
    burst = garbage_frames(np.random.default_rng(0), good, clock.now_us(), capture)
    assert len(burst) == 10
    for expected, payload in burst:
        with pytest.raises(FrameRejected) as info:
            intake.accept(zenoh.ZBytes(payload), None, "k")
        assert info.value.reason == expected, (expected, info.value.detail)


def test_render_scale_keeps_the_camera_size(city) -> None:
    s = fly(mission("ci")).state(10_000_000)
    c2w = camera_c2w(s.position_ned_m, s.r_ned_body, MOUNT, GEO)
    full = render_view(city, CAMERA, c2w, LIGHT)
    half = render_view(city, CAMERA, c2w, LIGHT, render_scale=0.5)
    assert half.shape == full.shape == (32, 64, 3) and half.dtype == np.uint8
    assert 0.0 < np.abs(half.astype(int) - full).mean() < 25.0


def test_choose_render_scale(city) -> None:
    trajectory = fly(mission("ci"))
    with _isolated_session() as session:
        pub = CameraPublisher(session, "sim/cam", city, CAMERA, trajectory, SimClock(), GEO, MOUNT, LIGHT)
        assert pub.choose_render_scale(1e9) == 1.0
        assert pub.choose_render_scale(0.0, scales=(1.0, 0.5)) == 0.5  # nothing fits: the cheapest
        pub.stop()
    with pytest.raises(ValueError, match="distortion must be zero"):
        CameraPublisher(None, "k", city, PinholeCamera(64, 32, 45.7, 45.7, 32, 16, (0.1, 0, 0, 0)), trajectory, SimClock(),
                        GEO, MOUNT, LIGHT)


def test_prerendered_views_are_the_live_renders_and_are_published_at_their_ticks(city) -> None:
    trajectory = fly(mission("ci"))
    clock = SimClock(Clock("unix"))
    received: list[bytes] = []
    lock = threading.Lock()
    with _isolated_session() as session:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                received.append(sample.payload.to_bytes())

        sub = session.declare_subscriber("sim/cam", on_sample)
        pub = CameraPublisher(session, "sim/cam", city, CAMERA, trajectory, clock, GEO, MOUNT, LIGHT, rate_hz=10.0,
                              render_scale=0.5, off=[(200_000, 400_000)])
        poses = pub.view_poses(0.5)
        ticks = [k for k, _ in poses]
        assert ticks == [0, 1, 4, 5, 6, 7, 8]  # 0.5 s at 10 Hz plus the render-ahead margin, the camera-off ticks left out
        views = prerender_views(city, CAMERA, poses[:3], LIGHT, 0.5, workers=2)
        assert sorted(views) == [0, 1, 4]
        for k, c2w in poses[:3]:
            assert np.array_equal(views[k].image, render_native(city, CAMERA, c2w, LIGHT, 0.5))  # same pixels as live
            assert views[k].image.shape == (16, 32, 3) and views[k].render_ms > 0
        with pytest.raises(ValueError, match="pre-rendered view 0: expected \\(16, 32, 3\\) uint8"):
            pub.use_views({0: RenderedView(np.zeros((32, 64, 3), np.uint8), 1.0)})
        pub.use_views(views)
        start = clock.start()
        pub.start()
        threading.Event().wait(1.0)
        pub.stop()
        sub.undeclare()
    seqs = [frame_codec.decode_frame(p)[0] for p in received]
    assert [h.seq for h in seqs] == [0, 1, 4]  # the camera stops after the last view
    assert all(h.capture_usec == start + h.seq * 100_000 for h in seqs)
    image = cv2.imdecode(np.frombuffer(frame_codec.decode_frame(received[2])[1], np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert np.abs(image.astype(int) - fit_to_camera(views[4].image, CAMERA)).mean() < 4.0  # JPEG of the view of tick 4
    assert pub.stats()["prerendered"] and pub.stats()["frames"] == 3


def test_prerender_rejects_bad_arguments(city) -> None:
    with pytest.raises(ValueError, match="workers: expected a positive integer"):
        prerender_views(city, CAMERA, [], LIGHT, 0.5, workers=0)
    with pytest.raises(ValueError, match="render_scale: expected 0 < scale <= 1"):
        prerender_views(city, CAMERA, [], LIGHT, 1.5)
    with pytest.raises(ValueError, match="ticks must be unique"):
        prerender_views(city, CAMERA, [(0, np.eye(3, 4)), (0, np.eye(3, 4))], LIGHT, 0.5)
