"""The tracking loop on a city fly-by: accepted frames, keyframe renewal, failure flags."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.geometry import matrix_to_euler321
from latitude_edge.tracking.keyframe import KeyframeConfig
from latitude_edge.tracking.motion_model import SOURCE_HOLD, SOURCE_POSITION, SOURCE_VELOCITY, MotionModel, Prediction
from latitude_edge.tracking.tracker import Tracker, TrackerConfig, medoid, pose_difference
from tracking_fixtures import CAMERA, FRAME_US, TRACKER, frame, pose, ray_source

CONFIG = TRACKER
#: A nadir mount, image top at the nose (the demo's).
MOUNT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _feed_autopilot(motion: MotionModel, k: int, position_of: int | None = None) -> None:
    """The autopilot's exact ATTITUDE of frame ``k`` and LOCAL_POSITION_NED of frame
    ``position_of`` (default ``k``), stamped at frame ``k``'s time."""
    c2w = pose(k)
    motion.add_attitude(k * FRAME_US, *matrix_to_euler321(torch.from_numpy(R_NED_DRB_SOUTH_BACK @ c2w[:, :3] @ MOUNT.T)).tolist())
    motion.add_local_position(k * FRAME_US, *(R_NED_DRB_SOUTH_BACK @ pose(k if position_of is None else position_of)[:, 3]))


def _tracker(config: TrackerConfig = CONFIG) -> Tracker:
    tracker = Tracker(CAMERA, ray_source(config.keyframe), config)
    tracker.start(0, frame(0)[0], pose(0))
    return tracker


def _tracker_with_autopilot(config: TrackerConfig) -> Tracker:
    """A tracker started at frame 0 whose motion model has the autopilot's exact samples of frames 0-4."""
    motion = MotionModel(R_NED_DRB_SOUTH_BACK, MOUNT)
    for k in range(5):
        _feed_autopilot(motion, k)
    tracker = Tracker(CAMERA, ray_source(config.keyframe), config, motion)
    tracker.start(0, frame(0)[0], pose(0))
    return tracker


def test_tracks_a_fly_by_and_renews_the_keyframe():
    tracker = _tracker(replace(CONFIG, renew_translation_m=1.5))
    first = tracker.track(FRAME_US, frame(1)[0])
    assert first.ok and first.failures == ()
    assert first.prediction.translation == SOURCE_HOLD
    err_m, err_deg = pose_difference(first.c2w, pose(1))
    assert err_m < 0.25 and err_deg < 0.25
    assert not first.keyframe_renewed  # 0.9 m from the keyframe
    second = tracker.track(2 * FRAME_US, frame(2)[0])
    assert second.ok
    assert second.prediction.translation == SOURCE_VELOCITY and second.prediction.rotation == SOURCE_VELOCITY
    # Constant velocity from frame 1's estimate predicts frame 2 to within that estimate's error.
    assert pose_difference(second.prediction.c2w, pose(2))[0] < 2 * err_m + 0.05
    err_m, err_deg = pose_difference(second.c2w, pose(2))
    assert err_m < 0.25 and err_deg < 0.25
    assert second.keyframe_renewed and np.allclose(tracker.keyframe.c2w, second.c2w)
    for cov in (second.covariance_camera, second.covariance_map):
        assert np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() > 0
    # The map-frame covariance is the camera-frame one rotated: same eigenvalues.
    assert np.allclose(np.linalg.eigvalsh(second.covariance_map[:3, :3]), np.linalg.eigvalsh(second.covariance_camera[:3, :3]))
    assert set(second.timings_s) == {"pyramid", "align", "keyframe"}


def test_keyframe_renewal_can_be_left_to_the_caller():
    tracker = _tracker(replace(CONFIG, renew_translation_m=0.5, renew_inline=False))
    old = tracker.keyframe
    first = tracker.track(FRAME_US, frame(1)[0])
    assert first.ok and first.keyframe_requested and not first.keyframe_renewed
    request = tracker.request
    assert request.t_us == FRAME_US and np.array_equal(request.c2w, first.c2w)
    second = tracker.track(2 * FRAME_US, frame(2)[0])  # still on the old keyframe; no second request
    assert second.ok and not second.keyframe_requested and tracker.keyframe is old
    tracker.set_keyframe(tracker.source(CAMERA, request.c2w, request.guide))
    assert tracker.request is None and tracker.keyframe is not old
    assert tracker.track(3 * FRAME_US, frame(3)[0]).ok


