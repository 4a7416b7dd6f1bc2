"""``latitude-edge demo``: fly the simulated city with the real daemon in the loop.

One process runs the world (:mod:`latitude_edge.sim.world`: vehicle, camera publisher and, with
``--autopilot internal``, the ArduPilot-like emulator); ``latitude-edge serve`` runs as a
separate process on the demo assets, connected to the world's own loopback Zenoh endpoint
(multicast scouting off) and sending MAVLink to the emulator (or to ``--mavlink`` with
``--autopilot external``). A status line shows state, VPE rate, latency and the current
error; at the end a table is printed and ``report.json``, ``report.md``, ``path.png``,
``daemon.log``, ``daemon.toml`` (the config the daemon ran on) and ``trace.jsonl`` (its per-frame
trace, :mod:`latitude_edge.pipeline.trace`) are written to ``--report``.

Demo assets (``--assets``, default ``latitude_edge/assets/demo/``): ``manifest`` (marks a
complete set and lists every file with its SHA-256, :mod:`latitude_edge.sim.demo_assets`;
``--write-manifest`` writes it), ``latitude-edge.toml`` (the daemon config; relative paths in
it resolve from the assets directory, the daemon's working directory) and whatever that config
names (map pack, ``regressor.onnx``). The config's ``[camera]`` is the simulated camera.

The emulated copter has an optical-flow velocity sensor, a compass and a barometer as its
height source (:class:`~latitude_edge.sim.autopilot_emulator.OdometryParams`, ArduPilot's
``EK3_SRC1_POSZ = 1``: it fuses our poses north and east only), so it streams a relative
LOCAL_POSITION_NED before the first vision pose: the daemon carries its slow first global fix
(tens of seconds on two cores) to the newest frame with that delta odometry and verifies it
there before anything is sent. The camera runs at 15 Hz by default: at 10 Hz a single frame
the daemon cannot use leaves a 200 ms hole, the longest gap an autopilot accepts (rule 9).

The first global fix starts from the flight's launch point (``[localiser.options.launch]``,
written into the flight's ``daemon.toml`` in ``--report``: the mission's first waypoint and
heading, known to ``LAUNCH_ERROR_M`` / ``LAUNCH_ERROR_DEG`` as a surveyed pad is), not from the
demo regressor: that one is no better than a constant pose (112 m mean error on the test
flight, docs/results/demo-regressor), and a TDLF refinement converges from a few metres, not
a hundred. ``--prior regressor`` flies the LATITUDE way (regressor prior) instead.

Camera frames are pre-rendered by default (``--camera-render prerendered``): the scripted
flight's views are rendered before takeoff on two worker processes
(:mod:`latitude_edge.sim.prerender`, scale ``PRERENDER_SCALE``, 5.5-7 minutes for the demo
mission here: the two cores behave as little more than one for this work) and published at their exposure times. A real camera costs the companion computer
nothing; rendered live on the same two cores the camera took about 0.7 of one core from the
daemon and could only afford 0.35 of the resolution (``--camera-render live`` still flies that
way, at the largest scale that renders within 60 % of a frame period). During the flight the
world process uses one torch thread, leaving the other core to the daemon.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import TextIO

from ..cli_common import UserError
from ..sim.demo_assets import CONFIG as ASSETS_CONFIG
from ..sim.demo_assets import MARKER as ASSETS_MARKER
from ..sim.demo_assets import AssetsError, asset_files, check_manifest, run_config, write_manifest

HELP = "Fly the simulated city: camera publisher + autopilot emulator + `latitude-edge serve`; report and plot."

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets" / "demo"
#: The emulated autopilot's VISO_DELAY_MS, and the latency spread the checker allows above it (ms).
VISO_DELAY_MS = 10.0
JITTER_BUDGET_MS = 190.0
#: The checker's ground-truth tolerance (rule 12) for the pose stream.
TRUTH_TOLERANCE_M = 5.0
TRUTH_TOLERANCE_DEG = 5.0
#: Render scale of pre-rendered frames: the camera's own resolution, as a real camera delivers.
#: Offline replays of the demo mission (docs/results/demo-flight, session 12) tracked to 0.196 /
#: 0.189 / 0.171 m mean at 0.5 / 0.75 / 1.0; full resolution costs about 5.5 instead of 1.7
#: minutes of pre-rendering here.
PRERENDER_SCALE = 1.0
#: How far the launch point given to the daemon is from the truth (a surveyed pad, a compass heading).
LAUNCH_ERROR_M = (2.0, -2.5, 1.0)
LAUNCH_ERROR_DEG = 3.0
_STOP_TIMEOUT_S = 15.0
_QUIET_PERIOD_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``demo``."""
    parser.add_argument("--duration", type=float, metavar="S", help="flight seconds (default: the whole mission)")
    parser.add_argument("--mission", choices=("demo", "ci"), default="demo", help="mission preset (demo: ~3 min, ci: ~1 min)")
    parser.add_argument("--autopilot", choices=("internal", "external"), default="internal",
                        help="internal: the ArduPilot-like emulator; external: send to --mavlink")
    parser.add_argument("--mavlink", metavar="URL", help="with --autopilot external: the daemon's MAVLink connection, e.g. udpout:127.0.0.1:14550")
    parser.add_argument("--report", type=Path, default=Path("out/demo"), metavar="DIR", help="where report.json/.md, path.png and daemon.log go")
    parser.add_argument("--assets", type=Path, default=ASSETS_DIR, metavar="DIR", help=f"demo assets (default {ASSETS_DIR})")
    parser.add_argument("--camera-rate", type=float, default=15.0, metavar="HZ", help="simulated camera rate (default 15)")
    parser.add_argument("--camera-render", choices=("prerendered", "live"), default="prerendered",
                        help="prerendered (default): render the flight's views before takeoff on two processes; "
                             "live: render each frame during the flight, on the daemon's cores")
    parser.add_argument("--render-scale", type=float, metavar="S",
                        help=f"render at S x the camera resolution and resize (default: {PRERENDER_SCALE:g} pre-rendered; live, the "
                             "largest of 1, 0.75, 0.5, 0.35, 0.25 that renders within 60%% of a frame period here)")
    parser.add_argument("--startup-timeout", type=float, default=300.0, metavar="S", help="how long the daemon may take to come up")
    parser.add_argument("--prior", choices=("launch", "regressor"), default="launch",
                        help="the first fix's prior: the launch point (default) or the regressor")
    parser.add_argument("--write-manifest", action="store_true",
                        help="hash the assets (the config, its map pack and regressor) into --assets/manifest and exit")


