"""Failure scenarios in SITL: the camera stops, the autopilot reboots, a burst of garbage frames.

Each flight runs the world and the real daemon in-process with the truth double (see
``sitl_flights``), over real Zenoh and real UDP MAVLink on loopback, and checks what the autopilot
emulator saw with the consumer-side rules.
"""

from __future__ import annotations

import pytest

from sitl_flights import flight, sitl_config
from latitude_edge.sim.world import Faults

pytestmark = pytest.mark.slow


def _t(record, daemon_us: int) -> float:
    return (daemon_us - record.start_us) * 1e-6


def _health_at(record, t_s: float):
    """The emulator's last health change at or before flight time ``t_s`` (None before any)."""
    return next((h for h in reversed(record.emulator.health) if _t(record, h.t_us) <= t_s), None)


def _violations(record) -> list[str]:
    return [f"boot {b} rule {v.rule}: {v.message} (t={_t(record, v.arrival_us):.2f} s)" for b, v in record.emulator.violations]


def test_camera_stops_for_two_seconds(city) -> None:
    f = flight(city, 10.0, Faults(camera_off=((5.0, 7.0),)))
    r, emu = f.record, f.record.emulator
    assert _violations(r) == []
    captured = [_t(r, v.usec) for v in emu.vpe]
    assert not [t for t in captured if 5.0 <= t < 7.0], "poses were sent for capture times without frames"
    assert any(t < 5.0 for t in captured) and sum(t >= 7.0 for t in captured) >= 15, "no poses before or after the gap"
    during = _health_at(r, 6.5)
    assert during is not None and not during.healthy and "VisOdom: not healthy" in during.reason
    assert any(h.healthy and _t(r, h.t_us) >= 7.0 for h in emu.health), [(h.healthy, _t(r, h.t_us)) for h in emu.health]
    assert emu.health[-1].healthy
    counters = f.status["counters"]
    assert counters["lost_events"] >= 1  # no frame for [gate] frame_timeout_s: LOST, then re-acquired
    assert f.status["state"] == "TRACKING" and f.status["reset_counter"] == 0  # 10 m in 2 s is within the motion bound
    assert f.localiser.resets >= 1
    assert emu.checker_reports[0].timesync_replies >= 1  # the daemon answered the emulator's TIMESYNC requests
    late = [e.position_error_m for e in emu.estimates if _t(r, e.t_us) > 8.0]
    assert late and max(late) < 1.0  # the EKF drifted during the gap and converged again


def test_autopilot_restart(city) -> None:
    # Down for 4 s: longer than the daemon's [mavlink] link_timeout_s (3 s), as a real reboot is.
    f = flight(city, 12.0, Faults(autopilot_restarts=((3.0, 4.0),)))
    r, emu = f.record, f.record.emulator
    assert _violations(r) == []
    assert emu.boots == 2
    assert [b for b, _ in emu.origins] == [0, 1], "the daemon did not send the origin again after the reboot"
    by_boot = {b: [v for v in emu.vpe if v.boot == b] for b in (0, 1)}
    assert len(by_boot[0]) >= 10 and len(by_boot[1]) >= 20
    assert [v.outcome for v in by_boot[1]][0] in ("no_origin", "reset")  # a fresh filter
    assert sum(v.outcome == "reset" for v in by_boot[1]) == 1 and any(v.outcome == "fused" for v in by_boot[1])
    assert any(h.boot == 1 and h.healthy for h in emu.health) and emu.health[-1].healthy
    late = [e.position_error_m for e in emu.estimates if e.boot == 1 and _t(r, e.t_us) > 10.0]
    assert late and max(late) < 1.0
    assert f.status["mavlink"]["link_losses"] >= 1 and f.status["mavlink"]["origin"] == "acked"


def test_quick_autopilot_reboot_gets_the_origin_again(city) -> None:
    # Down for 1 s, less than [mavlink] link_timeout_s (3 s): the link stays up, and the daemon
    # sees the reboot in the autopilot's ATTITUDE time_boot_ms going backwards (rule 21).
    f = flight(city, 8.0, Faults(autopilot_restarts=((3.0, 1.0),)))
    r, emu = f.record, f.record.emulator
    assert _violations(r) == []
    assert emu.boots == 2 and [b for b, _ in emu.origins] == [0, 1]
    mav = f.status["mavlink"]
    assert mav["autopilot_reboots"] == 1 and mav["link_losses"] == 0 and mav["origin"] == "acked"
    after = [v for v in emu.vpe if v.boot == 1]
    assert any(v.outcome == "fused" for v in after), sorted({v.outcome for v in after})  # it fuses again
    late = [e.position_error_m for e in emu.estimates if e.boot == 1 and _t(r, e.t_us) > 6.0]
    assert late and max(late) < 1.0


def test_frame_burst_with_garbage(city) -> None:
    f = flight(city, 9.0, Faults(garbage_bursts=(5.0,)), cfg=sitl_config(frames={"width": 80, "height": 40}))
    r, emu = f.record, f.record.emulator
    assert _violations(r) == []  # no duplicate or backward stamp, no jump reached the autopilot
    assert len(r.camera) and r.camera["garbage"] == 10
    c = f.status["counters"]
    rejected = {k: v for k, v in c.items() if k.startswith("rejected_") and v}
    assert sum(rejected.values()) >= 3, rejected  # the newest-sample ring may drop a few before the daemon sees them
    assert set(rejected) <= {"rejected_malformed", "rejected_decode_error", "rejected_stale", "rejected_future",
                             "rejected_out_of_order"}, rejected
    assert c["localiser_errors"] == 0 and f.status["state"] == "TRACKING" and f.status["reset_counter"] == 0
    after = [v for v in emu.vpe if _t(r, v.usec) > 5.2]
    assert len(after) >= 20 and all(v.outcome == "fused" for v in after)


def test_ros_image_frames(city) -> None:
    cfg = sitl_config(frames={"format": "ros_image", "key": "cam/image_raw"})
    f = flight(city, 5.0, cfg=cfg)
    r, emu = f.record, f.record.emulator
    assert _violations(r) == []
    captures = {fr.capture_usec for fr in r.frames}
    assert len(emu.vpe) >= 20 and all(v.usec in captures for v in emu.vpe)  # usec = header.stamp = capture time
    assert f.status["counters"]["frames_accepted"] >= 20