def test_renewals_are_rendered_ahead_by_the_measured_renewal_lag():
    """Keyframes rendered elsewhere arrive a renewal lag after their request. The first request
    (no lag measured yet) is at the accepted pose with the frame as its guide; its keyframe is
    installed before frame 3 (a lag of 0.2 s, which ``set_keyframe`` returns), so the next
    request is carried 0.2 s ahead by the autopilot's increments (to frame 5's pose, from frame
    3's), with the frame reprojected there as its guide (closer to frame 5's image than frame 3's
    own); without the increments, or with ``renew_lead_max_s = 0``, it stays at the accepted
    pose. A keyframe installed without a time, or with no request pending, measures no lag."""
    config = replace(CONFIG, renew_translation_m=0.5, renew_inline=False)
    tracker = _tracker_with_autopilot(config)
    for k in (5, 6):
        _feed_autopilot(tracker.motion, k)
    first = tracker.track(FRAME_US, frame(1)[0])
    assert first.ok and first.keyframe_requested
    request = tracker.request
    assert np.array_equal(request.c2w, first.c2w)
    assert np.array_equal(request.guide.levels[0].intensity, tracker.pyramid(frame(1)[0]).levels[0].intensity)
    assert tracker.track(2 * FRAME_US, frame(2)[0]).ok
    with pytest.raises(ValueError, match="keyframe t_us"):
        tracker.set_keyframe(tracker.keyframe, 0)
    assert tracker.set_keyframe(tracker.source(CAMERA, request.c2w, request.guide), 3 * FRAME_US) == pytest.approx(0.2)
    third = tracker.track(3 * FRAME_US, frame(3)[0])
    assert third.ok and third.keyframe_requested
    ahead = tracker.request
    assert pose_difference(ahead.c2w, pose(5))[0] < 0.3 and pose_difference(ahead.c2w, third.c2w)[0] > 1.2
    assert pose_difference(ahead.c2w, pose(5))[1] < 0.5

    def mismatch(image: np.ndarray, k: int) -> float:
        inner = (slice(8, -8), slice(16, -16))
        return float(np.abs(image[inner] - tracker.pyramid(frame(k)[0]).levels[0].intensity[inner]).mean())

    assert mismatch(ahead.guide.levels[0].intensity, 5) < 0.8 * mismatch(tracker.pyramid(frame(3)[0]).levels[0].intensity, 5)
    assert tracker.set_keyframe(tracker.source(CAMERA, ahead.c2w, ahead.guide)) is None
    assert tracker.set_keyframe(tracker.keyframe, 4 * FRAME_US) is None  # no request pending
    assert tracker.track(4 * FRAME_US, frame(4)[0]).ok

    for other in (_tracker(config), _tracker_with_autopilot(replace(config, renew_lead_max_s=0.0))):
        req = None
        for k in (1, 2, 3):
            out = other.track(k * FRAME_US, frame(k)[0])
            assert out.ok
            if k == 2:
                other.set_keyframe(other.source(CAMERA, req.c2w, req.guide), 3 * FRAME_US)
            req = other.request
        assert np.array_equal(req.c2w, out.c2w)


def test_a_big_jump_is_a_failure_not_a_wrong_pose():
    # A fix 25 m off: the frames do not match the keyframe rendered there.
    wrong = pose(0).copy()
    wrong[:, 3] += np.array([0.0, 25.0, 0.0])
    tracker = Tracker(CAMERA, ray_source(), CONFIG)
    tracker.start(0, frame(0)[0], wrong)
    result = tracker.track(FRAME_US, frame(1)[0])
    assert not result.ok and result.c2w is None and result.failures
    assert tracker.motion.last[0] == 0  # nothing accepted


