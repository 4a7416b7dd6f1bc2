"""The consumer-side rule checker: a clean stream passes, and each rule catches its violation."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
import torch
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from latitude_edge.geometry import euler321_to_matrix
from latitude_edge.links.mavlink_out import covariance_to_urt
from latitude_edge.sim.vpe_rules import JitterCorrection, Truth, VpeRuleChecker, VpeRuleParams, ardupilot_noise

T0 = 1_800_000_000_000_000  # UNIX microseconds
COV = covariance_to_urt(np.diag([0.04, 0.04, 0.09, 1e-4, 1e-4, 4e-4]))
ORIGIN = (473769000, 85417000, 408000)


def _truth(usec: int) -> Truth:
    t = (usec - T0) * 1e-6
    yaw = 0.2 * t
    return Truth(np.array([5.0 * t, 1.0, -50.0]), euler321_to_matrix(torch.tensor([0.0, 0.0, yaw], dtype=torch.float64)).numpy())


class Stream:
    """Builds what a well-behaved sender writes: VPE at 30 Hz, HEARTBEAT at 1 Hz, one origin."""

    def __init__(self, sysid: int = 1, compid: int = 197) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.events: list[tuple[int, bytes]] = []

    def add(self, arrival: int, msg) -> None:
        self.events.append((arrival, msg.pack(self.mav)))
        self.mav.seq = (self.mav.seq + 1) % 256

    def vpe(self, usec: int, latency_us: int = 5000, pos=None, rpy=None, cov=COV, reset: int = 0) -> None:
        truth = _truth(usec)
        pos = truth.position_ned_m if pos is None else pos
        rpy = (0.0, 0.0, 0.2 * (usec - T0) * 1e-6) if rpy is None else rpy
        self.add(usec + latency_us, self.mav.vision_position_estimate_encode(usec, *pos, *rpy, list(cov), reset))

    def heartbeat(self, arrival: int, type_: int = 18, autopilot: int = 8) -> None:
        self.add(arrival, self.mav.heartbeat_encode(type_, autopilot, 0, 0, 4))

    def origin(self, arrival: int, origin=ORIGIN, target: int = 1) -> None:
        self.add(arrival, self.mav.set_gps_global_origin_encode(target, *origin, arrival))


def _clean(seconds: float = 2.0, skip=()) -> Stream:
    s = Stream()
    s.origin(T0)
    for k in range(int(seconds) + 1):
        s.heartbeat(T0 + k * 1_000_000 + 1)
    for i in range(int(seconds * 30)):
        if i not in skip:
            s.vpe(T0 + i * 33_333 + 10)
    s.events.sort(key=lambda e: e[0])
    return s


def _check(stream: Stream, params: VpeRuleParams | None = None, truth=_truth, prepare=None):
    checker = VpeRuleChecker(params or VpeRuleParams(expected_origin=ORIGIN), truth)
    if prepare is not None:
        prepare(checker)
    for arrival, data in stream.events:
        checker.feed(data, arrival)
    end = max((a for a, _ in stream.events), default=T0) + 1000
    return checker.finish(end)


def _rules(report) -> set[int]:
    return {v.rule for v in report.violations}


def test_a_clean_stream_passes_and_reports_ardupilot_and_px4_values() -> None:
    report = _check(_clean())
    assert report.ok, report.summary()
    assert report.counts["VISION_POSITION_ESTIMATE"] == 60 and report.counts["HEARTBEAT"] == 3
    assert report.max_pose_gap_ms == pytest.approx(33.333, abs=0.01)
    assert report.latency_ms == pytest.approx((5.0, 5.0))
    # posErr = cbrt(0.04^2 + 0.04^2 + 0.09^2), above VISO_POS_M_NSE = 0.2; angErr floored at VISO_YAW_M_NSE.
    assert report.ardupilot_pos_err_m[0] == pytest.approx(math.cbrt(0.04**2 * 2 + 0.09**2), rel=1e-5)
    assert report.ardupilot_ang_err_rad[0] == pytest.approx(0.2)
    assert report.px4_min_position_variance == pytest.approx(0.04, rel=1e-5)
    # The report and the emulator's fusion use one formula (float32 on the wire, hence approx).
    assert (report.ardupilot_pos_err_m[0], report.ardupilot_ang_err_rad[0]) == pytest.approx(ardupilot_noise(COV, 0.2, 0.2), rel=1e-5)


def test_framing_and_decoding() -> None:
    s = _clean()
    mav1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=197)
    s.events.append((T0 + 500_000, mav1.vision_position_estimate_encode(T0 + 499_000, 0, 0, 0, 0, 0, 0).pack(mav1)))
    assert 1 in _rules(_check(s))
    s = _clean()
    arrival, frame = s.events[5]
    s.events[5] = (arrival, frame[:-1] + bytes([frame[-1] ^ 0xFF]))  # bad CRC
    assert 2 in _rules(_check(s))
    s = _clean()
    s.events.insert(3, (s.events[3][0], b"\x00\x11junk"))
    assert 1 in _rules(_check(s))


@pytest.mark.parametrize("sysid, compid", [(255, 197), (2, 197), (1, 1), (1, 0), (1, 191)])
def test_ids(sysid: int, compid: int) -> None:
    s = _clean()
    bad = Stream(sysid, compid)
    bad.heartbeat(T0 + 700_000)
    s.events += bad.events
    assert _rules(_check(s)) == {3}


def test_heartbeat_rules() -> None:
    s = _clean()
    s.heartbeat(T0 + 1_500_000, autopilot=mavlink2.MAV_AUTOPILOT_GENERIC)
    assert _rules(_check(s)) == {4}
    s = Stream()
    s.origin(T0)
    s.heartbeat(T0)
    s.heartbeat(T0 + 3_500_000)
    assert _rules(_check(s, VpeRuleParams(require_origin=True))) == {4}  # 3.5 s gap
    s = _clean(4.0)
    report = _check(s, prepare=lambda c: c.mark_pipeline_dead(T0 - 8_000_000))
    assert _rules(report) == {4} and "zombie" in report.summary()
    assert 4 in _rules(_check(Stream()))  # none at all


def test_timestamps() -> None:
    s = _clean()
    s.vpe(T0 + 33_333 * 59 + 10)  # the last stamp again
    assert 5 in _rules(_check(s))
    s = _clean()
    s.vpe(50_000_000)  # boot time after UNIX time
    assert {5, 6} <= _rules(_check(s))
    s = Stream()
    s.origin(T0)
    s.heartbeat(T0)
    for i in range(5):
        s.vpe(T0 + i * 33_333)
    s.vpe(T0 + 5 * 33_333, latency_us=650_000)  # 645 ms later than the fastest: JitterCorrection clamps
    report = _check(s, VpeRuleParams(expected_origin=ORIGIN, same_clock=False))
    assert _rules(report) == {7, 9}  # clamped, and 650 ms without a pose
    s = _clean()
    s.vpe(T0 + 1_990_000, latency_us=150_000)  # within the clamp but outside the 100 ms jitter budget
    assert _rules(_check(s)) == {7}


def test_rate() -> None:
    s = _clean(skip=range(10, 20))  # a 366 ms hole
    report = _check(s)
    assert _rules(report) == {9} and report.gaps_over_300ms == 1 and report.gaps_over_400ms == 0
    silenced = _check(s, prepare=lambda c: c.mark_silence(T0 + 10 * 33_333, T0 + 19 * 33_333 + 20))
    assert silenced.ok, silenced.summary()
    s = _clean()
    s.vpe(T0 + 33_333 * 59 + 10 + 15_000)  # 15 ms after the last: > 50 Hz
    assert _rules(_check(s)) == {10}


def test_content() -> None:
    s = _clean()
    s.vpe(T0 + 2_000_000, pos=(np.nan, 0.0, 0.0))
    assert 12 in _rules(_check(s))
    s = _clean()
    s.vpe(T0 + 2_000_000, rpy=(0.0, 2.0, 0.0))
    assert 12 in _rules(_check(s))
    s = _clean()
    p = _truth(T0 + 2_000_000).position_ned_m
    s.vpe(T0 + 2_000_000, pos=p + np.array([0.0, 0.0, 0.8]))  # 0.8 m off truth (> 0.5), within the motion bound
    assert _rules(_check(s)) == {12}
    boxed = VpeRuleParams(expected_origin=ORIGIN, bounds_ned_min_m=(-100.0, -100.0, -40.0), bounds_ned_max_m=(100.0, 100.0, 0.0))
    assert _rules(_check(_clean(), boxed)) == {12}  # flying at -50 m: above the box


@pytest.mark.parametrize(
    "cov, ok",
    [
        ((math.nan,) + (0.0,) * 20, True),       # unknown: allowed
        ((0.0,) * 21, False),                    # pymavlink's default: perfect certainty
        (tuple(0.01 if i in (0, 11, 15, 18, 20) else (math.nan if i == 6 else 0.0) for i in range(21)), False),
        (tuple(0.01 if i in (0, 6, 11, 15, 18) else 0.0 for i in range(21)), False),  # yaw variance 0
    ],
)
def test_covariance(cov, ok: bool) -> None:
    s = _clean()
    s.vpe(T0 + 2_000_000, cov=cov)
    report = _check(s)
    assert report.ok == ok and (ok or _rules(report) == {14}), report.summary()


def test_reset_counter_both_ways() -> None:
    s = _clean(skip=range(30, 60))
    jump = np.array([30.0, 0.0, 0.0])
    silence = (T0 + 30 * 33_333, T0 + 45 * 33_333)
    for i in range(46, 60):
        u = T0 + i * 33_333 + 10
        s.vpe(u, pos=_truth(u).position_ned_m + jump, reset=1)
    shifted = lambda u: Truth(_truth(u).position_ned_m + (jump if u > silence[1] else 0), _truth(u).r_ned_body)  # noqa: E731
    report = _check(s, truth=shifted, prepare=lambda c: c.mark_silence(*silence))
    assert report.ok and report.reset_counter_changes == 1, report.summary()
    no_reset = _clean(skip=range(30, 60))
    for i in range(46, 60):
        u = T0 + i * 33_333 + 10
        no_reset.vpe(u, pos=_truth(u).position_ned_m + jump, reset=0)
    assert _rules(_check(no_reset, truth=shifted, prepare=lambda c: c.mark_silence(*silence))) == {16}
    spurious = _clean(skip=range(40, 60))
    for i in range(40, 60):
        spurious.vpe(T0 + i * 33_333 + 10, reset=1)
    assert _rules(_check(spurious)) == {16}
    double = _clean(skip=range(30, 60))
    for i in range(46, 60):
        u = T0 + i * 33_333 + 10
        double.vpe(u, pos=_truth(u).position_ned_m + jump, reset=2)
    assert _rules(_check(double, truth=shifted, prepare=lambda c: c.mark_silence(*silence))) == {16}


def test_silence_and_stale_poses() -> None:
    report = _check(_clean(), prepare=lambda c: c.mark_silence(T0 + 1_000_000, T0 + 1_100_000))
    assert _rules(report) == {18}
    s = _clean(skip=range(59, 60))
    u = T0 + 58 * 33_333 + 10
    p = _truth(u).position_ned_m
    s.vpe(T0 + 59 * 33_333 + 10, pos=p, rpy=(0.0, 0.0, 0.2 * (u - T0) * 1e-6))
    assert 18 in _rules(_check(s, truth=None))


def test_origin_rules() -> None:
    s = _clean()
    s.events = [e for e in s.events if e[1][7] != 48]  # drop the origin (msgid 48 at byte 7)
    assert _rules(_check(s)) == {21}
    s = _clean()
    s.origin(T0 + 1_000, origin=(473769001, 85417000, 408000))
    assert _rules(_check(s, VpeRuleParams())) == {21}  # a second, different origin
    s = _clean()
    s.events = [e for e in s.events if e[1][7] != 48]
    s.origin(T0, target=2)
    assert _rules(_check(s)) == {21}
    s = _clean()
    s.events = [e for e in s.events if e[1][7] != 48]
    s.origin(T0, origin=(473769000, 85417000, 408))  # metres where mm are expected
    assert _rules(_check(s)) == {21}


def test_timesync_reply_rules() -> None:
    class Reply(mavlink2.MAVLink_timesync_message):
        def __init__(self, tc1: int, ts1: int, target: tuple[int, int]) -> None:
            super().__init__(tc1, ts1)
            self.target = target

        def pack(self, mav, force_mavlink1=False):
            return self._pack(mav, self.crc_extra, struct.pack("<qqBB", self.tc1, self.ts1, *self.target))

    def run(tc1: int, ts1: int, target: tuple[int, int]):
        s = _clean()
        s.add(T0 + 500_000, Reply(tc1, ts1, target))
        return _check(s, prepare=lambda c: c.note_timesync_request(123, 1, 1))

    assert run((T0 + 500_000) * 1000, 123, (1, 1)).ok
    assert _rules(run((T0 + 500_000) * 1000, 124, (1, 1))) == {8}          # not our ts1
    assert _rules(run((T0 + 500_000) * 1000, 123, (255, 190))) == {8}      # wrong target
    assert _rules(run((T0 + 2_500_000) * 1000, 123, (1, 1))) == {8}        # 2 s off the clock of usec
    assert 6 in _rules(run(5_000_000 * 1000, 123, (1, 1)))                # boot-time tc1 vs UNIX usec


def test_jitter_correction_follows_the_minimum_latency() -> None:
    jc = JitterCorrection(500.0, convergence_loops=3)
    assert jc.correct(1_000, 11_000) == (11_000, False)       # first sample: offset 10 ms
    assert jc.correct(2_000, 17_000) == (12_000, False)       # slower sample: keeps the minimum
    assert jc.correct(3_000, 8_000) == (8_000, False)         # "from the future": offset lowered at once
    assert jc.correct(4_000, 700_000)[1]                      # 696 ms late: clamped to 500 ms
