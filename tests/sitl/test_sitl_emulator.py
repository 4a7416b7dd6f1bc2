"""The autopilot emulator on a real UDP endpoint, driven by a hand-made VPE stream (no assets).

A good stream must pass with zero violations and be fused; a deliberately bad one (stale and
backward timestamps, zero covariance, too fast, reset_counter misuse, a gap, a second origin,
poses before the origin) must be reported with the rule numbers and reasons of the autopilot
notes' checklist, and handled as ArduPilot does.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from latitude_edge.links.clock import Clock
from latitude_edge.sim.autopilot_emulator import AutopilotEmulator, EmulatorParams
from latitude_edge.sim.mission import mission
from latitude_edge.sim.sim_clock import SimClock
from latitude_edge.sim.vehicle import fly
from latitude_edge.sim.vpe_rules import VpeRuleParams, ardupilot_noise
from sitl_helpers import GOOD_COVARIANCE, ORIGIN_E7_MM, VpeSender, urt, vehicle_truth

PERIOD_S = 0.05
LATENCY_US = 30_000


def _rig(rules: VpeRuleParams):
    clock = SimClock(Clock("unix"))
    clock.start(clock.now_us() - 5_000_000)  # 5 s into the ci flight: the vehicle moves
    trajectory = fly(mission("ci"))
    truth = vehicle_truth(trajectory, clock)
    emulator = AutopilotEmulator(trajectory, clock, EmulatorParams(rules=rules), truth, seed=3)
    emulator.start()
    return emulator, VpeSender(emulator.port), clock, truth


@pytest.fixture()
def strict():
    """The emulator with the checklist's timing rules (200 ms gaps, latency 10..200 ms) and a sender."""
    emulator, sender, clock, truth = _rig(VpeRuleParams(expected_origin=ORIGIN_E7_MM, latency_min_ms=10.0, jitter_budget_ms=190.0))
    yield emulator, sender, clock, truth
    emulator.stop()
    sender.close()


@pytest.fixture()
def relaxed():
    """As ``strict`` but tolerating 1 s stalls of this test's own sender on a loaded machine."""
    rules = VpeRuleParams(expected_origin=ORIGIN_E7_MM, latency_min_ms=10.0, jitter_budget_ms=1000.0, max_pose_gap_ms=1000.0)
    emulator, sender, clock, truth = _rig(rules)
    yield emulator, sender, clock, truth
    emulator.stop()
    sender.close()


def _stream(sender: VpeSender, clock: SimClock, truth, seconds: float, reset_counter: int = 0) -> int:
    """Good poses captured every PERIOD_S (sent LATENCY_US later) for ``seconds``, a heartbeat
    once a second; returns the last capture time."""
    first = clock.now_us() - LATENCY_US
    n, usec = 0, first
    while usec - first < seconds * 1e6:
        usec = first + round(n * PERIOD_S * 1e6)
        time.sleep(max(0.0, (usec + LATENCY_US - clock.now_us()) * 1e-6))
        if n % round(1 / PERIOD_S) == 0:
            sender.heartbeat()
        sender.true_pose(truth, usec, urt(GOOD_COVARIANCE), reset_counter)
        n += 1
    return usec


def test_ardupilot_noise_model() -> None:
    cov = urt(np.diag([0.09, 0.09, 0.09, 1e-4, 1e-4, 1e-4]))
    pos, yaw = ardupilot_noise(cov, 0.2, 0.2)
    assert pos == pytest.approx(np.cbrt(3 * 0.09**2))  # sigma 0.3 m on each axis -> 0.29 m, above the floor
    assert yaw == pytest.approx(0.2)  # below VISO_YAW_M_NSE: the floor, itself above 5 deg
    assert ardupilot_noise(urt(np.zeros((6, 6))), 0.2, 0.2)[0] == pytest.approx(0.2)  # zeros claim certainty: floored
    unknown = [float("nan")] + [0.0] * 20
    assert ardupilot_noise(unknown, 0.3, 0.05) == pytest.approx((0.3, np.radians(5)))  # yaw sigma at least 5 deg
    partial = urt(np.diag([0.09, np.nan, 0.09, 1e-4, 1e-4, 1e-4]))
    assert np.isnan(ardupilot_noise(partial, 0.2, 0.2)[0])