def test_disagreement_with_the_prior_is_a_failure():
    # The prediction (hold at frame 0) is 0.9 m and 1.3 degrees from frame 1: the aligner finds
    # the true pose, which is further from the prior than a tight gate allows.
    tracker = _tracker(replace(CONFIG, gate_translation_m=0.3, gate_rotation_deg=0.3))
    result = tracker.track(FRAME_US, frame(1)[0])
    assert not result.ok and result.failures == ("prior",)
    assert pose_difference(result.candidate_c2w, pose(1))[0] < 0.25


@pytest.mark.parametrize("kind", ["noise", "flat"])
def test_garbage_frames_fail_and_leave_the_state_alone(kind):
    tracker = _tracker()
    rng = np.random.default_rng(0)
    garbage = rng.random(frame(0)[0].shape).astype(np.float32) if kind == "noise" else np.full(frame(0)[0].shape, 0.4, np.float32)
    keyframe = tracker.keyframe
    result = tracker.track(FRAME_US, garbage)
    assert not result.ok and result.c2w is None
    expected = {"noise": {"inliers"}, "flat": {"degenerate", "exposure"}}[kind]
    assert expected <= set(result.failures)
    assert tracker.keyframe is keyframe and tracker.motion.last[0] == 0
    assert tracker.track(2 * FRAME_US, frame(1)[0]).ok  # motion 0.9 m: still inside the gates


def test_tracker_usage_errors():
    tracker = Tracker(CAMERA, ray_source(), CONFIG)
    with pytest.raises(RuntimeError, match="start"):
        tracker.track(0, frame(0)[0])
    with pytest.raises(ValueError, match="frame: expected a 192x96 image"):
        tracker.start(0, np.zeros((10, 10, 3), np.float32), pose(0))
    with pytest.raises(ValueError, match="tracker.align.iterations"):
        TrackerConfig(keyframe=KeyframeConfig(levels=2))
    with pytest.raises(ValueError, match="tracker.gain_range"):
        TrackerConfig(gain_range=(1.5, 2.0))
    tracker.start(FRAME_US, frame(0)[0], pose(0))
    with pytest.raises(ValueError, match="frame t_us"):
        tracker.track(FRAME_US, frame(1)[0])


@pytest.mark.parametrize("offset_m, ok", [((1.2, -0.9, 0.5), True), ((0.0, 14.0, 0.0), False)])
def test_relocate_catches_up_from_a_predicted_pose(offset_m, ok):
    """A frame six frames (5 m) on from the fix: a keyframe rendered at the prediction (1.6 m
    off, as delta odometry over a long fix may be) is aligned from a grid of starts; a
    prediction 14 m off is rejected rather than followed."""
    tracker = _tracker(replace(CONFIG, relocate_radius_m=2.0, relocate_spacing_m=1.0))
    predicted = pose(6).copy()
    predicted[:, 3] += offset_m
    prediction = Prediction(6 * FRAME_US, predicted, SOURCE_HOLD, SOURCE_POSITION)
    pyramid = tracker.pyramid(frame(6)[0])
    out = tracker.relocate(6 * FRAME_US, pyramid, tracker.source(CAMERA, predicted, pyramid), prediction)
    assert out.ok is ok, out.failures
    if ok:
        err_m, err_deg = pose_difference(out.c2w, pose(6))
        assert err_m < 0.25 and err_deg < 0.25
        assert tracker.motion.last[0] == 6 * FRAME_US and tracker.track(7 * FRAME_US, frame(7)[0]).ok
    else:
        assert out.failures and tracker.motion.last[0] == 0  # no pose, no estimate


