"""``latitude-edge demo`` end to end: the daemon as its own process, reports on disk.

- option and asset errors are reported clearly (no assets needed);
- the plumbing (world + ``latitude-edge serve`` subprocess + emulator + report) runs on a tiny
  asset set whose localiser never localises (no assets needed, no pose is made up);
- the CI flight with the real demo assets: zero rule violations, a first fix, error bounds
  (skipped, with the reason, until ``latitude_edge/assets/demo/manifest`` exists).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from latitude_edge.commands.demo import ASSETS_CONFIG, ASSETS_MARKER, TRUTH_TOLERANCE_M
from latitude_edge.sim.demo_assets import toml_text, write_manifest
from sitl_flights import GEO, small_camera

NULL_LOCALISER = '''"""A localiser that never localises (the demo plumbing test)."""


class _Never:
    def process(self, frame, control):
        return None

    def reset(self):
        pass


def build(cfg):
    return _Never()
'''


def _demo(*args: str, timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "latitude_edge.cli", "demo", *args], capture_output=True, text=True,
                          timeout=timeout_s)


def test_demo_option_and_asset_errors(tmp_path: Path) -> None:
    missing = _demo("--assets", str(tmp_path), timeout_s=60)
    assert missing.returncode == 2 and f"{tmp_path / ASSETS_MARKER} is missing" in missing.stderr
    assert "external needs --mavlink" in _demo("--autopilot", "external", timeout_s=60).stderr
    (tmp_path / ASSETS_MARKER).write_text("{}")
    not_a_manifest = _demo("--assets", str(tmp_path), timeout_s=60)
    assert not_a_manifest.returncode == 2 and f"{tmp_path / ASSETS_MARKER}: key 'format'" in not_a_manifest.stderr
    config = '[geo_reference]\nlatitude_deg = 47.0\nlongitude_deg = 8.0\n[localiser]\nfactory = "x:y"\n'
    (tmp_path / ASSETS_CONFIG).write_text(config)
    write_manifest(tmp_path, [ASSETS_CONFIG])
    no_camera = _demo("--assets", str(tmp_path), timeout_s=60)
    assert no_camera.returncode == 2 and "[camera]: required by the demo" in no_camera.stderr
    (tmp_path / ASSETS_CONFIG).write_text(config + "# edited\n")
    replaced = _demo("--assets", str(tmp_path), timeout_s=60)
    assert replaced.returncode == 2 and f"{tmp_path / ASSETS_CONFIG}: SHA-256" in replaced.stderr
    no_pack = _demo("--assets", str(tmp_path), "--write-manifest", timeout_s=60)
    assert no_pack.returncode == 2 and "[localiser.options] map: expected a path" in no_pack.stderr


def test_write_manifest_lists_the_config_the_pack_and_the_regressor(tmp_path: Path) -> None:
    (tmp_path / "map" / "cells").mkdir(parents=True)
    (tmp_path / "map" / "manifest.json").write_text("{}")
    (tmp_path / "map" / "cells" / "cell_0.safetensors").write_bytes(b"cell")
    (tmp_path / "regressor.onnx").write_bytes(b"onnx")
    (tmp_path / ASSETS_CONFIG).write_text('[geo_reference]\nlatitude_deg = 47.0\nlongitude_deg = 8.0\n[localiser]\n'
                                          'factory = "x:y"\n[localiser.options]\nmap = "map"\nregressor = "regressor.onnx"\n')
    run = _demo("--assets", str(tmp_path), "--write-manifest", timeout_s=60)
    assert run.returncode == 0, run.stderr
    files = json.loads((tmp_path / ASSETS_MARKER).read_text())["files"]
    assert sorted(files) == [ASSETS_CONFIG, "map/cells/cell_0.safetensors", "map/manifest.json", "regressor.onnx"]
    assert files["regressor.onnx"] == hashlib.sha256(b"onnx").hexdigest()


@pytest.mark.slow
def test_demo_plumbing_with_a_localiser_that_never_fixes(tmp_path: Path) -> None:
    assets = tmp_path / "assets"
    assets.mkdir()
    (assets / "null_localiser.py").write_text(NULL_LOCALISER)
    (assets / ASSETS_CONFIG).write_text(toml_text({"camera": small_camera(64, 32), "frames": {"width": 64, "height": 32},
                                                   "geo_reference": GEO, "localiser": {"factory": "null_localiser:build"}}))
    write_manifest(assets, [ASSETS_CONFIG, "null_localiser.py"])
    out = tmp_path / "report"
    run = _demo("--assets", str(assets), "--mission", "ci", "--duration", "4", "--report", str(out), "--render-scale", "1",
                timeout_s=150)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "time to first fix" in run.stdout and "rule violations" in run.stdout
    report = json.loads((out / "report.json").read_text())
    s = report["summary"]
    assert s["autopilot"] == "internal" and s["frames_published"] >= 10 and s["poses"] == 0
    assert s["camera"]["prerendered"] and s["camera"]["prerender_s"] > 0  # the demo's default camera
    assert s["time_to_first_fix_s"] is None and s["violations"] == 0, report["autopilot"]["checker"]
    assert report["daemon_status"]["counters"]["frames_received"] >= 5
    assert report["daemon_status"]["counters"]["localiser_no_result"] >= 5
    assert report["autopilot"]["origins"] and len(report["truth"]["t_s"]) == 41
    assert (out / "path.png").stat().st_size > 10_000 and "daemon_started" in (out / "daemon.log").read_text()
    assert "| time to first fix" in (out / "report.md").read_text()


#: The CI flight: the first 140 s of the demo mission (the ci mission's minute is shorter than a
#: global fix on two shared cores), on the demo assets as they are, the camera rendered live (the
#: demo's default pre-render of 140 s of views alone takes about two of the test's three minutes),
#: at 10 Hz and half scale. At 15 Hz the live budget chose 0.35 scale on an AMD EPYC development
#: machine (30 ms a frame), and on frames that blurry the global fix from the launch point failed
#: every try for 140 s (session 7's code too: no pose in the flight, 2 of 3 runs on 19 December
#: 2026); at 10 Hz and 0.5 (72 ms a frame) the first fix came at 39 s and 1009 poses followed.
CI_FLIGHT = ("--mission", "demo", "--duration", "140", "--camera-render", "live", "--camera-rate", "10", "--render-scale", "0.5")
#: Rule 9 (a gap > 200 ms): on two cores shared with the simulator's camera renderer the camera
#: skips ticks (29 % of them in a run beside another job) and the daemon drops frames
#: (latest-frame intake); a failed frame is not sent (rule 18). So short gaps occur (relocks cost
#: about a second), and a track can still be lost (a relock that fails, e.g. right after the
#: autopilot first fuses our pose): a global fix then costs 20-25 s. What the test bounds is the
#: silence after the first fix: no gap longer than MAX_GAP_S (one global fix), at most
#: MAX_SILENT_FRACTION of the time in gaps. Set on the previous 18 dB map (runs that kept their
#: track: 5-17 %; one loss: 38 %); on the 20 dB map most demo flights keep their track with gaps of
#: at most 1.4 s, and on the machine's slow spells some lose it once (a 26 s global fix;
#: docs/results/demo-flight).
TOLERATED_RULES = {"9"}
MAX_SILENT_FRACTION = 0.5
MAX_GAP_S = 30.0
#: The first fix must come in the flight's first 100 s, leaving 40 s of tracking to check. When it
#: comes depends on the machine's load, since the camera is rendered live beside the daemon: 23 s
#: in session 24, and 64 s in a session-27 CI run whose whole suite ran 859 s against the usual
#: 705-758 s (the same test alone then: passed). A failed global fix costs 20-25 s.
MAX_FIRST_FIX_S = 100.0


def _silence_after_first_fix(report: dict) -> tuple[float, float]:
    """The fraction of the time from the first pose to the last spent in gaps > 200 ms between
    pose arrivals, and the longest such gap (seconds)."""
    arrivals = sorted(p["arrival_us"] for p in report["daemon_poses"])
    gaps = [(b - a) * 1e-6 for a, b in zip(arrivals, arrivals[1:])]
    span = (arrivals[-1] - arrivals[0]) * 1e-6
    silent = sum(g for g in gaps if g > 0.2)
    return silent / span, max(gaps)


@pytest.mark.slow
def test_ci_flight_with_the_demo_assets(demo_assets: Path, tmp_path: Path) -> None:
    out = tmp_path / "ci"
    run = _demo("--assets", str(demo_assets), *CI_FLIGHT, "--report", str(out), timeout_s=175)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    s = report["summary"]
    assert set(s["violations_by_rule"]) <= TOLERATED_RULES, "\n".join(report["autopilot"]["checker"])
    assert s["time_to_first_fix_s"] is not None and s["time_to_first_fix_s"] <= MAX_FIRST_FIX_S
    assert s["poses"] >= 150 and s["latency_ms"]["p95"] <= 150.0
    silent, longest_s = _silence_after_first_fix(report)
    assert silent <= MAX_SILENT_FRACTION and longest_s <= MAX_GAP_S, (silent, longest_s)
    assert s["vpe_position_error_m"]["p95"] < TRUTH_TOLERANCE_M and s["vpe_position_error_m"]["mean"] < 2.0
    assert s["vpe_yaw_error_deg"]["p95"] < 5.0
    # The daemon's per-frame trace: a line for every pose it was handed (and for each failed frame).
    trace = [json.loads(line) for line in (out / "trace.jsonl").read_text().splitlines()]
    assert sum(r["ok"] for r in trace) >= s["poses"] and all(r["ok"] == (r["sent"] is not None) for r in trace)
    # The status is read right after the camera stops, while the daemon may still be sending the
    # pose of the frame in hand: the autopilot then counts that one more.
    assert 0 <= s["poses"] - report["daemon_status"]["counters"]["poses_sent"] <= 1


def test_run_config_makes_paths_absolute_and_adds_the_launch_point(tmp_path: Path) -> None:
    import tomllib

    from latitude_edge.config import config_from_dict
    from latitude_edge.sim.demo_assets import run_config

    source = (Path(__file__).resolve().parents[2] / "latitude_edge" / "assets" / "demo" / ASSETS_CONFIG).read_text()
    table = tomllib.loads(source)
    out = run_config(tmp_path / "assets", table, tmp_path / "daemon.toml", ((-95.0, -100.0, -70.0), 90.0), tmp_path / "trace.jsonl")
    written = tomllib.loads(out.read_text())
    options = written["localiser"]["options"]
    assert options["map"] == str((tmp_path / "assets" / "map").resolve()) and Path(options["regressor"]).is_absolute()
    assert options["launch"] == {"position_ned_m": [-95.0, -100.0, -70.0], "yaw_deg": 90.0}
    assert options["trace"] == {"path": str((tmp_path / "trace.jsonl").resolve())}
    del options["launch"], options["map"], options["regressor"], options["trace"]
    del table["localiser"]["options"]["map"], table["localiser"]["options"]["regressor"]
    assert written == table  # nothing else changed
    config_from_dict(written, str(out))  # a valid daemon config
