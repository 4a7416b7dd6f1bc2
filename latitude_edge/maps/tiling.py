"""Square geographic tiles over a map's cells, in the map's local NED frame (metres).

A cell's position is its layout centroid (normalised DRB) taken to metric DRB with the map's
:class:`~latitude_edge.frames.Normalisation` and to local NED with its
:class:`~latitude_edge.frames.GeoReference`. The cell belongs to tile
``(floor(north / size), floor(east / size))``, named ``"n<i>_e<j>"``; the tile covers
``north in [i*size, (i+1)*size)``, ``east in [j*size, (j+1)*size)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .description import MapDescription


@dataclass(frozen=True)
class Rect:
    """A horizontal north/east rectangle in local NED metres: ``[north_min, north_max] x [east_min, east_max]``."""

    north_min: float
    north_max: float
    east_min: float
    east_max: float

    def distance_m(self, north: float, east: float) -> float:
        """Horizontal distance (metres) from ``(north, east)`` to the rectangle (0 inside)."""
        dn = max(self.north_min - north, 0.0, north - self.north_max)
        de = max(self.east_min - east, 0.0, east - self.east_max)
        return math.hypot(dn, de)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready form ``{"north_m": [min, max], "east_m": [min, max]}``."""
        return {"north_m": [self.north_min, self.north_max], "east_m": [self.east_min, self.east_max]}


def tile_id(index: tuple[int, int]) -> str:
    """Name of tile ``(i_north, j_east)``, e.g. ``"n0_e-1"``."""
    return f"n{index[0]}_e{index[1]}"


def tile_bounds(index: tuple[int, int], size_m: float) -> Rect:
    """The square covered by tile ``index`` with side ``size_m`` metres."""
    i, j = index
    return Rect(i * size_m, (i + 1) * size_m, j * size_m, (j + 1) * size_m)


def tile_index(north_m: float, east_m: float, size_m: float) -> tuple[int, int]:
    """The tile ``(floor(north / size), floor(east / size))`` containing a NED position."""
    return math.floor(north_m / size_m), math.floor(east_m / size_m)


def _geo(description: MapDescription):
    if description.geo is None:
        raise ValueError("map has no geo-reference: tiles are defined in local NED, so one is needed")
    return description.geo


def cell_centroids_ned(description: MapDescription) -> np.ndarray:
    """Cell centroids in local NED metres, (C, 3) float64."""
    metric = description.normalisation.points_to_metric(description.layout.centroids.astype(np.float64))
    return _geo(description).points_drb_to_ned(metric)


def _half_pitch(values: np.ndarray) -> float | None:
    distinct = np.unique(values)
    return float(np.min(np.diff(distinct))) / 2 if distinct.size > 1 else None


def cell_bounds_ned(description: MapDescription) -> list[Rect]:
    """Each cell's grid rectangle, as a NED north/east bounding box (metres).

    The rectangle is centred on the centroid with half the grid pitch along the right and back
    DRB axes (upstream centroids are the centres of equal cells over the camera box, so this
    recovers those cells); an axis with a single centroid value borrows the other axis' pitch,
    and a one-cell map gets a zero-size rectangle. With ``boundary_margin > 1`` a cell is also
    blended in a little beyond its rectangle.
    """
    c = description.layout.centroids.astype(np.float64)
    hy, hz = _half_pitch(c[:, 1]), _half_pitch(c[:, 2])
    fallback = next((h for h in (hy, hz) if h is not None), 0.0)
    hy, hz = (fallback if h is None else h for h in (hy, hz))
    corners = np.array([[0.0, sy * hy, sz * hz] for sy in (-1, 1) for sz in (-1, 1)])
    geo = _geo(description)
    rects = []
    for centroid in c:
        ned = geo.points_drb_to_ned(description.normalisation.points_to_metric(centroid + corners))
        rects.append(Rect(float(ned[:, 0].min()), float(ned[:, 0].max()), float(ned[:, 1].min()), float(ned[:, 1].max())))
    return rects


def assign_tiles(description: MapDescription, size_m: float) -> dict[tuple[int, int], list[int]]:
    """Group cells by tile: ``{tile index: [cell indices ascending]}``, tiles sorted by index."""
    if not (math.isfinite(size_m) and size_m > 0):
        raise ValueError(f"tile size: expected a positive number of metres, got {size_m!r}")
    groups: dict[tuple[int, int], list[int]] = {}
    for cell, (north, east, _down) in enumerate(cell_centroids_ned(description)):
        groups.setdefault(tile_index(float(north), float(east), size_m), []).append(cell)
    return dict(sorted(groups.items()))