def test_the_autopilot_height_is_a_height_prior(monkeypatch):
    """With the prediction's position from the autopilot's increments, the aligner gets the
    camera height along the map's down axis as a prior of ``height_prior_m`` (chained until the
    height offset exists, then anchored); with a constant-velocity or held prediction none."""
    import latitude_edge.tracking.tracker as module

    seen = []
    real_align = module.align

    def spy(*args, **kwargs):
        seen.append(args[8] if len(args) > 8 else kwargs.get("height"))
        return real_align(*args, **kwargs)

    monkeypatch.setattr(module, "align", spy)
    tracker = _tracker(replace(CONFIG, height_prior_m=0.25))
    assert tracker.track(FRAME_US, frame(1)[0]).ok and seen[-1] is None  # held: no increments
    for k in range(3):  # the autopilot's LOCAL_POSITION_NED, here exact (NED = r_ned_drb @ DRB)
        tracker.motion.add_local_position(k * FRAME_US + FRAME_US, *(tracker.motion.r_ned_drb @ pose(k + 1)[:, 3]))
    out = tracker.track(2 * FRAME_US, frame(2)[0])
    assert out.ok and out.prediction.translation == SOURCE_POSITION
    prior = seen[-1]
    down = tracker.motion.r_ned_drb[2]
    assert prior.sigma_m == 0.25 and np.array_equal(prior.down_map, down)
    assert prior.height_m == pytest.approx(float(down @ out.prediction.c2w[:, 3]))  # no height offset yet: chained
    # Frame 2's estimate against the autopilot's height there set the offset: frame 3's prior is
    # the autopilot's height plus it, not frame 2's height plus the increment.
    offset = float(down @ out.c2w[:, 3]) - float(down @ pose(2)[:, 3])
    tracker.motion.add_local_position(4 * FRAME_US, *(tracker.motion.r_ned_drb @ pose(4)[:, 3]))
    assert tracker.track(3 * FRAME_US, frame(3)[0]).ok
    assert seen[-1].height_m == pytest.approx(float(down @ pose(3)[:, 3]) + offset)


@pytest.mark.parametrize("autopilot_moves, ok", [(True, True), (False, False)])
def test_a_track_that_slides_away_from_the_odometry_fails(autopilot_moves, ok):
    """The frames move 0.9 m each. When the autopilot's LOCAL_POSITION_NED agrees, the window
    check passes; when it says the vehicle hovers, two frames (1.8 m) later the track's motion
    disagrees with it by more than odometry_gate_m: an ``odometry`` failure, not a pose."""
    config = replace(CONFIG, odometry_window_s=0.3, odometry_gate_m=1.0, odometry_gate_fraction=0.0,
                     gate_translation_m=5.0, height_prior_m=50.0)
    motion = MotionModel(R_NED_DRB_SOUTH_BACK, MOUNT)
    for k in range(4):  # the autopilot's ATTITUDE (true) and LOCAL_POSITION_NED (true, or hovering)
        _feed_autopilot(motion, k, position_of=k if autopilot_moves else 0)
    tracker = Tracker(CAMERA, ray_source(config.keyframe), config, motion)
    tracker.start(0, frame(0)[0], pose(0))
    first = tracker.track(FRAME_US, frame(1)[0])
    assert first.ok  # a young window: not checked yet
    second = tracker.track(2 * FRAME_US, frame(2)[0])
    assert second.ok is ok and (("odometry" in second.failures) is not ok), second.failures


def test_rewind_restarts_the_motion_model_from_the_odometry_windows_reference():
    """Only where the autopilot's increments carry that pose: without them the track is left alone."""
    config = replace(CONFIG, odometry_window_s=0.15)
    tracker = Tracker(CAMERA, ray_source(config.keyframe), config, MotionModel(R_NED_DRB_SOUTH_BACK, MOUNT))
    tracker.start(0, frame(0)[0], pose(0))
    for k in (1, 2, 3):
        assert tracker.track(k * FRAME_US, frame(k)[0]).ok
    assert not tracker.rewind(4 * FRAME_US) and tracker.motion.last[0] == 3 * FRAME_US  # no autopilot samples
    for k in range(5):
        _feed_autopilot(tracker.motion, k)
    assert tracker.rewind(4 * FRAME_US)  # at 0.4 s the window's reference is the youngest pose >= 0.15 s old: frame 2
    t_us, c2w = tracker.motion.last
    assert t_us == 2 * FRAME_US and pose_difference(c2w, pose(2))[0] < 0.25
    assert tracker.predict(4 * FRAME_US).translation == SOURCE_POSITION


