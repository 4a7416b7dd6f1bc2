"""Pipeline parts: the interruptible keyframe render, the keyframe worker thread and the
autopilot hand-over."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from latitude_edge.tracking import KeyframeConfig, MotionModel, Pyramid, render_keyframe
from latitude_edge.tracking.motion_model import SOURCE_ATTITUDE, SOURCE_POSITION
from latitude_edge.pipeline.autopilot import AutopilotFeed, BootClock
from latitude_edge.pipeline.keyframes import Cancelled, KeyframeWorker, field_pixels, render_keyframe_polled
from test_pipeline_scene import CAMERA, PATH, image_at, one_torch_thread  # noqa: F401
from test_refine_scene import build_renderer

R_BODY_CAMERA = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def test_polled_render_is_the_keyframe_render_in_chunks():
    renderer = build_renderer(cells=1, coarse=12, fine=12)
    config = KeyframeConfig(levels=3, patches=20)
    guide = Pyramid.build(image_at(PATH[0]), 3)
    calls = []
    pixels = field_pixels(renderer, CAMERA, PATH[0], 1, config.precision)
    polled = render_keyframe_polled(pixels, CAMERA, PATH[0], guide, config, 64, lambda: calls.append(1))
    whole = render_keyframe(renderer, CAMERA, PATH[0], guide, 1, config)
    assert polled.rays == whole.rays == 20 * 16 and len(calls) == 5  # ceil(320 / 64)
    for a, b in zip(polled.levels, whole.levels):
        np.testing.assert_allclose(a.points, b.points, atol=1e-4)
        np.testing.assert_allclose(a.intensity, b.intensity, atol=1e-6)

    def stop_before_the_third_chunk():
        calls.append(1)
        if len(calls) == 8:
            raise Cancelled

    with pytest.raises(Cancelled):
        render_keyframe_polled(pixels, CAMERA, PATH[0], guide, config, 64, stop_before_the_third_chunk)
    assert len(calls) == 8


def _tile_gone(poll):
    raise OSError("tile gone")


def test_worker_delivers_results_and_errors_once_per_generation():
    worker = KeyframeWorker()
    try:
        gen = worker.cancel()
        worker.submit(gen, lambda poll: "keyframe")
        assert worker.wait_idle(30.0)
        assert worker.take(gen) == "keyframe" and worker.take(gen) is None
        worker.submit(gen, _tile_gone)
        assert worker.wait_idle(30.0)
        with pytest.raises(OSError, match="tile gone"):
            worker.take(gen)
        assert worker.take(gen) is None
        worker.submit(gen - 1, lambda poll: "stale")  # an old generation's job is ignored
        assert worker.wait_idle(30.0) and worker.take(gen) is None and worker.take(gen - 1) is None
    finally:
        worker.close()


def test_cancel_aborts_a_running_job_at_its_next_poll():
    worker = KeyframeWorker()
    started, polls = threading.Event(), []

    def endless(poll):
        started.set()
        while True:
            polls.append(1)
            poll()
            time.sleep(0.001)

    try:
        gen = worker.cancel()
        worker.submit(gen, endless)
        assert started.wait(30.0)
        new = worker.cancel()
        assert worker.wait_idle(30.0)  # the job raised Cancelled at its next poll
        assert worker.take(gen) is None and worker.take(new) is None and polls
        assert worker.timings() == []  # a cancelled render is not timed
    finally:
        worker.close()


def test_worker_times_finished_renders_in_wall_clock_and_thread_cpu():
    worker = KeyframeWorker()

    def sleepy(poll):
        time.sleep(0.05)  # waiting, as for a core taken by another thread: wall time, no CPU time
        return "keyframe"

    try:
        gen = worker.cancel()
        worker.submit(gen, sleepy)
        assert worker.wait_idle(30.0) and worker.take(gen) == "keyframe"
        worker.submit(gen, _tile_gone)
        assert worker.wait_idle(30.0)
        with pytest.raises(OSError):
            worker.take(gen)
        [(wall, cpu)] = worker.timings()  # the failed render is not timed
        assert wall >= 0.05 and 0 <= cpu < 0.04
    finally:
        worker.close()


def test_autopilot_samples_reach_the_motion_model():
    feed = AutopilotFeed()
    motion = MotionModel(r_body_camera=R_BODY_CAMERA)
    motion.add_estimate(1_000_000, PATH[0])
    body = motion.r_ned_drb @ PATH[0][:, :3] @ R_BODY_CAMERA.T
    heading = float(np.arctan2(body[1, 0], body[0, 0]))  # the autopilot's heading agrees with the estimate's
    for t in (900_000, 1_000_000, 1_100_000):
        feed.on_mavlink_message("ATTITUDE", SimpleNamespace(roll=0.0, pitch=0.0, yaw=heading + 0.1 * (t / 1e6 - 1.0), yawspeed=0.1,
                                                          time_boot_ms=t // 1000), t)
        feed.on_mavlink_message("LOCAL_POSITION_NED", SimpleNamespace(x=t / 1e6, y=0.0, z=-50.0, vx=1.0, vy=0.0, vz=0.0,
                                                                           time_boot_ms=t // 1000), t)
    feed.on_mavlink_message("ATTITUDE", SimpleNamespace(roll=float("nan"), pitch=0.0, yaw=0.0, yawspeed=0.0, time_boot_ms=1200),
                            1_200_000)
    feed.on_mavlink_message("HEARTBEAT", SimpleNamespace(), 1_000_000)
    assert feed.drain(motion) == 6 and feed.drain(motion) == 0  # the NaN one is skipped
    p = motion.predict(1_100_000)
    assert (p.rotation, p.translation) == (SOURCE_ATTITUDE, SOURCE_POSITION)
    # 0.1 m north = 0.1 m towards DRB -back (the default geo-reference: back = south).
    np.testing.assert_allclose(p.c2w[:, 3] - PATH[0][:, 3], [0.0, 0.0, -0.1], atol=1e-9)
    ahead = motion.predict(1_300_000)  # 200 ms past the last position sample: along its 1 m/s north
    np.testing.assert_allclose(ahead.c2w[:, 3] - PATH[0][:, 3], [0.0, 0.0, -0.3], atol=1e-9)


def test_boot_clock_keeps_the_autopilots_spacing_through_a_burst():
    """Samples 100 ms apart on the autopilot arrive 2-8 ms late, then a 1.5 s stall delivers
    fifteen at once: their stamps stay 100 ms apart; a reboot restarts the estimate."""
    clock = BootClock()
    rng = np.random.default_rng(0)
    stamps = [clock.stamp(k * 100, 5_000_000 + k * 100_000 + int(rng.uniform(2_000, 8_000))) for k in range(10)]
    burst = [clock.stamp(k * 100, 5_000_000 + 2_500_000) for k in range(10, 25)]  # all read at t = 7.5 s
    steps = np.diff(stamps + burst)
    assert np.all(np.abs(steps - 100_000) <= 6_000) and stamps[0] - 5_000_000 < 8_100
    after_reboot = clock.stamp(50, 9_000_000)  # time_boot_ms back to 50 ms
    assert after_reboot == 9_000_000


def test_the_mavlink_link_hands_autopilot_messages_to_the_hook():
    """The daemon's hook (``MavlinkLink(on_message=...)``, fed from the localiser's
    ``on_mavlink_message``): every autopilot message, stamped on the link clock; a hook that
    raises does not stop the link."""
    from daemon_fixtures import FakeAutopilot, now_us
    from latitude_edge.config import MavlinkSection
    from latitude_edge.daemon.eventlog import EventLog
    from latitude_edge.frames import GeoReference
    from latitude_edge.links.clock import Clock
    from latitude_edge.links.mavlink_out import MavlinkLink

    seen = []

    def hook(kind, msg, received_us):
        seen.append((kind, msg.get_srcSystem(), received_us))
        raise RuntimeError("consumer bug")

    ap = FakeAutopilot()
    link = MavlinkLink(MavlinkSection(connection=f"udpout:127.0.0.1:{ap.port}"), Clock("unix"), GeoReference(47.0, 8.0, 400.0),
                       lambda: True, lambda: 4, EventLog(rate_limit_s=0.0), on_message=hook)
    start = now_us()
    link.start()
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len([s for s in seen if s[0] == "HEARTBEAT"]) < 2:
            time.sleep(0.01)
        beats = [s for s in seen if s[0] == "HEARTBEAT"]
        assert len(beats) >= 2 and all(src == 1 and start <= t <= now_us() for _, src, t in beats)
        assert link.running
    finally:
        link.close()
        ap.close()