def _config(assets: Path):
    from ..config import ConfigError, load_config

    try:
        return load_config(assets / ASSETS_CONFIG)
    except ConfigError as e:
        raise UserError(str(e)) from None


def _launch(trajectory) -> tuple[tuple[float, float, float], float]:
    """The launch point given to the daemon: the vehicle at t = 0, off by ``LAUNCH_ERROR_*``."""
    start = trajectory.state(0)
    position = tuple(float(p + e) for p, e in zip(start.position_ned_m, LAUNCH_ERROR_M))
    return position, math.degrees(start.yaw_rad) + LAUNCH_ERROR_DEG


def load_assets(assets: Path):
    """The daemon config of the demo assets; :class:`UserError` naming what is missing or wrong."""
    if not (assets / ASSETS_MARKER).exists():
        raise UserError(f"demo assets: {assets / ASSETS_MARKER} is missing; the demo needs the map pack, regressor and daemon "
                        f"config built for the seed-0 city (see `make demo-assets`), or pass --assets DIR")
    try:
        check_manifest(assets)
    except AssetsError as e:
        raise UserError(f"demo assets: {e}") from None
    cfg = _config(assets)
    if cfg.zenoh.multicast_scouting:
        raise UserError(f"{cfg.source}: [zenoh] multicast_scouting: the demo runs on loopback only; set it to false")
    if not cfg.camera.configured:
        raise UserError(f"{cfg.source}: [camera]: required by the demo (the simulated camera renders this calibration)")
    return cfg