@pytest.mark.parametrize("second_fit_slides, ok", [(False, True), (True, False)])
def test_a_frame_failing_the_odometry_alone_is_realigned_from_the_carried_pose(monkeypatch, second_fit_slides, ok):
    """Frame 3's fit from the prediction is made to slide 1.5 m sideways (past the 1 m odometry
    gate, inside the 5 m prior gate): the frame is aligned again from the window's oldest pose
    carried by the autopilot's increments and, when that fit is right, accepted as ``realigned``
    at the true pose, the motion model rewound and a keyframe asked for there; when it slides
    too, the frame fails on the odometry and the tracker's state is left alone."""
    import latitude_edge.tracking.tracker as module

    calls = []
    real_align = module.align

    def sliding(*args, **kwargs):
        result = real_align(*args, **kwargs)
        calls.append(args[3].copy())  # the start pose
        if len(calls) >= 3 and (len(calls) == 3 or second_fit_slides):
            c2w = result.c2w.copy()
            c2w[:, 3] += 1.5 * c2w[:, 0]  # along the camera's x axis: sideways
            return replace(result, c2w=c2w)
        return result

    config = replace(CONFIG, odometry_window_s=0.2, odometry_gate_m=1.0, odometry_gate_fraction=0.0,
                     gate_translation_m=5.0, renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0)
    tracker = _tracker_with_autopilot(config)
    monkeypatch.setattr(module, "align", sliding)
    assert tracker.track(FRAME_US, frame(1)[0]).ok and tracker.track(2 * FRAME_US, frame(2)[0]).ok
    keyframe = tracker.keyframe
    out = tracker.track(3 * FRAME_US, frame(3)[0])
    assert len(calls) == 4  # the fit from the prediction, then the one from the carried pose
    assert out.ok is ok and out.realigned is ok
    if ok:
        assert pose_difference(out.c2w, pose(3))[0] < 0.25 and "realign" in out.timings_s
        assert out.keyframe_renewed and tracker.keyframe is not keyframe
        assert tracker.motion.last[0] == 3 * FRAME_US
        assert pose_difference(out.prediction.c2w, pose(1))[0] > 1.5  # carried from frame 1: the window's oldest
    else:
        assert out.failures == out.realign_failures == ("odometry",) and out.c2w is None
        assert tracker.motion.last[0] == 2 * FRAME_US and tracker.keyframe is keyframe


def test_a_right_fit_failing_a_slid_prediction_is_realigned_from_the_carried_reference(monkeypatch):
    """Frames 1 and 2 are accepted 0.5 and 1.2 m off sideways (a slide, each step inside the
    1 m prior gate). Frame 3's right fit is then 1.2 m from its prediction, carried from the slid
    frame 2: a prior failure alone. Aligned again from the window's reference (frame 0, true)
    carried by the autopilot's increments, it passes and is taken as ``realigned``."""
    import latitude_edge.tracking.tracker as module

    real_align = module.align
    slide_m = {1: 0.5, 2: 1.2}

    def sliding(*args, **kwargs):
        result = real_align(*args, **kwargs)
        offset = slide_m.get(frame_index[0], 0.0)
        if offset:
            c2w = result.c2w.copy()
            c2w[:, 3] += offset * c2w[:, 0]  # along the camera's x axis: sideways
            return replace(result, c2w=c2w)
        return result

    config = replace(CONFIG, odometry_window_s=0.3, odometry_gate_m=5.0, gate_translation_m=1.0, height_prior_m=50.0,
                     renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0)
    tracker = _tracker_with_autopilot(config)
    monkeypatch.setattr(module, "align", sliding)
    frame_index = [0]
    for k in (1, 2):
        frame_index[0] = k
        out = tracker.track(k * FRAME_US, frame(k)[0])
        assert out.ok and not out.realigned and abs(pose_difference(out.c2w, pose(k))[0] - slide_m[k]) < 0.25
    frame_index[0] = 3
    out = tracker.track(3 * FRAME_US, frame(3)[0])
    assert out.ok and out.realigned, (out.failures, out.realign_failures)
    assert pose_difference(out.c2w, pose(3))[0] < 0.25
    assert pose_difference(out.prediction.c2w, pose(3))[0] < 0.25  # the carried reference, not the slid prediction


