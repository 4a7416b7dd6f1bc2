"""The real pipeline inside the serve loop: scene frames over loopback Zenoh, poses over UDP
MAVLink to the fake autopilot, status over the queryable.

``[gate] frame_timeout_s`` keeps its default (1 s) although the global fix takes longer (about
1.2 s here, 20 s on the edge map): the timeout counts from when the localiser hands a result
back, so the daemon tracks on after the fix instead of declaring LOST.
"""

from __future__ import annotations

import time

from daemon_fixtures import FakeAutopilot, client_session, daemon_config, free_port, now_us, query_json, running_daemon
from latitude_edge.links.frame_codec import FrameEncoding, encode_image_frame
from latitude_edge.pipeline import build_localiser
from test_pipeline_scene import CAMERA, GEO, OPTIONS, PATH, image_at, one_torch_thread, scene  # noqa: F401


def _outcomes(localiser) -> int:
    """Frames the localiser has finished (each ends in exactly one of these counters)."""
    counters = localiser.status()["counters"]
    return sum(v for k, v in counters.items() if k in ("global_fixes", "tracked", "cancelled") or k.startswith("failed_"))


def test_serve_loop_with_the_pipeline_acquires_then_tracks(scene):
    images = [image_at(c2w) for c2w in PATH]
    zenoh_port, autopilot = free_port(), FakeAutopilot()
    options = {"map": str(scene.map_dir), "regressor": str(scene.regressor), **OPTIONS}
    # The camera waits for each frame's outcome and keyframe (up to 60 s each, whatever the load), so the
    # daemon's frame timeout must not count those waits as a lost camera.
    cfg = daemon_config(zenoh_port, autopilot.port, frames={"max_age_ms": 3000.0}, gate={"frame_timeout_s": 120.0},
                        geo_reference=dict(GEO), localiser={"factory": "latitude_edge.pipeline:build_localiser", "options": options})
    localiser = build_localiser(cfg)
    try:
        with running_daemon(cfg, localiser):
            session = client_session(zenoh_port)
            try:
                publisher = session.declare_publisher(cfg.frames.key)
                next_put = time.monotonic()
                for k, image in enumerate(images):  # a 10 Hz camera after the fix of frame 0
                    time.sleep(max(0.0, next_put - time.monotonic()))
                    stamp = now_us()
                    publisher.put(encode_image_frame(k, stamp, CAMERA, image, FrameEncoding.PNG))
                    deadline = time.monotonic() + 60.0  # one frame at a time: none waits, whatever the load
                    while _outcomes(localiser) <= k and time.monotonic() < deadline:
                        time.sleep(0.005)
                    localiser.wait_for_keyframe(60.0)
                    next_put = max(next_put + 0.1, time.monotonic())
                time.sleep(0.2)
                status = query_json(session, cfg.zenoh.status_key)
            finally:
                session.close()
        counters = status["counters"]
        assert status["state"] == "TRACKING" and status["reset_counter"] == 0
        assert counters["localiser_errors"] == 0 and counters["tile_errors"] == 0 and counters["lost_events"] == 0
        assert counters["frames_dropped"] == 0 and counters["poses_accepted"] == len(PATH)
        assert counters["poses_sent"] >= len(PATH) - 1  # the fix's own pose is too late (> max_pose_age_ms)
        assert len(autopilot.messages("VISION_POSITION_ESTIMATE")) == counters["poses_sent"]
        ours = localiser.status()["counters"]
        assert ours["global_fixes"] == 1 and ours["tracked"] == len(PATH) - 1
        assert "localiser_align" in status["timing_ms"]
    finally:
        localiser.close()
        autopilot.close()