class _PrerenderProgress:
    """``progress(done, total)`` for the pre-render: a line at every further 10 %."""

    def __init__(self, stream: TextIO) -> None:
        self._stream, self._next = stream, 0.1

    def __call__(self, done: int, total: int) -> None:
        if done >= self._next * total:
            print(f"demo: pre-rendered {done}/{total} views", file=self._stream, flush=True)
            while self._next * total <= done:
                self._next += 0.1


class StatusLine:
    """One status line: rewritten in place on a terminal, else printed every ``_QUIET_PERIOD_S``."""

    def __init__(self, stream: TextIO, duration_s: float) -> None:
        self._stream, self._duration = stream, duration_s
        self._tty = stream.isatty()
        self._last = -float("inf")

    def __call__(self, s: dict) -> None:
        fmt = lambda v, spec, unit: "-" if v is None else f"{v:{spec}}{unit}"  # noqa: E731
        health = {True: "healthy", False: "UNHEALTHY", None: "-"}[s["healthy"]]
        line = (f"t {s['t_s']:5.1f}/{self._duration:.0f} s  state {s['state'] or '?':9s}  VPE {s['vpe_hz']:4.1f} Hz  "
                f"latency {fmt(s['latency_ms'], '.0f', ' ms')}  error {fmt(s['error_m'], '.2f', ' m')}  "
                f"EKF {fmt(s['ekf_error_m'], '.2f', ' m')}  {health}")
        if self._tty:
            self._stream.write("\r" + line.ljust(110))
            self._stream.flush()
        elif time.monotonic() - self._last >= _QUIET_PERIOD_S:
            self._last = time.monotonic()
            print(line, file=self._stream, flush=True)

    def close(self) -> None:
        if self._tty:
            self._stream.write("\n")


def _serve_command(cfg_path: Path, zenoh_connect: str, zenoh_listen: str, mavlink: str | None) -> list[str]:
    cmd = [sys.executable, "-m", "latitude_edge.cli", "serve", "--config", str(cfg_path),
           "--zenoh-connect", zenoh_connect, "--zenoh-listen", zenoh_listen, "--exit-with-parent"]
    return cmd + (["--mavlink", mavlink] if mavlink else [])


