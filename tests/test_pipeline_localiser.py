"""The pipeline end to end on the tiny scene (``test_pipeline_scene``), driven like the daemon:
global fix from the ONNX prior, tracking with keyframes renewed on the worker thread, a stale
frame, a garbage frame, a teleport (relocalisation and the daemon's reset_counter), a corrupt
tile and cancellation."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import pytest

from latitude_edge.config import GateSection
from latitude_edge.daemon.localiser import FixKind, LocalisationResult, ProcessControl, Watchdog
from latitude_edge.daemon.state import State, Tracker as DaemonStates
from latitude_edge.maps.tile_pack import TilePackError, TileStore
from latitude_edge.pipeline import build_localiser
from test_pipeline_scene import (FAR_TILE, JUMP, OPTIONS, PATH, frame, garbage_image, image_at, one_torch_thread, pose_error,  # noqa: F401
                                 prior_truth, scene)

#: The daemon's gate for these runs: LOST after two failures, as the pipeline's default
#: ``failures_before_relocalise``.
GATE = GateSection(lost_after=2)


def control() -> ProcessControl:
    return ProcessControl(threading.Event(), Watchdog(5.0))


@dataclass
class Step:
    """One frame of the scripted flight: what was shown, what came back, what the daemon did."""

    label: str
    truth: np.ndarray | None
    result: LocalisationResult | None
    state: State
    reset_counter: int


def _fly(localiser, script, gate: GateSection = GATE) -> list[Step]:
    """Run ``script`` [(label, k, image, truth)] through ``localiser`` and the daemon's state
    machine with ``gate`` as the serve loop does (LOST -> reset()). The daemon's intake rejects
    a frame not newer than the last (label ``stale``) before the localiser sees it: here the
    localiser is asked anyway, and the state machine is not."""
    states, ctl, steps = DaemonStates(gate), control(), []
    for label, k, image, truth in script:
        f = frame(image, k)
        result = localiser.process(f, ctl)
        if label == "stale":
            steps.append(Step(label, truth, result, states.state, states.reset_counter))
            continue
        states.begin_frame()
        verdict = states.on_result(f.capture_usec, result, f.capture_usec)
        if verdict.ok:
            states.mark_sent(f.capture_usec, result)
        elif states.state is State.LOST:
            localiser.reset()
        localiser.wait_for_keyframe(60.0)  # deterministic: renewals land before the next frame
        steps.append(Step(label, truth, result, states.state, states.reset_counter))
    return steps


@pytest.fixture(scope="module")
def flight(scene):
    localiser = build_localiser(scene.config())
    script = [(f"path{k}", k, image_at(c2w), c2w) for k, c2w in enumerate(PATH[:7])]
    script += [("stale", 6, image_at(PATH[6]), None), ("garbage", 6.5, garbage_image(), None)]
    script += [(f"path{k}", k, image_at(PATH[k]), PATH[k]) for k in (7, 8, 9)]
    script += [(f"jump{j}", 10 + j, image_at(c2w), c2w) for j, c2w in enumerate(JUMP)]
    try:
        yield localiser, {s.label: s for s in _fly(localiser, script)}
    finally:
        localiser.close()


def test_global_fix_converges_from_the_perturbed_prior(flight):
    _, steps = flight
    first = steps["path0"]
    r = first.result
    assert r is not None and r.kind is FixKind.GLOBAL
    prior_m, prior_deg = pose_error(r.prior_c2w, first.truth)
    assert prior_m > 2.5 and prior_deg > 2.5  # the regressor's 2.9 m / 2.7 deg
    assert np.allclose(r.prior_c2w, prior_truth(first.truth), atol=0.05)
    err_m, err_deg = pose_error(r.c2w, first.truth)
    assert err_m < 0.3 and err_deg < 0.3, (err_m, err_deg)
    cov = r.covariance
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    sigma = np.sqrt(np.diag(cov))
    assert np.all(sigma[:3] > 0.005) and np.all(sigma[:3] < 1.0) and np.all(sigma[3:] < np.radians(1.0))
    assert 0 < r.residual < 1e-3
    assert {"prior", "tiles", "refine", "keyframe", "align", "total"} <= set(r.timing_ms)
    assert first.state is State.TRACKING and first.reset_counter == 0


def test_tracking_follows_the_path_with_keyframes_renewed_off_line(flight):
    localiser, steps = flight
    tracked = [steps[f"path{k}"] for k in range(1, 10)]
    for s in tracked:
        assert s.result is not None and s.result.kind is FixKind.TRACK and s.result.prior_c2w is None, s.label
        err_m, err_deg = pose_error(s.result.c2w, s.truth)
        assert err_m < 0.5 and err_deg < 0.5, (s.label, err_m, err_deg)
        sigma = np.sqrt(np.diag(s.result.covariance))
        assert np.all(sigma > 0) and sigma[:3].max() < 1.0
        assert {"pyramid", "align", "total"} <= set(s.result.timing_ms)
    # The flight covers 14 m; keyframes are renewed every 2.5 m, all by the worker.
    status = localiser.status()
    renewed = status["counters"]["keyframes_renewed"]
    assert renewed >= 3
    timing = status["keyframes"]
    assert timing["renewal_lag_ms"]["n"] == renewed
    assert timing["render_ms"]["n"] >= renewed  # every install was rendered; a last render may be waiting
    assert 0 < timing["render_cpu_ms"]["mean"] <= timing["render_cpu_ms"]["max"]
    assert 0 < timing["render_ms"]["mean"] <= timing["render_ms"]["p95"] <= timing["render_ms"]["max"]


def test_stale_and_garbage_frames_give_no_pose_and_tracking_resumes(flight):
    localiser, steps = flight
    assert steps["stale"].result is None and steps["garbage"].result is None
    assert localiser.status()["counters"]["failed_stale_frame"] == 1
    assert steps["garbage"].state is State.TRACKING  # one failure: the daemon keeps tracking
    after = steps["path7"].result
    assert after is not None and after.kind is FixKind.TRACK  # no global fix needed
    assert pose_error(after.c2w, PATH[7])[0] < 0.5


def test_a_jump_gives_no_pose_then_a_global_fix_and_one_reset(flight):
    _, steps = flight
    assert steps["jump0"].result is None and steps["jump1"].result is None
    assert steps["jump1"].state is State.LOST and steps["jump1"].reset_counter == 0  # losing track is no reset
    refix = steps["jump2"]
    assert refix.result.kind is FixKind.GLOBAL and refix.result.prior_c2w is not None
    err_m, err_deg = pose_error(refix.result.c2w, JUMP[2])
    assert err_m < 0.3 and err_deg < 0.3, (err_m, err_deg)
    assert refix.state is State.TRACKING and refix.reset_counter == 1  # the daemon saw the jump
    last = steps["jump3"]
    assert last.result.kind is FixKind.TRACK and pose_error(last.result.c2w, JUMP[3])[0] < 0.5 and last.reset_counter == 1
    kinds = [s.result.kind for s in steps.values() if s.result is not None]
    assert kinds.count(FixKind.GLOBAL) == 2


def test_a_relocalisation_reaches_a_daemon_still_tracking_and_is_one_reset(scene):
    """The daemon's default ``lost_after`` (5) is above ``failures_before_relocalise`` (2): the
    re-fix after a jump arrives while the daemon still tracks, and is taken as a re-acquisition."""
    gate = GateSection()
    assert gate.lost_after > 2
    localiser = build_localiser(scene.config())
    script = [(f"path{k}", k, image_at(PATH[k]), PATH[k]) for k in range(3)]
    script += [(f"jump{j}", 3 + j, image_at(c2w), c2w) for j, c2w in enumerate(JUMP)]
    try:
        steps = {s.label: s for s in _fly(localiser, script, gate)}
    finally:
        localiser.close()
    assert steps["jump0"].result is None and steps["jump1"].result is None
    assert steps["jump1"].state is State.TRACKING and steps["jump1"].reset_counter == 0
    refix = steps["jump2"]
    assert refix.result.kind is FixKind.GLOBAL and pose_error(refix.result.c2w, JUMP[2])[0] < 0.3
    assert refix.state is State.TRACKING and refix.reset_counter == 1  # accepted at once, one reset
    last = steps["jump3"]
    assert last.result.kind is FixKind.TRACK and last.state is State.TRACKING and last.reset_counter == 1


def test_garbage_while_acquiring_gives_no_pose(scene):
    localiser = build_localiser(scene.config())
    try:
        assert localiser.process(frame(garbage_image(1), 0), control()) is None
        assert not localiser.tracking
        assert any(k.startswith("failed_fix_") for k in localiser.status()["counters"])
    finally:
        localiser.close()


def test_a_corrupt_tile_is_a_clear_error_and_the_other_tiles_keep_working(scene, tmp_path):
    map_dir = scene.copy_map(tmp_path)
    manifest = TileStore(map_dir, 1 << 30).manifest
    (cell,) = manifest.tile_cells[FAR_TILE]
    path = map_dir / manifest.cell_files[cell].file
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    localiser = build_localiser(scene.config(tmp_path, map=str(map_dir)))
    try:
        with pytest.raises(TilePackError, match=path.name):  # the daemon counts tile_errors and skips the frame
            localiser.process(frame(image_at(JUMP[0]), 0), control())
        status = localiser.status()
        assert not status["tracking"] and FAR_TILE in status["tiles"]["failed_tiles"]
        result = localiser.process(frame(image_at(PATH[0]), 1), control())  # away from the bad tile
        assert result is not None and result.kind is FixKind.GLOBAL and pose_error(result.c2w, PATH[0])[0] < 0.3
        assert FAR_TILE not in localiser.status()["tiles"]["tiles_loaded"]
    finally:
        localiser.close()


class CountingWatchdog(Watchdog):
    """Sets ``stop`` on the ``after``-th progress report."""

    def __init__(self, stop: threading.Event, after: int) -> None:
        super().__init__(5.0)
        self.stop, self.after, self.kicks = stop, after, 0

    def kick(self) -> None:
        super().kick()
        self.kicks += 1
        if self.kicks == self.after:
            self.stop.set()


def test_stop_cancels_a_global_fix_at_the_next_step(scene):
    localiser = build_localiser(scene.config())
    try:
        stop = threading.Event()
        dog = CountingWatchdog(stop, after=5)
        assert localiser.process(frame(image_at(PATH[0]), 0), ProcessControl(stop, dog)) is None
        assert dog.kicks == 5  # nothing ran after the stop but the check that saw it
        assert localiser.status()["counters"] == {"cancelled": 1} and not localiser.tracking
        idle = CountingWatchdog(threading.Event(), after=0)
        idle.stop.set()
        assert localiser.process(frame(image_at(PATH[0]), 1), ProcessControl(idle.stop, idle)) is None
        assert idle.kicks == 0 and localiser.status()["counters"] == {"cancelled": 2}
    finally:
        localiser.close()


def test_keyframe_render_errors_keep_or_drop_the_track(scene, monkeypatch):
    """A renewal that fails to render keeps the old keyframe (the tracker asks again); one whose
    tile cannot be loaded drops the track and is raised for the daemon to count."""
    import latitude_edge.pipeline.localiser as module

    localiser = build_localiser(scene.config(tracker={"renew_translation_m": 1.0, "keyframe": {"levels": 3, "patches": 96},
                                                      "align": {"iterations": [6, 6, 8]}}))
    ctl = control()
    errors = [ValueError("flat guide"), ValueError("flat guide"), TilePackError("cells/cell_0.safetensors: bad hash")]

    def failing(*args, **kwargs):
        raise errors.pop(0)

    try:
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        monkeypatch.setattr(module, "render_keyframe_polled", failing)
        results = []
        with pytest.raises(TilePackError, match="bad hash"):
            for k in range(1, len(PATH)):
                results.append(localiser.process(frame(image_at(PATH[k]), k), ctl))
                localiser.wait_for_keyframe(60.0)
        assert all(r is not None and r.kind is FixKind.TRACK for r in results)
        counters = localiser.status()["counters"]
        assert counters["keyframe_errors"] == 2 and counters["keyframe_tile_errors"] == 1
        assert "keyframes_renewed" not in counters and not localiser.tracking
    finally:
        localiser.close()


def test_a_slow_fix_is_caught_up_with_delta_odometry(scene):
    """The fix is made on frame 0 while the vehicle flies on; the next frame processed is frame
    6 (9.6 m further, beyond the keyframe renewal distance). The autopilot's LOCAL_POSITION_NED
    (in its own, shifted origin) carries the fix there, a keyframe is rendered at the carried
    pose and the frame is aligned to it: a TRACK pose verified on frame 6, never the carried
    one itself; tracking goes on from there, on a keyframe rendered at the verified pose."""
    from types import SimpleNamespace

    from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
    from test_pipeline_scene import FRAME_US

    localiser = build_localiser(scene.config())
    try:
        ctl = control()
        fix = localiser.process(frame(image_at(PATH[0]), 0), ctl)
        assert fix is not None and fix.kind is FixKind.GLOBAL
        velocity = R_NED_DRB_SOUTH_BACK @ ((PATH[1][:, 3] - PATH[0][:, 3]) / (FRAME_US * 1e-6))
        for k in range(8):
            ned = R_NED_DRB_SOUTH_BACK @ PATH[k][:, 3] + np.array([20.0, -5.0, 3.0])
            t_us = frame(image_at(PATH[k]), k).capture_usec
            msg = SimpleNamespace(x=ned[0], y=ned[1], z=ned[2], vx=velocity[0], vy=velocity[1], vz=velocity[2], time_boot_ms=t_us // 1000)
            localiser.on_mavlink_message("LOCAL_POSITION_NED", msg, t_us)
        caught = localiser.process(frame(image_at(PATH[6]), 6), ctl)
        assert caught is not None and caught.kind is FixKind.TRACK, localiser.status()["last_failure"]
        assert pose_error(caught.c2w, PATH[6])[0] < 0.5
        assert localiser.status()["counters"]["caught_up"] == 1
        # The catch-up's keyframe was rendered at the carried pose: one at the verified pose is
        # rendered on the worker at once and installed with the next frame.
        assert localiser.wait_for_keyframe(60.0)
        nxt = localiser.process(frame(image_at(PATH[7]), 7), ctl)
        assert nxt is not None and nxt.kind is FixKind.TRACK and pose_error(nxt.c2w, PATH[7])[0] < 0.5
        assert localiser.status()["counters"]["keyframes_renewed"] == 1
    finally:
        localiser.close()


def test_a_relocalisation_after_a_verified_track_starts_from_the_odometry(scene):
    """The track is verified on frame 1, then the daemon goes LOST (reset); the next global fix
    (frame 4) starts from frame 1's pose carried by the autopilot's increments, not from the
    regressor (2.9 m off by construction)."""
    localiser = build_localiser(scene.config())
    try:
        ctl = control()
        _stream_autopilot(localiser, scene, range(6))  # the autopilot streams from the start
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        tracked = localiser.process(frame(image_at(PATH[1]), 1), ctl)
        assert tracked is not None and tracked.kind is FixKind.TRACK
        localiser.reset()
        refix = localiser.process(frame(image_at(PATH[4]), 4), ctl)
        assert refix is not None and refix.kind is FixKind.GLOBAL
        assert localiser.status()["counters"]["fix_from_odometry"] == 1
        assert pose_error(refix.prior_c2w, PATH[4])[0] < 0.5 < pose_error(prior_truth(PATH[4]), PATH[4])[0]
        assert pose_error(refix.c2w, PATH[4])[0] < 0.3
    finally:
        localiser.close()


def _stream_autopilot(localiser, scene, frames, offset_ned_m=(0.0, 0.0, 0.0)) -> None:
    """Feed ``localiser`` the autopilot's ATTITUDE and LOCAL_POSITION_NED (exact, the map's
    origin and heading, positions moved by ``offset_ned_m``) at the times of the PATH frames ``frames``."""
    from types import SimpleNamespace

    import torch

    from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
    from latitude_edge.geometry import matrix_to_euler321
    from test_pipeline_scene import FRAME_US

    r_body_camera = np.array(scene.config().mount.r_body_camera)
    velocity = R_NED_DRB_SOUTH_BACK @ ((PATH[1][:, 3] - PATH[0][:, 3]) / (FRAME_US * 1e-6))
    yaw_rate = np.radians(0.5) / (FRAME_US * 1e-6)  # the path turns 0.5 degrees a frame
    for k in frames:
        t_us = frame(image_at(PATH[k]), k).capture_usec
        ned = R_NED_DRB_SOUTH_BACK @ PATH[k][:, 3] + np.asarray(offset_ned_m)
        rpy = matrix_to_euler321(torch.from_numpy(R_NED_DRB_SOUTH_BACK @ PATH[k][:, :3] @ r_body_camera.T)).numpy()
        localiser.on_mavlink_message("ATTITUDE", SimpleNamespace(roll=rpy[0], pitch=rpy[1], yaw=rpy[2], yawspeed=yaw_rate,
                                                                 time_boot_ms=t_us // 1000), t_us)
        localiser.on_mavlink_message("LOCAL_POSITION_NED", SimpleNamespace(x=ned[0], y=ned[1], z=ned[2], vx=velocity[0],
                                                                           vy=velocity[1], vz=velocity[2],
                                                                           time_boot_ms=t_us // 1000), t_us)


def test_a_failing_track_is_relocked_from_the_odometry_not_refixed(scene):
    """Two garbage frames fail the track (``failures_before_relocalise`` = 2); the next frame,
    4 m on, is relocated from frame 1's pose carried by the autopilot's increments (a keyframe
    rendered there, the grid of starts): a TRACK pose verified on it, no second global fix."""
    localiser = build_localiser(scene.config())
    try:
        ctl = control()
        _stream_autopilot(localiser, scene, range(8))
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        assert localiser.process(frame(image_at(PATH[1]), 1), ctl).kind is FixKind.TRACK
        assert localiser.process(frame(garbage_image(1), 1.5), ctl) is None
        assert localiser.process(frame(garbage_image(2), 2.5), ctl) is None
        assert localiser.tracking  # relocking, not dropped
        relocked = localiser.process(frame(image_at(PATH[5]), 5), ctl)
        assert relocked is not None and relocked.kind is FixKind.TRACK, localiser.status()["last_failure"]
        assert pose_error(relocked.c2w, PATH[5])[0] < 0.5
        counters = localiser.status()["counters"]
        assert counters["relocked"] == 1 and counters["global_fixes"] == 1 and "caught_up" not in counters
        assert localiser.wait_for_keyframe(60.0)
        nxt = localiser.process(frame(image_at(PATH[6]), 6), ctl)
        assert nxt is not None and nxt.kind is FixKind.TRACK and pose_error(nxt.c2w, PATH[6])[0] < 0.5
    finally:
        localiser.close()


def test_without_odometry_a_failing_track_is_dropped_at_once(scene):
    """No autopilot increments: the streak drops the track (the next frame gets a global fix)."""
    localiser = build_localiser(scene.config())
    try:
        ctl = control()
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        assert localiser.process(frame(image_at(PATH[1]), 1), ctl).kind is FixKind.TRACK
        assert localiser.process(frame(garbage_image(1), 1.5), ctl) is None
        assert localiser.process(frame(garbage_image(2), 2.5), ctl) is None
        assert not localiser.tracking and "relocked" not in localiser.status()["counters"]
    finally:
        localiser.close()


def test_without_an_anchor_a_refix_starts_from_the_autopilots_own_pose(scene):
    """After a fix, the autopilot fuses our poses in the map's frame: when the dropped track's
    anchor cannot be used (here anchor_max_age_s = 0), the next fix starts from the autopilot's
    absolute ATTITUDE + LOCAL_POSITION_NED, not from the regressor (2.9 m off by construction)."""
    localiser = build_localiser(scene.config(anchor_max_age_s=0.0))
    try:
        ctl = control()
        _stream_autopilot(localiser, scene, range(6))
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        localiser.reset()
        refix = localiser.process(frame(image_at(PATH[4]), 4), ctl)
        assert refix is not None and refix.kind is FixKind.GLOBAL
        counters = localiser.status()["counters"]
        assert counters["fix_from_autopilot"] == 1 and "fix_from_odometry" not in counters
        assert pose_error(refix.prior_c2w, PATH[4])[0] < 0.05 and pose_error(refix.c2w, PATH[4])[0] < 0.3
    finally:
        localiser.close()


def test_across_a_reset_of_the_autopilots_estimate_a_relock_coasts_on_constant_velocity(scene):
    """The autopilot's position jumps 10 m after frame 2 (its estimate reset, e.g. snapped to our
    first pose): no increment spans the gap, so after two garbage frames the relock starts from
    the constant-velocity prediction of frames 1-2 (150 ms on) and is verified on frame 4."""
    localiser = build_localiser(scene.config())
    try:
        ctl = control()
        _stream_autopilot(localiser, scene, range(3))
        assert localiser.process(frame(image_at(PATH[0]), 0), ctl).kind is FixKind.GLOBAL
        for k in (1, 2):
            assert localiser.process(frame(image_at(PATH[k]), k), ctl).kind is FixKind.TRACK
        _stream_autopilot(localiser, scene, range(3, 8), offset_ned_m=(10.0, 0.0, 0.0))
        assert localiser.process(frame(garbage_image(1), 2.5), ctl) is None
        assert localiser.process(frame(garbage_image(2), 3.0), ctl) is None
        assert localiser.tracking and localiser.motion.autopilot_resets == 1
        relocked = localiser.process(frame(image_at(PATH[4]), 4), ctl)
        assert relocked is not None and relocked.kind is FixKind.TRACK, localiser.status()["last_failure"]
        assert pose_error(relocked.c2w, PATH[4])[0] < 0.5 and localiser.status()["counters"]["relocked"] == 1
    finally:
        localiser.close()


def test_the_trace_records_every_tracked_and_failed_frame_and_what_was_sent(scene, tmp_path):
    """With ``trace`` and ``smoothing`` on and the autopilot streaming: one JSON line per tracked
    or failed frame (the global fix is not traced), the sent pose of a smoothed frame is the one
    returned (the candidate is the frame's own fit), a failed frame sends nothing."""
    import json

    from latitude_edge.tracking.smoothing import SmoothingConfig

    trace = tmp_path / "trace.jsonl"
    localiser = build_localiser(scene.config(tmp_path, trace={"path": str(trace)}, smoothing={"time_constant_s": 1.0}))
    assert localiser.options.smoothing == SmoothingConfig(time_constant_s=1.0)
    try:
        ctl = control()
        _stream_autopilot(localiser, scene, range(6))
        results = []
        for label, k, image in [("fix", 0, image_at(PATH[0])), ("t1", 1, image_at(PATH[1])), ("t2", 2, image_at(PATH[2])),
                                ("garbage", 2.5, garbage_image()), ("t3", 3, image_at(PATH[3]))]:
            results.append((label, localiser.process(frame(image, k), ctl)))
            localiser.wait_for_keyframe(60.0)
    finally:
        localiser.close()
    lines = [json.loads(line) for line in trace.read_text().splitlines()]
    assert [(r["kind"], r["ok"]) for r in lines] == [("track", True), ("track", True), ("track", False), ("track", True)]
    failed = lines[2]
    assert failed["sent"] is None and failed["failures"]
    by_label = dict(results)
    for line, label in zip([lines[0], lines[1], lines[3]], ("t1", "t2", "t3")):
        sent = by_label[label].c2w
        np.testing.assert_allclose(line["sent"]["p"], sent[:, 3], atol=1e-4)
        assert line["keyframe_age_ms"] >= 0 and line["sources"][0] == "autopilot_local_position" and line["keyframe_rays"] > 0
        assert 0 < line["rms"] and 0 <= line["inliers"] <= 1 and line["sigma_m"] > 0
    counters = localiser.status()["counters"]
    assert counters["smoothed"] >= 1  # t2 (t1 starts the filter; t3 follows a failed frame within max_gap_s)
    assert lines[1]["sent"]["p"] != lines[1]["candidate"]["p"]


def test_a_render_budget_shrinks_the_keyframes_when_renders_are_slow(scene):
    """A 1 ms budget no render meets: after the first renders the keyframes get the floor's
    patches (and still track); without a budget the configured count stays."""
    for budget_ms, expected in ((0.0, 96), (1.0, 24)):  # the scene's tracker.keyframe.patches is 96
        localiser = build_localiser(scene.config(keyframe_render_budget_ms=budget_ms, keyframe_min_patches=24))
        try:
            ctl = control()
            for k in range(5):
                result = localiser.process(frame(image_at(PATH[k]), k), ctl)
                assert result is not None, localiser.status()["last_failure"]
                localiser.wait_for_keyframe(60.0)
            status = localiser.status()
            assert status["keyframes"]["patches"] == expected and status["counters"]["keyframes_renewed"] >= 1
        finally:
            localiser.close()


def test_process_control_time_left_follows_the_daemon_clock_and_the_age_limit():
    now = [5_000_000]
    ctl = ProcessControl(threading.Event(), Watchdog(5.0), lambda: now[0], 160.0)
    assert ctl.time_left_s(4_900_000) == pytest.approx(0.06)
    now[0] = 5_200_000
    assert ctl.time_left_s(4_900_000) == pytest.approx(-0.14)  # already too old to send
    assert control().time_left_s(4_900_000) is None  # no clock, no limit


def test_frames_too_near_their_deadline_skip_the_second_view(scene, tmp_path):
    """With the second view on and every frame already past the age at which its pose is sent,
    the tracked frames still give poses, from their first fit, and count the skipped views."""
    tracker = {**OPTIONS["tracker"], "second_view_gate_m": 0.75}
    localiser = build_localiser(scene.config(tmp_path, tracker=tracker))
    late = ProcessControl(threading.Event(), Watchdog(5.0), lambda: 10 ** 15, 160.0)
    try:
        _stream_autopilot(localiser, scene, range(6))
        assert localiser.process(frame(image_at(PATH[0]), 0), control()).kind is FixKind.GLOBAL
        for k in range(1, 5):
            out = localiser.process(frame(image_at(PATH[k]), k), late)
            assert out is not None and out.kind is FixKind.TRACK and "second_view" not in out.timing_ms
            localiser.wait_for_keyframe(60.0)
    finally:
        localiser.close()
    counters = localiser.status()["counters"]
    assert counters["tracked"] == 4 and counters["second_views_skipped"] >= 1, counters
