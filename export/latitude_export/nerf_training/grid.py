"""Cell centroids as upstream ``create_cluster_masks.py`` places them (upstream.md §1.2), and the
box each cell's hash grid covers."""

from __future__ import annotations

import numpy as np

from latitude_edge.nerf.config import CellLayout


def _grid_cells(camera_positions: np.ndarray, grid: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``(lo, width, G0, G1)``: the cameras' minimum corner (3,) and one grid cell's extent (3,)
    along the two horizontal axes (index 1 over G0 cells, index 2 over G1; index 0 is the spread)."""
    g0, g1 = (int(g) for g in grid)
    if g0 < 1 or g1 < 1:
        raise ValueError(f"grid: expected two positive integers, got {grid}")
    lo = camera_positions.min(0)
    return lo, (camera_positions.max(0) - lo) / np.array([1.0, g0, g1]), g0, g1


def grid_layout(camera_positions: np.ndarray, grid: tuple[int, int], boundary_margin: float = 1.15,
                cluster_2d: bool = False) -> CellLayout:
    """A (G0, G1) grid over the spread of ``camera_positions`` (P, 3) normalised DRB.

    centroid[i, j] = (0, min_y + (i + 1/2) range_y / G0, min_z + (j + 1/2) range_z / G1),
    row-major (i outer); the down coordinate is 0 as upstream, even without ``cluster_2d``.
    """
    lo, width, g0, g1 = _grid_cells(camera_positions, grid)
    centroids = [(0.0, lo[1] + (i + 0.5) * width[1], lo[2] + (j + 0.5) * width[2])
                 for i in range(g0) for j in range(g1)]
    return CellLayout(np.asarray(centroids, np.float32), (g0, g1), boundary_margin, cluster_2d)


def cell_boxes(camera_positions: np.ndarray, grid: tuple[int, int], altitude_range: tuple[float, float],
               pad: float = 0.2) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """Per cell of :func:`grid_layout`'s grid, the box ``(min, max)`` (normalised DRB) its hash
    grid covers: the altitude slab ``[top, ground]`` down, and horizontally the cell's share of
    the cameras' spread widened by ``pad`` of a cell's width on each side (the boundary blending
    and the ground seen past the outermost cameras); row-major like the centroids."""
    lo, width, g0, g1 = _grid_cells(camera_positions, grid)
    boxes = []
    for i in range(g0):
        for j in range(g1):
            a = lo[1] + np.array([i - pad, i + 1 + pad]) * width[1]
            b = lo[2] + np.array([j - pad, j + 1 + pad]) * width[2]
            boxes.append(((float(altitude_range[0]), float(a[0]), float(b[0])),
                          (float(altitude_range[1]), float(a[1]), float(b[1]))))
    return boxes
