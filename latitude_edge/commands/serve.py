"""``latitude-edge serve``: run the localisation daemon (Zenoh frames in, MAVLink poses out)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import threading

import cv2

from ..cli_common import UserError
from ..config import ConfigError, DaemonConfig, load_config
from ..daemon.eventlog import EventLog, configure_logging
from ..daemon.factory import build_localiser
from ..daemon.service import Daemon
from ..links.zenoh_io import session_config
from ..parent_watch import watch_parent

HELP = "Run the localisation daemon: camera frames from Zenoh in, VISION_POSITION_ESTIMATE to the autopilot out."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``serve``; every config key is documented in deploy/latitude-edge.toml and docs/daemon.md."""
    parser.epilog = ("SIGTERM or SIGINT stops the daemon cleanly: heartbeats stop, the Zenoh liveliness token is "
                     "withdrawn, exit status 0. Exit status 1: a link failed at run time; 2: bad config or options.")
    parser.add_argument("--config", required=True, metavar="FILE",
                        help="daemon TOML config (example and every key: deploy/latitude-edge.toml)")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                        help="override [daemon] log_level")
    parser.add_argument("--log-format", choices=("text", "json"),
                        help="override [daemon] log_format (json: one JSON object per line on stderr)")
    parser.add_argument("--mavlink", metavar="CONNECTION",
                        help="override [mavlink] connection: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]")
    parser.add_argument("--no-mavlink", action="store_true",
                        help="send nothing to an autopilot (poses still go to Zenoh); sets [mavlink] enabled = false")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                        help="override [zenoh] connect (repeatable), e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                        help="override [zenoh] listen (repeatable), e.g. tcp/127.0.0.1:7448")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop cleanly, as on SIGTERM, when the process that started this one exits (the demo "
                             "passes it: a demo killed outright would otherwise leave its daemon running)")
    parser.add_argument("--check", action="store_true",
                        help="validate the config, print it with defaults filled in as JSON, and exit")


def _with_overrides(cfg: DaemonConfig, args: argparse.Namespace) -> DaemonConfig:
    daemon = dataclasses.replace(cfg.daemon, **{k: v for k, v in (("log_level", args.log_level), ("log_format", args.log_format)) if v})
    mavlink = cfg.mavlink
    if args.mavlink:
        mavlink = dataclasses.replace(mavlink, connection=args.mavlink)
    if args.no_mavlink:
        mavlink = dataclasses.replace(mavlink, enabled=False)
    zenoh = cfg.zenoh
    if args.zenoh_connect:
        zenoh = dataclasses.replace(zenoh, connect=tuple(args.zenoh_connect))
    if args.zenoh_listen:
        zenoh = dataclasses.replace(zenoh, listen=tuple(args.zenoh_listen))
    return dataclasses.replace(cfg, daemon=daemon, mavlink=mavlink, zenoh=zenoh)


def run(args: argparse.Namespace) -> int:
    """Load the config, build the localiser, serve until SIGTERM/SIGINT."""
    try:
        cfg = _with_overrides(load_config(args.config), args)
        session_config(cfg.zenoh)  # a missing or invalid Zenoh file is the user's to fix
    except (ConfigError, ValueError) as e:
        raise UserError(str(e)) from None
    if args.check:
        print(json.dumps(dataclasses.asdict(cfg), indent=2))
        return 0
    logger = configure_logging(cfg.daemon.log_level, cfg.daemon.log_format)
    events = EventLog(logger, cfg.daemon.log_rate_limit_s)
    if cfg.daemon.cv2_threads:
        cv2.setNumThreads(cfg.daemon.cv2_threads)  # leave the cores to the localiser
    try:
        localiser = build_localiser(cfg)
    except ValueError as e:
        raise UserError(str(e)) from None
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if args.exit_with_parent:
        watch_parent(stop, lambda: logger.warning("parent_exited", extra={"fields": {}}))
    try:
        Daemon(cfg, localiser, events).run(stop)
    except Exception as e:  # reported as one log line; systemd restarts the unit on exit status 1
        logger.exception("daemon_failed", extra={"fields": {"error": str(e)}})
        return 1
    logger.info("daemon_stopped", extra={"fields": {}})
    return 0
