"""In-process SITL flights: the world and the real daemon with the truth double, no assets.

Flights run the world (vehicle, camera publisher, autopilot emulator) and the real
:class:`~latitude_edge.daemon.service.Daemon` in one process, with the *test double*
:class:`sitl_helpers.TruthLocaliser` in place of the pipeline. They use a tiny camera (the
double ignores the image); ``relaxed`` widens the timing rules (latency to 1 s, pose gaps to 3 s)
because the machine running the suite is shared, while the emulator test and the CI flight
check them strictly.
"""

from __future__ import annotations

import dataclasses
import math
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from daemon_fixtures import running_daemon
from latitude_edge.config import DaemonConfig, config_from_dict
from latitude_edge.sim.autopilot_emulator import EmulatorParams
from latitude_edge.sim.city import City
from latitude_edge.sim.mission import mission
from latitude_edge.sim.vehicle import fly
from latitude_edge.sim.world import CameraOptions, Faults, FlightRecord, World, free_port, rule_params
from sitl_helpers import TruthLocaliser

ASSETS = Path(__file__).resolve().parents[2] / "latitude_edge" / "assets" / "demo"
#: Pose gaps (ms) relaxed flights tolerate: a loaded 2-core machine stalls the world's threads.
RELAXED_GAP_MS = 3000.0
GEO = {"latitude_deg": 47.3769, "longitude_deg": 8.5417, "altitude_m": 408.0}


def small_camera(width: int = 80, height: int = 40, hfov_deg: float = 70.0) -> dict:
    """A ``[camera]`` table: centred principal point, square pixels."""
    f = width / 2 / math.tan(math.radians(hfov_deg) / 2)
    return {"width": width, "height": height, "fx": f, "fy": f, "cx": width / 2, "cy": height / 2}


def sitl_config(**tables: dict) -> DaemonConfig:
    """A daemon config for SITL flights (endpoints are filled in by :func:`flight`)."""
    data: dict = {
        "daemon": {"log_rate_limit_s": 1.0, "status_log_period_s": 60.0},
        "camera": small_camera(),
        "mount": {"t_body_camera_m": [0.10, 0.0, 0.05]},
        "geo_reference": dict(GEO),
        "localiser": {"factory": "sitl_helpers:unused_in_process"},
    }
    for name, table in tables.items():
        data.setdefault(name, {}).update(table)
    return config_from_dict(data, "sitl.toml")


@dataclass
class Flight:
    """A finished in-process flight: the record, the daemon's last status and the double."""

    record: FlightRecord
    status: dict
    localiser: TruthLocaliser
    cfg: DaemonConfig



@contextmanager
def _world_and_daemon(cfg: DaemonConfig, city: City, faults: Faults, relaxed: bool):
    trajectory = fly(mission("ci"))
    rules = rule_params(cfg, 10.0, 1000.0 if relaxed else 190.0, 0.5, 2.0)
    if relaxed:
        rules = dataclasses.replace(rules, max_pose_gap_ms=RELAXED_GAP_MS)
    with World(cfg, trajectory, CameraOptions(rate_hz=10.0), EmulatorParams(rules=rules), faults, city=city) as world:
        daemon_cfg = dataclasses.replace(
            cfg, zenoh=dataclasses.replace(cfg.zenoh, connect=(world.zenoh_endpoint,), listen=(f"tcp/127.0.0.1:{free_port()}",)),
            mavlink=dataclasses.replace(cfg.mavlink, connection=world.mavlink_connection))
        localiser = TruthLocaliser(trajectory, world.clock, daemon_cfg)
        with running_daemon(daemon_cfg, localiser) as daemon:
            assert world.wait_for_daemon(20.0), "the daemon's liveliness token never appeared"
            yield world, daemon, localiser, daemon_cfg


def flight(city: City, seconds: float, faults: Faults = Faults(), relaxed: bool = True, cfg: DaemonConfig | None = None) -> Flight:
    """Fly ``seconds`` of the ci mission with the in-process daemon and the truth double."""
    with _world_and_daemon(cfg or sitl_config(), city, faults, relaxed) as (world, daemon, localiser, daemon_cfg):
        record = world.fly(seconds)
        status = daemon.status()
    return Flight(record, status, localiser, daemon_cfg)