@pytest.mark.parametrize("shift_m, dim, rejected", [(0.0, 1.0, False), (1.5, 1.0, True), (0.0, 0.1, True)])
def test_a_new_keyframe_that_misleads_the_first_frame_is_dropped(shift_m, dim, rejected):
    """A renewal rendered at frame 2 but placed ``shift_m`` sideways (a map that renders its part
    shifted): frame 3 aligned to it lands that far off, past the 1 m prior gate, and its
    realignment too; or rendered ``dim`` times as bright: the fit needs a gain past the gain
    range (an ``exposure`` failure). Aligned to the keyframe it replaced, frame 3 passes: the new
    keyframe is dropped and a renewal asked for at frame 3. A right renewal is simply used."""
    config = replace(CONFIG, gate_translation_m=1.0, odometry_window_s=0.3, height_prior_m=50.0, renew_inline=False,
                     renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0)
    tracker = _tracker_with_autopilot(config)
    first, source = tracker.keyframe, tracker.source
    for k in (1, 2):
        assert tracker.track(k * FRAME_US, frame(k)[0]).ok
    renewal = source(CAMERA, pose(2), tracker.pyramid(frame(2)[0]))
    placed = renewal.c2w.copy()
    placed[:, 3] += shift_m * placed[:, 0]  # its points move with it: frames aligned to it land shifted
    levels = tuple(replace(level, intensity=dim * level.intensity) for level in renewal.levels)
    tracker.set_keyframe(replace(renewal, c2w=placed, levels=levels))
    out = tracker.track(3 * FRAME_US, frame(3)[0])
    assert out.ok and out.keyframe_rejected is rejected, (out.failures, out.realign_failures)
    assert pose_difference(out.c2w, pose(3))[0] < 0.25
    if rejected:
        assert tracker.keyframe is first and out.keyframe_requested and tracker.request.t_us == 3 * FRAME_US
        assert "fall_back" in out.timings_s
    else:
        assert tracker.keyframe.c2w is placed and not out.keyframe_requested


@pytest.mark.parametrize("shift_m, used", [(0.4, True), (1.2, False)])
def test_a_second_view_averages_the_fit_with_the_previous_keyframes(shift_m, used):
    """A renewal rendered at frame 2 but placed ``shift_m`` sideways: frame 3's fit to it lands
    that far off; its second view, the alignment to the keyframe that one replaced, lands on the
    truth. Within ``second_view_gate_m`` the reported position is the two fits' mean and the
    rotation the first fit's; beyond it, the first fit alone."""
    config = replace(CONFIG, renew_inline=False, renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0,
                     height_prior_m=50.0, second_view_gate_m=0.75)
    tracker = _tracker_with_autopilot(config)
    for k in (1, 2):
        out = tracker.track(k * FRAME_US, frame(k)[0])
        assert out.ok and out.second_view is None and not out.second_view_used  # one keyframe so far
    tracker.set_keyframe(replace(ray_source(config.keyframe)(CAMERA, pose(2), tracker.pyramid(frame(2)[0])),
                                 c2w=_sideways(pose(2), shift_m)))
    out = tracker.track(3 * FRAME_US, frame(3)[0])
    assert out.ok and out.second_view is not None and out.second_view_used is used, out.failures
    assert abs(pose_difference(out.candidate_c2w, pose(3))[0] - shift_m) < 0.15
    assert pose_difference(out.second_view.c2w, pose(3))[0] < 0.15
    assert "second_view" in out.timings_s
    if used:
        assert np.allclose(out.c2w[:, 3], 0.5 * (out.candidate_c2w[:, 3] + out.second_view.c2w[:, 3]))
        assert np.array_equal(out.c2w[:, :3], out.candidate_c2w[:, :3])
        assert abs(pose_difference(out.c2w, pose(3))[0] - shift_m / 2) < 0.15
        assert np.array_equal(tracker.motion.last[1], out.candidate_c2w)  # reported; the track goes on from the first fit
    else:
        assert np.array_equal(out.c2w, out.candidate_c2w)