def test_good_stream_is_fused_without_violations(relaxed) -> None:
    emulator, sender, clock, truth = relaxed
    sender.heartbeat()
    assert any(m.get_type() == "HEARTBEAT" for m in sender.drain(1.5)), "the emulator never sent a HEARTBEAT"
    sender.origin()
    _stream(sender, clock, truth, 3.0)
    status = emulator.status()
    received = sender.drain(0.1)
    emulator.stop()
    report = emulator.report()
    assert report.violations == [], report.checker_reports[-1].summary()
    assert status["healthy"] and status["origin_set"] and status["filter_initialised"]
    kinds = {m.get_type() for m in received}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GPS_GLOBAL_ORIGIN", "TIMESYNC"} <= kinds
    hb = next(m for m in received if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (2, 3, 1, 1)  # QUADROTOR, ARDUPILOTMEGA
    assert report.origins == [(0, (473769000, 85417000, 408000))]
    assert report.outcomes.get("reset") == 1 and report.outcomes.get("fused", 0) >= 40
    assert set(report.outcomes) == {"reset", "fused"}
    assert [h.healthy for h in report.health] == [True]
    late = [e.position_error_m for e in report.estimates if e.t_us > clock.start_us + 1_500_000]
    assert late and max(late) < 0.5, max(late)
    assert max(e.yaw_error_deg for e in report.estimates[-10:]) < 3.0


def test_bad_stream_is_reported_with_rule_numbers(strict) -> None:
    emulator, sender, clock, truth = strict
    cov = urt(GOOD_COVARIANCE)
    sender.heartbeat()
    sender.drain(1.5)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, cov)  # before the origin: not fused
    time.sleep(PERIOD_S)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, cov)
    time.sleep(PERIOD_S)
    sender.origin()
    last = _stream(sender, clock, truth, 1.0)

    sender.true_pose(truth, last - 1_000_000, cov)  # stale, and backwards
    time.sleep(PERIOD_S)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, urt(np.zeros((6, 6))))  # pymavlink's all-zero default
    time.sleep(PERIOD_S)
    usec = clock.now_us() - LATENCY_US
    sender.true_pose(truth, usec, cov)
    sender.true_pose(truth, usec + 5_000, cov)  # 5 ms later: too fast
    time.sleep(PERIOD_S)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, cov, offset_m=60.0)  # a jump without reset_counter
    time.sleep(PERIOD_S)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, cov)  # (and back)
    time.sleep(PERIOD_S)
    sender.true_pose(truth, clock.now_us() - LATENCY_US, cov, reset_counter=1)  # a reset without a jump
    time.sleep(0.6)  # a gap: VisOdom unhealthy
    sender.origin((473769000, 85417000, 500000))  # a second, different origin
    _stream(sender, clock, truth, 0.5, reset_counter=1)
    replies = [m for m in sender.drain(0.1) if m.get_type() == "GPS_GLOBAL_ORIGIN"]
    emulator.stop()
    report = emulator.report()

    by_rule: dict[int, list[str]] = {}
    for _, v in report.violations:
        by_rule.setdefault(v.rule, []).append(v.message)
    assert {5, 7, 9, 10, 14, 16, 21} <= set(by_rule), report.checker_reports[-1].summary()
    assert any("does not increase" in m for m in by_rule[5])
    assert any("JitterCorrection" in m for m in by_rule[7])
    assert any("all zero" in m for m in by_rule[14])
    assert any("EKF3 drops them" in m for m in by_rule[10])
    assert any("without a reset_counter change" in m for m in by_rule[16])
    assert any("changed without a jump" in m for m in by_rule[16])
    assert any("second, different origin" in m for m in by_rule[21])
    assert any("between poses" in m for m in by_rule[9])

    assert report.outcomes["no_origin"] == 2
    assert report.outcomes["too_soon"] >= 1
    assert report.outcomes["gated"] >= 1  # the 60 m jump fails the innovation gate
    assert report.outcomes["reset"] == 2  # the first fix, then the reset_counter change snaps
    assert len(report.origins) == 1 and len(replies) == 1  # the second origin is ignored, not answered
    unhealthy = [h for h in report.health if not h.healthy]
    assert unhealthy and "VisOdom: not healthy" in unhealthy[0].reason
    assert report.health[-1].healthy  # back once the stream resumed
