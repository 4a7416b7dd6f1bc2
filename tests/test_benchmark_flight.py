"""``bench flight``: VPE rate and latency percentiles read from a demo report, computed exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from latitude_edge.benchmark.flight import DemoReportError, flight_stats, read_demo_report
from latitude_edge.cli import main
from latitude_edge.links.zenoh_io import to_json_bytes
from latitude_edge.sim.autopilot_emulator import EmulatorReport, VpeRecord
from latitude_edge.sim.camera_publisher import FrameRecord
from latitude_edge.sim.flight_report import summarise, to_json
from latitude_edge.sim.world import Faults, FlightRecord, PoseMessage

T0 = 2_000_000
#: VPE arrival times (s after T0): 1 s windows [0,1) 4, [1,2) 4, [2,3) 1, [3,4) 2 (4.0 starts an incomplete one).
ARRIVALS_S = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 3.0, 3.5, 4.0]
LATENCY_MS = [10.0 * (i + 1) for i in range(len(ARRIVALS_S))]  # 10 .. 120 ms
AGE_MS = [5.0 + i for i in range(len(ARRIVALS_S))]  # 5 .. 16 ms


def synthetic_report() -> dict:
    arrivals = [T0 + round(t * 1e6) for t in ARRIVALS_S]
    usec = [a - round(ms * 1000) for a, ms in zip(arrivals, LATENCY_MS)]
    poses = [{"arrival_us": a - 500, "usec": u, "age_ms": age, "mavlink": "sent", "kind": "global" if i < 2 else "track"}
             for i, (a, u, age) in enumerate(zip(arrivals, usec, AGE_MS))]
    poses += [{"arrival_us": T0 + 4_500_000, "usec": T0 + 4_400_000, "age_ms": 900.0, "mavlink": "not_connected", "kind": "track"}]
    return {"summary": {"mission": "ci", "vpe_rate_hz": 2.75},
            "frames": [{"seq": i, "capture_us": T0 - 100_000 + 100_000 * i, "publish_us": 0, "render_ms": 1.0} for i in range(51)],
            "daemon_poses": poses,
            "autopilot": {"vpe": [{"usec": u, "arrival_us": a, "outcome": "fused"} for u, a in zip(usec, arrivals)]}}


def test_rates_and_percentiles_are_exact():
    s = flight_stats(synthetic_report())
    v = s["vpe"]
    assert s["source"] == "autopilot.vpe" and v["messages"] == 12 and v["span_s"] == pytest.approx(4.0)
    assert v["rate_hz"] == pytest.approx(11 / 4.0) and v["longest_gap_ms"] == pytest.approx(1000.0)
    assert v["window_rates_hz"] == [4.0, 4.0, 1.0, 2.0]
    assert v["window_rate_hz"] == {"windows": 4, "min": 1.0, "p5": pytest.approx(1.15), "p50": pytest.approx(3.0)}
    a = s["arrival_latency_ms"]  # 10 .. 120 ms: linear interpolation at (n - 1) q
    assert a["n"] == 12 and a["mean"] == pytest.approx(65.0) and a["max"] == pytest.approx(120.0)
    assert (a["p50"], a["p90"], a["p95"], a["p99"]) == pytest.approx((65.0, 109.0, 114.5, 118.9))
    d = s["send_latency_ms"]  # sent poses only: 5 .. 16 ms (the unsent 900 ms one is left out)
    assert d["n"] == 12 and d["p50"] == pytest.approx(10.5) and d["max"] == pytest.approx(16.0)
    assert s["poses_sent"] == 12 and s["poses_by_kind"] == {"global": 2, "track": 10}
    assert s["frames"] == 51 and s["camera_rate_hz"] == pytest.approx(10.0) and s["poses_per_frame"] == pytest.approx(12 / 51)


def test_without_the_emulator_the_daemons_sent_poses_are_the_stream():
    doc = synthetic_report()
    del doc["autopilot"]
    s = flight_stats(doc)
    assert s["source"] == "daemon_poses (sent)" and s["vpe"]["messages"] == 12
    assert s["arrival_latency_ms"]["p50"] == pytest.approx(65.0 - 0.5)  # the daemon's Zenoh arrival, 0.5 ms earlier


@pytest.mark.parametrize("emulator", [True, False], ids=["internal", "external"])
def test_reads_what_the_demo_writes(emulator):
    """A flight record written by the demo's own report code: our rate and latency agree with
    its summary."""
    rng = np.random.default_rng(1)
    arrivals = T0 + np.cumsum(rng.integers(80_000, 140_000, 30))
    lat_us = rng.integers(30_000, 90_000, 30)
    frames = [FrameRecord(i, T0 + 100_000 * i, T0 + 100_000 * i + 2000, 3.0) for i in range(40)]
    poses = [PoseMessage(int(a) - 300, {"usec": int(a - l), "age_ms": float(l) / 1000 - 1.0, "mavlink": "sent", "kind": "track"})
             for a, l in zip(arrivals, lat_us)]
    vpe = [VpeRecord(1, int(a - l), int(a), (0.0, 0.0, -50.0), (0.0, 0.0, 0.0), (0.1,) * 6, 0, "fused", 0.5, 1.0)
           for a, l in zip(arrivals, lat_us)]
    emu = EmulatorReport([], [], [], {"fused": 30}, vpe, [], [], 1) if emulator else None
    truth = {"t_us": np.arange(5) * 100_000, "position_ned_m": np.zeros((5, 3)), "rpy_rad": np.zeros((5, 3))}
    record = FlightRecord("ci", 4.0, T0, truth, frames, {"width": 64, "height": 48}, poses, emu, None, Faults(), "camera")
    summary = summarise(record)
    doc = json.loads(to_json_bytes(to_json(record, summary)))
    s = flight_stats(doc)
    assert s["source"] == ("autopilot.vpe" if emulator else "daemon_poses (sent)")
    assert s["vpe"]["rate_hz"] == pytest.approx(summary["vpe_rate_hz"]) == pytest.approx(s["demo_vpe_rate_hz"])
    assert s["arrival_latency_ms"]["p50"] == pytest.approx(summary["latency_ms"]["p50"])
    assert s["arrival_latency_ms"]["p95"] == pytest.approx(summary["latency_ms"]["p95"])
    assert s["send_latency_ms"]["max"] == pytest.approx(float(lat_us.max()) / 1000 - 1.0)


def test_bad_reports_name_the_file_and_key(tmp_path):
    with pytest.raises(DemoReportError, match="not found"):
        read_demo_report(tmp_path / "none.json")
    path = tmp_path / "report.json"
    path.write_text("{")
    with pytest.raises(DemoReportError, match=f"{path}: cannot read"):
        read_demo_report(path)
    path.write_text(json.dumps({"frames": {}, "daemon_poses": []}))
    with pytest.raises(DemoReportError, match="'frames'"):
        read_demo_report(path)
    doc = synthetic_report()
    del doc["autopilot"]["vpe"][3]["usec"]
    with pytest.raises(DemoReportError, match="autopilot.vpe: expected an integer 'usec'"):
        flight_stats(doc, "r.json")
    doc = synthetic_report()
    doc["autopilot"]["vpe"] = []
    with pytest.raises(DemoReportError, match="no VPE messages"):
        flight_stats(doc)


def test_cli_writes_the_report(tmp_path, capsys):
    path = tmp_path / "report.json"
    path.write_text(json.dumps(synthetic_report()))
    out = tmp_path / "bench"
    assert main(["bench", "flight", "--report-json", str(path), "--report", str(out)]) == 0
    doc = json.loads((out / "bench_flight.json").read_text())
    assert doc["mode"] == "flight" and doc["vpe"]["rate_hz"] == pytest.approx(2.75)
    md = (out / "bench_flight.md").read_text()
    assert "### VPE stream" in md and "| autopilot.vpe | 12 |" in md and "capture to send" in md
    assert (out / "bench_flight.png").read_bytes()[:4] == b"\x89PNG"
    assert "VPE stream" in capsys.readouterr().out
    assert main(["bench", "flight", "--report-json", str(tmp_path / "missing.json")]) == 2
    assert "missing.json: demo report not found" in capsys.readouterr().err


def test_the_reader_and_the_bench_command_do_not_import_torch():
    import subprocess
    import sys

    code = "import sys, latitude_edge.commands.bench, latitude_edge.benchmark.flight, latitude_edge.benchmark.report; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