def _stop(proc: subprocess.Popen) -> int:
    """SIGTERM the daemon, then SIGKILL it if it does not leave in time; its exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def _log_tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def run(args: argparse.Namespace) -> int:
    """Fly, report, return 0 (1 when the daemon died during the flight)."""
    if args.autopilot == "external" and not args.mavlink:
        raise UserError("--autopilot external needs --mavlink URL (the autopilot's MAVLink endpoint)")
    if args.autopilot == "internal" and args.mavlink:
        raise UserError("--mavlink is for --autopilot external; the internal emulator picks its own loopback port")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    if args.render_scale is not None and not 0 < args.render_scale <= 1:
        raise UserError(f"--render-scale: expected 0 < S <= 1, got {args.render_scale}")
    if not 0 < args.camera_rate <= 60:
        raise UserError(f"--camera-rate: expected 0 < HZ <= 60, got {args.camera_rate}")
    assets = args.assets.resolve()
    if args.write_manifest:
        try:
            files = asset_files(assets, _config(assets).localiser.options)
        except AssetsError as e:
            raise UserError(f"demo assets: {e}") from None
        print(f"demo: {write_manifest(assets, files)}: {len(files)} files", file=sys.stderr)
        return 0
    cfg = load_assets(assets)

    import torch

    from ..sim.autopilot_emulator import EmulatorParams, OdometryParams
    from ..sim.flight_report import table, write_report
    from ..sim.mission import mission
    from ..sim.vehicle import fly
    from ..sim.world import CameraOptions, World, free_port, rule_params

    torch.set_num_threads(1)
    trajectory = fly(mission(args.mission))
    duration = trajectory.duration_us * 1e-6 if args.duration is None else min(args.duration, trajectory.duration_us * 1e-6)
    emulator = None
    if args.autopilot == "internal":
        emulator = EmulatorParams(rules=rule_params(cfg, VISO_DELAY_MS, JITTER_BUDGET_MS, TRUTH_TOLERANCE_M, TRUTH_TOLERANCE_DEG),
                                  viso_pos_body_m=cfg.mount.t_body_camera_m if cfg.mount.report_point == "camera" else (0.0, 0.0, 0.0),
                                  odometry=OdometryParams())
    report_dir = args.report.resolve()
    report_dir.mkdir(parents=True, exist_ok=True)
    log_path = report_dir / "daemon.log"
    trace_path = report_dir / "trace.jsonl"
    trace_path.unlink(missing_ok=True)  # the daemon appends: a previous flight's lines must not mix in
    daemon_cfg = run_config(assets, tomllib.loads((assets / ASSETS_CONFIG).read_text()), report_dir / "daemon.toml",
                            _launch(trajectory) if args.prior == "launch" else None, trace_path)
    print(f"demo: mission {args.mission} ({duration:.0f} s), autopilot {args.autopilot}, assets {assets}, first-fix prior {args.prior}",
          file=sys.stderr)
    if args.camera_render == "prerendered":
        camera = CameraOptions(args.camera_rate, args.render_scale or PRERENDER_SCALE, prerender_s=duration)
        print(f"demo: pre-rendering the camera's {duration:.0f} s of views at scale {camera.render_scale:g} on "
              f"{camera.prerender_workers} processes", file=sys.stderr)
    else:
        camera = CameraOptions(args.camera_rate, args.render_scale)
    with World(cfg, trajectory, camera, emulator, prerender_progress=_PrerenderProgress(sys.stderr)) as world:
        pub = world.publisher
        how = (f"pre-rendered in {world.prerender_s:.0f} s, {world.render_ms:.0f} ms per view per process" if world.prerender_s
               else f"rendered live, {world.render_ms:.0f} ms per frame here")
        print(f"demo: camera {pub.camera.width}x{pub.camera.height} at {pub.rate_hz:g} Hz, scale {pub.render_scale:g} ({how})",
              file=sys.stderr)
        mavlink = world.mavlink_connection if emulator is not None else args.mavlink
        cmd = _serve_command(daemon_cfg, world.zenoh_endpoint, f"tcp/127.0.0.1:{free_port()}", mavlink)
        with log_path.open("w") as log:
            proc = subprocess.Popen(cmd, cwd=assets, stdout=log, stderr=subprocess.STDOUT)
        try:
            alive = lambda: proc.poll() is None  # noqa: E731
            if not world.wait_for_daemon(args.startup_timeout, alive):
                why = f"exited with status {proc.returncode}" if proc.poll() is not None else f"not up after {args.startup_timeout:g} s"
                raise UserError(f"the daemon {why}; {log_path}:\n{_log_tail(log_path)}")
            status = StatusLine(sys.stderr, duration)
            record = world.fly(duration, status, alive)
            status.close()
            died = proc.poll() is not None
        finally:
            code = _stop(proc)
        summary = write_report(record, world.city, report_dir)
    print(table(summary))
    print(f"demo: report in {report_dir} (report.json, report.md, path.png, daemon.log, trace.jsonl); daemon exit status {code}", file=sys.stderr)
    if died:
        print(f"demo: the daemon died during the flight; {log_path}:\n{_log_tail(log_path)}", file=sys.stderr)
        return 1
    return 0