def test_no_second_view_when_off_or_after_a_dropped_keyframe():
    off = _tracker_with_autopilot(replace(CONFIG, renew_inline=False))
    assert off.track(FRAME_US, frame(1)[0]).ok
    off.set_keyframe(ray_source(CONFIG.keyframe)(CAMERA, pose(1), off.pyramid(frame(1)[0])))
    out = off.track(2 * FRAME_US, frame(2)[0])
    assert out.ok and out.second_view is None and "second_view" not in out.timings_s
    with pytest.raises(ValueError, match="second_view_gate_m"):
        replace(CONFIG, second_view_gate_m=-0.5)
    # A renewal that misleads frame 3 is dropped (see the test above): the keyframe it replaced is
    # current again, and no second view remains.
    config = replace(CONFIG, gate_translation_m=1.0, odometry_window_s=0.3, height_prior_m=50.0, renew_inline=False,
                     renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0, second_view_gate_m=0.75)
    tracker = _tracker_with_autopilot(config)
    for k in (1, 2):
        assert tracker.track(k * FRAME_US, frame(k)[0]).ok
    tracker.set_keyframe(replace(ray_source(config.keyframe)(CAMERA, pose(2), tracker.pyramid(frame(2)[0])),
                                 c2w=_sideways(pose(2), 1.5)))
    assert tracker.track(3 * FRAME_US, frame(3)[0]).keyframe_rejected
    out = tracker.track(4 * FRAME_US, frame(4)[0])
    assert out.ok and out.second_view is None


@pytest.mark.parametrize("seconds_left, skipped", [(-1.0, True), (60.0, False)])
def test_a_second_view_is_skipped_when_the_frames_deadline_is_too_near(seconds_left, skipped):
    """A deadline already past (or nearer than the first alignment's time) skips the second view:
    the frame reports its first fit, and says so; a far one changes nothing."""
    config = replace(CONFIG, renew_inline=False, renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0,
                     height_prior_m=50.0, second_view_gate_m=0.75)
    tracker = _tracker_with_autopilot(config)
    for k in (1, 2):
        assert tracker.track(k * FRAME_US, frame(k)[0]).ok
    tracker.set_keyframe(replace(ray_source(config.keyframe)(CAMERA, pose(2), tracker.pyramid(frame(2)[0])),
                                 c2w=_sideways(pose(2), 0.5)))
    out = tracker.track(3 * FRAME_US, frame(3)[0], deadline=time.perf_counter() + seconds_left)
    assert out.ok and out.second_view_skipped is skipped
    if skipped:
        assert out.second_view is None and "second_view" not in out.timings_s and np.array_equal(out.c2w, out.candidate_c2w)
    else:
        assert out.second_view is not None and out.second_view_used


def test_a_frame_failing_on_the_new_and_the_replaced_keyframe_keeps_the_new_one():
    tracker = _tracker(replace(CONFIG, renew_inline=False))
    assert tracker.track(FRAME_US, frame(1)[0]).ok
    renewal = ray_source(CONFIG.keyframe)(CAMERA, pose(1), tracker.pyramid(frame(1)[0]))
    tracker.set_keyframe(renewal)
    noise = np.random.default_rng(0).random(frame(2)[0].shape).astype(np.float32)
    out = tracker.track(2 * FRAME_US, noise)
    assert not out.ok and not out.keyframe_rejected and tracker.keyframe is renewal


def test_medoid_is_the_consensus_pose_not_an_outlier():
    poses = [pose(1).copy() for _ in range(5)]
    for k, p in enumerate(poses):
        p[:, 3] += 0.05 * k * p[:, 0]  # 0-20 cm apart along the camera's x axis
    poses[0][:, 3] += 1.4 * poses[0][:, 1]  # the oldest one 1.4 m off: the old reference
    assert medoid(poses) == 2  # the middle of the four that agree
    assert medoid(poses[:1]) == 0
    with pytest.raises(ValueError, match="at least one pose"):
        medoid([])


def _sideways(c2w: np.ndarray, metres: float) -> np.ndarray:
    """``c2w`` moved ``metres`` along its camera x axis."""
    moved = c2w.copy()
    moved[:, 3] += metres * moved[:, 0]
    return moved


def _free_fits(real_align, change):
    """``align`` with ``change(result, c2w)`` applied to the fits without a horizontal prior (the
    free ones; the bounded alignment's pass through)."""

    def patched(*args, **kwargs):
        result = real_align(*args, **kwargs)
        if (args[9] if len(args) > 9 else kwargs.get("horizontal")) is not None:
            return result
        return change(result, result.c2w)

    return patched


