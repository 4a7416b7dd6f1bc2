"""Quality gate and the ACQUIRING -> TRACKING -> LOST state machine (pure logic)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.config import GateSection
from latitude_edge.daemon.localiser import FixKind, LocalisationResult
from latitude_edge.daemon.quality import PoseStamp, check, motion_bound
from latitude_edge.daemon.state import State, Tracker
from latitude_edge.geometry import so3_exp

GATE = GateSection(max_residual=0.01, max_prior_position_m=10.0, max_prior_angle_deg=10.0, max_speed_m_s=10.0,
                   max_angular_rate_deg_s=90.0, motion_slack_m=1.0, motion_slack_deg=2.0, lost_after=3, frame_timeout_s=0.5)
DT = 100_000  # 10 Hz frames


def _c2w(x: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    r = so3_exp(torch.tensor([0.0, 0.0, np.radians(yaw_deg)], dtype=torch.float64)).numpy()
    return np.concatenate([r, np.array([[x], [0.0], [-50.0]])], 1)


def _result(x: float = 0.0, yaw_deg: float = 0.0, residual: float = 0.001, prior: np.ndarray | None = None,
            kind: FixKind = FixKind.TRACK) -> LocalisationResult:
    return LocalisationResult(_c2w(x, yaw_deg), None, residual, kind, prior)


def test_gate_reasons() -> None:
    assert check(_result(), 0, GATE, None).ok
    bad = _c2w()
    bad[0, 0] = np.nan
    assert check(LocalisationResult(bad, None, 0.0, FixKind.GLOBAL), 0, GATE, None).reason == "nonfinite"
    skew = _c2w()
    skew[:, :3] *= 1.1
    assert check(LocalisationResult(skew, None, 0.0, FixKind.GLOBAL), 0, GATE, None).reason == "nonfinite"
    assert check(_result(residual=0.02), 0, GATE, None).reason == "residual"
    assert check(_result(residual=float("nan")), 0, GATE, None).reason == "residual"
    assert check(_result(x=11.0, prior=_c2w()), 0, GATE, None).reason == "prior"
    assert check(_result(yaw_deg=11.0, prior=_c2w()), 0, GATE, None).reason == "prior"
    assert check(_result(x=9.0, yaw_deg=9.0, prior=_c2w()), 0, GATE, None).ok
    prev = PoseStamp(0, _c2w())
    assert motion_bound(GATE, 0.1) == pytest.approx((2.0, 11.0))
    assert check(_result(x=1.9), DT, GATE, prev).ok
    verdict = check(_result(x=2.1), DT, GATE, prev)
    assert verdict.reason == "motion" and "bound 2.0 m" in verdict.detail
    assert check(_result(yaw_deg=12.0), DT, GATE, prev).reason == "motion"
    boxed = GateSection(bounds_min_drb_m=(-100.0, -10.0, -100.0), bounds_max_drb_m=(0.0, 10.0, 100.0))
    assert check(_result(x=-5.0), 0, boxed, None).ok
    assert check(_result(x=5.0), 0, boxed, None).reason == "bounds"


def test_acquire_track_lose_and_reacquire_without_a_jump() -> None:
    t = Tracker(GATE)
    assert t.state is State.ACQUIRING
    assert not t.on_result(0, None, 0).ok and t.state is State.ACQUIRING  # failures while acquiring never lose
    assert t.on_result(DT, _result(0.0), DT).ok and t.state is State.TRACKING
    t.mark_sent(DT, _result(0.0))
    for k in range(2, 4):
        assert t.on_result(k * DT, _result(0.5 * (k - 1)), k * DT).ok
        t.mark_sent(k * DT, _result(0.5 * (k - 1)))
    assert t.on_result(4 * DT, _result(50.0), 4 * DT).reason == "motion"  # an outlier while tracking
    assert t.state is State.TRACKING and t.failures == 1
    assert t.on_result(5 * DT, None, 5 * DT).reason == "no_result"
    assert t.on_result(6 * DT, _result(residual=1.0), 6 * DT).reason == "residual"
    assert t.state is State.LOST  # lost_after = 3 consecutive failures
    t.begin_frame()
    assert t.state is State.ACQUIRING
    # Re-acquired 0.5 s after the last sent pose, 4 m away: within 1 + 10 * 0.5 m, no reset.
    assert t.on_result(8 * DT, _result(5.0), 8 * DT).ok
    assert t.state is State.TRACKING and t.reset_counter == 0


def test_reacquired_jump_increments_reset_counter_once_and_wraps() -> None:
    t = Tracker(GATE)
    t.reset_counter = 255
    t.on_result(0, _result(0.0), 0)
    t.mark_sent(0, _result(0.0))
    for k in range(1, 4):
        t.on_result(k * DT, None, k * DT)
    assert t.state is State.LOST and t.reset_counter == 255  # losing track alone changes nothing
    t.begin_frame()
    assert t.on_result(5 * DT, _result(30.0), 5 * DT).ok  # 30 m > 1 + 10 * 0.5 m: the map frame jumped
    assert t.reset_counter == 0  # 255 -> 0 counts as one change
    t.mark_sent(5 * DT, _result(30.0))
    assert t.on_result(6 * DT, _result(30.5), 6 * DT).ok and t.reset_counter == 0  # tracking on: no further change


def test_first_fix_never_counts_as_a_reset() -> None:
    t = Tracker(GATE)
    assert t.on_result(0, _result(1000.0), 0).ok and t.reset_counter == 0


def test_frame_timeout_loses_track() -> None:
    t = Tracker(GATE)
    t.on_result(0, _result(), 0)
    assert not t.on_idle(400_000) and t.state is State.TRACKING
    assert t.on_idle(600_000) and t.state is State.LOST
    assert not t.on_idle(2_000_000)  # already lost: reported once


def test_frame_timeout_counts_from_the_result_not_from_the_capture() -> None:
    t = Tracker(GATE)
    # A global fix of the frame captured at 0 comes back 20 s later: the next frames are due now.
    assert t.on_result(0, _result(), 20_000_000).ok and t.state is State.TRACKING
    assert not t.on_idle(20_050_000) and t.state is State.TRACKING  # was LOST at once (20 s > 0.5 s)
    # A slow tracked frame (3 s inside the localiser) that fails is one failure, not a timeout.
    assert t.on_result(20_100_000, None, 23_100_000).reason == "no_result"
    assert not t.on_idle(23_150_000) and t.state is State.TRACKING and t.failures == 1
    # Then no frame at all for longer than frame_timeout_s: LOST.
    assert not t.on_idle(23_600_000)
    assert t.on_idle(23_600_001) and t.state is State.LOST


def _tracking_at_origin() -> Tracker:
    """TRACKING with poses at x = 0 sent at 0 and DT."""
    t = Tracker(GATE)
    for k in range(2):
        assert t.on_result(k * DT, _result(0.0), k * DT).ok
        t.mark_sent(k * DT, _result(0.0))
    assert t.state is State.TRACKING
    return t


def test_a_global_fix_while_tracking_is_a_reacquisition_that_jumps() -> None:
    t = _tracking_at_origin()
    assert t.on_result(2 * DT, _result(30.0), 2 * DT).reason == "motion"  # a track may not jump
    assert t.failures == 1 and t.reset_counter == 0
    # The localiser dropped its track and re-fixed 30 m away (> 1 + 10 * 0.1 m): accepted at once, one reset.
    assert t.on_result(3 * DT, _result(30.0, prior=_c2w(31.0), kind=FixKind.GLOBAL), 3 * DT).ok
    assert t.state is State.TRACKING and t.failures == 0 and t.reset_counter == 1
    t.mark_sent(3 * DT, _result(30.0))
    assert t.on_result(4 * DT, _result(30.5), 4 * DT).ok and t.reset_counter == 1  # tracking on from the new fix
    assert t.on_result(5 * DT, _result(0.0), 5 * DT).reason == "motion"  # the old place is now the outlier


def test_a_global_fix_while_tracking_without_a_jump_keeps_the_counter() -> None:
    t = _tracking_at_origin()
    assert t.on_result(2 * DT, _result(1.5, yaw_deg=3.0, kind=FixKind.GLOBAL), 2 * DT).ok  # within 1 + 10 * 0.1 m
    assert t.state is State.TRACKING and t.reset_counter == 0


def test_a_global_fix_while_tracking_still_passes_the_other_gates() -> None:
    t = _tracking_at_origin()
    assert t.on_result(2 * DT, _result(30.0, residual=1.0, kind=FixKind.GLOBAL), 2 * DT).reason == "residual"
    assert t.on_result(3 * DT, _result(30.0, prior=_c2w(45.0), kind=FixKind.GLOBAL), 3 * DT).reason == "prior"
    assert t.failures == 2 and t.reset_counter == 0
    assert t.on_result(4 * DT, _result(30.0, prior=_c2w(45.0), kind=FixKind.GLOBAL), 4 * DT).reason == "prior"
    assert t.state is State.LOST and t.reset_counter == 0  # lost_after = 3 failures, whatever their kind
