"""``latitude-edge serve`` as a command and as a real process: options, errors, SIGTERM, deploy files."""

from __future__ import annotations

import configparser
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from daemon_fixtures import Camera, FakeAutopilot, client_session, free_port, query_json
from latitude_edge.cli import main

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def _config_text(zport: int, mav_port: int, factory: str = "daemon_fixtures:build_localiser") -> str:
    return f"""
[daemon]
log_rate_limit_s = 0.5
[mount]
r_body_camera = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
t_body_camera_m = [0.1, 0.0, 0.05]
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[mavlink]
connection = "udpout:127.0.0.1:{mav_port}"
[geo_reference]
latitude_deg = 47.3769
longitude_deg = 8.5417
altitude_m = 408.0
[localiser]
factory = "{factory}"
"""


def test_help_documents_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    out = capsys.readouterr().out
    for option in ("--config", "--log-level", "--log-format", "--mavlink", "--no-mavlink", "--zenoh-connect", "--zenoh-listen", "--check", "SIGTERM"):
        assert option in out


def test_check_prints_the_effective_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "d.toml"
    path.write_text(_config_text(7447, 14550))
    assert main(["serve", "--config", str(path), "--check", "--mavlink", "tcp:127.0.0.1:5760", "--zenoh-connect", "tcp/127.0.0.1:7000"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["mavlink"]["connection"] == "tcp:127.0.0.1:5760" and cfg["zenoh"]["connect"] == ["tcp/127.0.0.1:7000"]
    assert cfg["mavlink"]["source_component"] == 197 and cfg["source"] == str(path)


def test_user_errors_exit_2_and_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "d.toml"
    path.write_text(_config_text(7447, 14550) + "[gate]\nlost_after = 0\n")
    assert main(["serve", "--config", str(path)]) == 2
    assert "[gate] lost_after" in capsys.readouterr().err
    path.write_text(_config_text(7447, 14550))
    assert main(["serve", "--config", str(path), "--mavlink", "bogus:1"]) == 2
    assert "[mavlink] connection 'bogus:1'" in capsys.readouterr().err
    path.write_text(_config_text(7447, 14550, factory="no_such_module_xyz:build"))
    assert main(["serve", "--config", str(path)]) == 2
    assert "[localiser] factory 'no_such_module_xyz:build': cannot import" in capsys.readouterr().err
    path.write_text(_config_text(7447, 14550, factory="builtins:str"))
    assert main(["serve", "--config", str(path)]) == 2
    assert "lacks process(frame, control)" in capsys.readouterr().err


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


def test_sigterm_shuts_the_process_down_cleanly(tmp_path: Path) -> None:
    zport, ap = free_port(), FakeAutopilot()
    path = tmp_path / "d.toml"
    path.write_text(_config_text(zport, ap.port))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "latitude_edge.cli", "serve", "--config", str(path), "--log-format", "json"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    try:
        assert _wait(lambda: bool(ap.messages("HEARTBEAT")) or proc.poll() is not None, 90.0), "no heartbeat from the daemon"
        assert proc.poll() is None, proc.communicate()
        session = client_session(zport)
        assert _wait(lambda: any(r.ok for r in session.liveliness().get("latitude/alive", timeout=1.0)), 10.0)
        Camera(session).stream(0.5, 20.0)
        assert _wait(lambda: (query_json(session, "latitude/status") or {}).get("counters", {}).get("poses_sent", 0) > 0, 10.0)
        start, signalled = time.monotonic(), time.time()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=30.0)  # generous: the mechanism matters, not a wall-clock bound
        shutdown_s = time.monotonic() - start
        out, err = proc.communicate()
        assert rc == 0, err
        lines = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
        events = [d["event"] for d in lines]
        assert "daemon_started" in events and events[-2:] == ["daemon_stopping", "daemon_stopped"], events
        assert not [r for r in session.liveliness().get("latitude/alive", timeout=1.0) if r.ok]  # token withdrawn
        n = len(ap.messages("HEARTBEAT"))
        time.sleep(1.2)
        assert len(ap.messages("HEARTBEAT")) == n  # heartbeats ended with the process
        print(f"SIGTERM -> daemon_stopped after {lines[-1]['ts'] - signalled:.2f} s, process exit 0 after {shutdown_s:.2f} s")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if session is not None:
            session.close()
        ap.close()


def test_systemd_unit() -> None:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(ROOT / "deploy" / "latitude-edge.service")
    service = unit["Service"]
    assert service["Restart"] == "on-failure" and service["KillSignal"] == "SIGTERM"
    assert service["User"] not in ("", "root") and service["Group"] not in ("", "root")
    assert service["ExecStart"].endswith("latitude-edge serve --config /etc/latitude-edge/latitude-edge.toml")
    assert float(service["TimeoutStopSec"]) >= 2 and service["NoNewPrivileges"] == "yes"
    assert int(service["CPUWeight"]) > 100 and int(service["Nice"]) < 0  # ahead of default services under contention
    assert unit["Install"]["WantedBy"] == "multi-user.target"
    # Environment= repeats (configparser keeps the last one): read every line of it.
    lines = (ROOT / "deploy" / "latitude-edge.service").read_text().splitlines()
    env = dict(line.removeprefix("Environment=").split("=", 1) for line in lines if line.startswith("Environment="))
    assert env["OMP_NUM_THREADS"] == "1" and env["OPENBLAS_NUM_THREADS"] == "1"  # two shared cores


def test_zenoh_deploy_config_stays_on_loopback() -> None:
    conf = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh.json5"))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert all(e.startswith("tcp/127.0.0.1:") for e in json.loads(conf.get_json("listen/endpoints")))
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == 64 * 1024 * 1024
    example = (ROOT / "deploy" / "latitude-edge.toml").read_text()
    assert 'config_file = "/etc/latitude-edge/zenoh.json5"' in example  # the example uses this file


def test_missing_zenoh_file_is_a_user_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "d.toml"
    path.write_text(_config_text(7447, 14550).replace("[zenoh]\n", f"[zenoh]\nconfig_file = \"{tmp_path}/none.json5\"\n"))
    assert main(["serve", "--config", str(path)]) == 2
    assert "[zenoh] config_file" in capsys.readouterr().err


def test_exit_with_parent_stops_the_daemon_when_its_parent_dies(tmp_path: Path) -> None:
    """A parent that starts ``serve --exit-with-parent`` and is then killed outright (SIGKILL, as a
    test harness's timeout does) leaves no daemon behind: it stops cleanly on its own."""
    zport, ap = free_port(), FakeAutopilot()
    path = tmp_path / "d.toml"
    path.write_text(_config_text(zport, ap.port))
    pid_file = tmp_path / "daemon.pid"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    launcher = ("import subprocess, sys, time\n"
                f"p = subprocess.Popen([sys.executable, '-m', 'latitude_edge.cli', 'serve', '--config', {str(path)!r}, "
                "'--exit-with-parent'], stderr=subprocess.DEVNULL)\n"
                f"open({str(pid_file)!r}, 'w').write(str(p.pid))\n"
                "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", launcher], cwd=ROOT, env=env)
    daemon_pid = None
    try:
        assert _wait(lambda: bool(ap.messages("HEARTBEAT")), 90.0), "no heartbeat from the daemon"
        daemon_pid = int(pid_file.read_text())
        parent.kill()
        parent.wait()

        def gone() -> bool:
            try:
                os.kill(daemon_pid, 0)
            except ProcessLookupError:
                return True
            return False
        assert _wait(gone, 30.0), "the daemon outlived its parent"
        n = len(ap.messages("HEARTBEAT"))
        time.sleep(1.2)
        assert len(ap.messages("HEARTBEAT")) == n  # heartbeats ended with it
    finally:
        if parent.poll() is None:
            parent.kill()
        if daemon_pid is not None:
            try:
                os.kill(daemon_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        ap.close()