@pytest.mark.parametrize("sigma_m", [0.0, 0.2])
def test_a_fit_that_jumps_to_a_better_wrong_minimum_gets_a_bounded_alignment(monkeypatch, sigma_m):
    """Every free fit of frames 1-4 lands 1.5 m sideways of the truth (a wrong minimum of a
    blurry map), its realignment too; the prediction from the autopilot's increments is right.
    Off (sigma 0) the frames fail the prior check; on, each is aligned again with the
    prediction's horizontal position as a prior and accepted as ``bounded`` near the truth, with
    a keyframe asked for, for 0.15 s from the first (``max_bounded_s``; frames 0.1 s apart): the
    third fails."""
    import latitude_edge.tracking.tracker as module

    real_align = module.align
    jumping = _free_fits(real_align, lambda result, c2w: replace(result, c2w=_sideways(c2w, 1.5)))

    config = replace(CONFIG, bounded_sigma_m=sigma_m, max_bounded_s=0.15, gate_translation_m=0.75, renew_inline=False,
                     renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0)
    held = _tracker(config)  # no autopilot: the prediction is a held pose, never a bound
    tracker = _tracker_with_autopilot(config)
    monkeypatch.setattr(module, "align", jumping)
    assert not held.track(FRAME_US, frame(1)[0]).ok
    outs = [tracker.track(k * FRAME_US, frame(k)[0]) for k in (1, 2, 3)]
    if sigma_m == 0:
        assert all(not o.ok and "prior" in o.failures and not o.bounded for o in outs)
        return
    for k, out in zip((1, 2), outs[:2]):
        assert out.ok and out.bounded and not out.realigned, (out.failures, out.realign_failures)
        assert pose_difference(out.c2w, pose(k))[0] < 0.25
    assert outs[0].keyframe_requested  # the keyframe offered the wrong minimum
    assert not outs[2].ok and "prior" in outs[2].failures  # the streak is over
    tracker.request = None
    monkeypatch.setattr(module, "align", real_align)
    free = tracker.track(4 * FRAME_US, frame(4)[0])
    assert free.ok and not free.bounded  # a free fit ends the streak...
    monkeypatch.setattr(module, "align", jumping)
    _feed_autopilot(tracker.motion, 5)
    assert tracker.track(5 * FRAME_US, frame(5)[0]).bounded  # ... and bounded frames may come again


@pytest.mark.parametrize("jump", [True, False])
def test_a_jump_with_a_collapsed_gain_gets_a_bounded_alignment_a_low_gain_alone_does_not(monkeypatch, jump):
    """The free fit of frame 1 explains the frame by a gain of 0.1 (below the gate's 0.33), and
    (``jump``) lands 1.5 m sideways of the truth. A jump with a collapsed gain is a wrong minimum:
    the bounded alignment from the prediction takes it on and is accepted near the truth; the
    result says what the first fit failed. A low gain without a jump is not the bounded
    alignment's: the frame fails on exposure."""
    import latitude_edge.tracking.tracker as module

    collapsing = _free_fits(module.align, lambda result, c2w: replace(
        result, c2w=_sideways(c2w, 1.5 if jump else 0.0), exposure=(0.1, result.exposure[1])))

    config = replace(CONFIG, bounded_sigma_m=0.2, gate_translation_m=0.75, renew_inline=False,
                     renew_translation_m=50.0, renew_rms_growth=50.0, renew_visible_fraction=0.0)
    tracker = _tracker_with_autopilot(config)
    monkeypatch.setattr(module, "align", collapsing)
    out = tracker.track(FRAME_US, frame(1)[0])
    if not jump:
        assert not out.ok and out.failures == ("exposure",) and not out.bounded
        return
    assert set(out.first_failures) == {"exposure", "prior"}
    assert out.ok and out.bounded and pose_difference(out.c2w, pose(1))[0] < 0.25, (out.failures, out.realign_failures)


def test_bounded_alignment_settings_are_checked():
    with pytest.raises(ValueError, match="tracker.bounded_sigma_m"):
        TrackerConfig(bounded_sigma_m=-0.1)
    with pytest.raises(ValueError, match="tracker.max_bounded_s"):
        TrackerConfig(max_bounded_s=-1)
    with pytest.raises(ValueError, match="tracker.renew_lead_max_s"):
        TrackerConfig(renew_lead_max_s=float("nan"))
