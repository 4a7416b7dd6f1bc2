"""Upstream ``coordinates.pt`` and ``params.pt`` (``docs/upstream.md`` §1.2, §2.2), read with
``torch.load(weights_only=True)`` only.

``coordinates.pt``: ``origin_drb`` float32 (3) metres (DRB), ``pose_scale_factor`` float
(metres per normalised unit). ``params.pt`` (``create_cluster_masks.py``): the same two, plus
``centroids`` (G0*G1, 3) normalised DRB (first coordinate 0), ``grid_dim`` ``[G0, G1]``,
``cluster_2d``, ``near``/``far`` (normalised floats), ``ray_altitude_range`` (two 0-d tensors,
normalised) and ``min_position``/``max_position`` (3).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latitude_edge.dataset import DatasetError
from latitude_edge.dataset.metadata import finite_array, parse_coordinates
from latitude_edge.dataset.torch_files import load_pt
from latitude_edge.frames import Normalisation

from .errors import UpstreamImportError

PARAMS_KEYS = ("origin_drb", "pose_scale_factor", "centroids", "grid_dim", "cluster_2d")


@dataclass(frozen=True)
class ClusterParams:
    """``params.pt``: ``normalisation``; ``centroids`` (C, 3) float64 normalised DRB; ``grid_dim``;
    ``cluster_2d``; ``near``/``far`` normalised and ``altitude_range`` normalised ``(top, ground)``,
    each ``None`` when the file has none."""

    path: Path
    normalisation: Normalisation
    centroids: np.ndarray
    grid_dim: tuple[int, int]
    cluster_2d: bool
    near: float | None
    far: float | None
    altitude_range: tuple[float, float] | None


def read_coordinates(path: Path) -> Normalisation:
    """The dataset's ``coordinates.pt`` -> :class:`Normalisation`; errors name the file and key."""
    try:
        return parse_coordinates(load_pt(Path(path), str(path)), str(path))
    except DatasetError as e:
        raise UpstreamImportError(str(e)) from None


def read_params(path: Path) -> ClusterParams:
    """The cluster parameters ``params.pt``; errors name the file and the missing or bad key."""
    path = Path(path)
    where = str(path)
    try:
        d = load_pt(path, where)
        if not isinstance(d, dict):
            raise UpstreamImportError(f"{where}: expected a dict with keys {list(PARAMS_KEYS)}, got {type(d).__name__}")
        missing = [k for k in PARAMS_KEYS if k not in d]
        if missing:
            raise UpstreamImportError(f"{where}: missing key(s) {missing} (create_cluster_masks.py writes {list(PARAMS_KEYS)})")
        normalisation = parse_coordinates(d, where)
    except DatasetError as e:
        raise UpstreamImportError(str(e)) from None
    centroids = _numbers(d["centroids"], where, "centroids")
    if centroids.ndim != 2 or centroids.shape[1] != 3:
        raise UpstreamImportError(f"{where}: key 'centroids': expected shape (C, 3), got {centroids.shape}")
    grid = _numbers(d["grid_dim"], where, "grid_dim").reshape(-1)
    if grid.shape != (2,) or not np.all(grid == np.round(grid)) or np.any(grid < 1):
        raise UpstreamImportError(f"{where}: key 'grid_dim': expected two positive integers [G0, G1], got {grid.tolist()}")
    grid_dim = (int(grid[0]), int(grid[1]))
    if grid_dim[0] * grid_dim[1] != centroids.shape[0]:
        raise UpstreamImportError(f"{where}: key 'grid_dim' {list(grid_dim)} does not match the {centroids.shape[0]} centroids")
    cluster_2d = d["cluster_2d"]
    if isinstance(cluster_2d, torch.Tensor) and cluster_2d.numel() == 1:
        cluster_2d = bool(cluster_2d.item())
    if not isinstance(cluster_2d, bool):
        raise UpstreamImportError(f"{where}: key 'cluster_2d': expected a bool, got {cluster_2d!r}")
    altitude = d.get("ray_altitude_range")
    if altitude is not None:
        values = _numbers(altitude, where, "ray_altitude_range").reshape(-1)
        if values.shape != (2,):
            raise UpstreamImportError(f"{where}: key 'ray_altitude_range': expected two numbers [top, ground], got {values.tolist()}")
        altitude = (float(values[0]), float(values[1]))
    return ClusterParams(path, normalisation, centroids, grid_dim, cluster_2d,
                         _optional_float(d, "near", where), _optional_float(d, "far", where), altitude)


def _numbers(value: Any, where: str, key: str) -> np.ndarray:
    return finite_array(value, where, key, UpstreamImportError)


def _optional_float(d: dict, key: str, where: str) -> float | None:
    if d.get(key) is None:
        return None
    values = _numbers(d[key], where, key).reshape(-1)
    if values.shape != (1,):
        raise UpstreamImportError(f"{where}: key {key!r}: expected one number, got {values.tolist()}")
    return float(values[0])
