"""``[localiser] factory = "latitude_edge.pipeline:build_localiser"``: the pipeline from the daemon config."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from ..config import DaemonConfig
from ..daemon.eventlog import EventLog
from ..frames import GeoReference
from ..maps.tile_pack import TileStore
from ..nerf.precision import native_bfloat16
from ..geometry import euler321_to_matrix
from ..prior import PosePrior, PriorEstimate
from ..tracking import MotionModel
from .localiser import PipelineLocaliser
from .map_view import MapView
from .options import WHERE, PipelineOptions, parse_options


def config_dir(cfg: DaemonConfig) -> Path:
    """Where relative option paths resolve from: the config file's directory (else the cwd)."""
    source = Path(cfg.source)
    return source.resolve().parent if source.is_file() else Path.cwd()


def _check_geo(ours: GeoReference, pack: GeoReference, pack_dir: Path) -> None:
    same = (abs(ours.latitude_deg - pack.latitude_deg) <= 1e-7 and abs(ours.longitude_deg - pack.longitude_deg) <= 1e-7
            and abs(ours.altitude_m - pack.altitude_m) <= 1e-3 and np.allclose(ours.r_ned_drb, pack.r_ned_drb, atol=1e-9))
    if not same:
        raise ValueError(f"[geo_reference]: differs from the geo_reference of the tile pack {pack_dir / 'manifest.json'} "
                         f"({pack.to_dict()}); the poses sent to the autopilot would be wrong")


def _check_appearance(options: PipelineOptions, store: TileStore) -> None:
    if isinstance(options.keyframe_appearance, int):
        rows = min(f.appearance_count for f in store.description.fields)
        if options.keyframe_appearance >= rows:
            raise ValueError(f"{WHERE} keyframe_appearance: the map's cells have {rows} appearance rows, "
                             f"got index {options.keyframe_appearance}")


class LaunchPrior:
    """The launch point as a pose prior (``[localiser.options.launch]``): the camera of a level
    vehicle at ``position_ned_m`` with heading ``yaw_deg``, through ``[mount]``; metric DRB."""

    def __init__(self, launch: tuple[tuple[float, float, float], float], geo: GeoReference, r_body_camera: np.ndarray,
                 t_body_camera_m: np.ndarray) -> None:
        position, yaw_deg = launch
        r_ned_body = euler321_to_matrix(torch.tensor([0.0, 0.0, np.radians(yaw_deg)], dtype=torch.float64)).numpy()
        r = geo.r_ned_drb.T @ r_ned_body @ r_body_camera
        t = geo.r_ned_drb.T @ (np.asarray(position, dtype=np.float64) + r_ned_body @ t_body_camera_m)
        self._c2w = np.concatenate([r, t[:, None]], 1)

    def predict(self, rgb: np.ndarray) -> PriorEstimate:
        """The launch pose, whatever the image (``quaternion_wxyz`` unused by the pipeline: identity)."""
        return PriorEstimate(self._c2w[:, 3].copy(), np.array([1.0, 0.0, 0.0, 0.0]), self._c2w.copy())


def build_localiser(cfg: DaemonConfig) -> PipelineLocaliser:
    """Validate ``[localiser.options]``, open the tile pack and the regressor, set the torch
    thread count (process-wide) and build the pipeline. Raises ``ValueError`` naming the config
    file and the key (a ``TilePackError`` / ``PriorContractError`` naming the file)."""
    try:
        options = parse_options(cfg.localiser.options, config_dir(cfg))
        store = TileStore(options.map_dir, options.tile_cache_bytes)
        _check_geo(cfg.geo_reference.to_geo_reference(), store.description.geo, options.map_dir)
        _check_appearance(options, store)
        prior = PosePrior(options.regressor, threads=options.prior_threads)
    except ValueError as e:
        raise ValueError(f"{cfg.source}: {e}") from None
    torch.set_num_threads(options.torch_threads)
    refine = options.refine
    view = MapView(store, options.max_footprint_m, options.keyframe_samples or (refine.coarse_samples, refine.fine_samples))
    geo = cfg.geo_reference.to_geo_reference()
    r_body_camera = np.asarray(cfg.mount.r_body_camera, dtype=np.float64)
    motion = MotionModel(geo.r_ned_drb, r_body_camera)
    launch = None if options.launch is None else LaunchPrior(options.launch, geo, r_body_camera,
                                                             np.asarray(cfg.mount.t_body_camera_m, dtype=np.float64))
    events = EventLog(rate_limit_s=cfg.daemon.log_rate_limit_s)
    events.event(logging.INFO, "keyframe_precision", precision=options.tracker.keyframe.precision,
                 native_bfloat16=native_bfloat16())
    return PipelineLocaliser(options, view, prior, cfg.gate, motion, events, launch)
