"""Which cell answers for a point: upstream ``MegaNeRF.forward`` routing (upstream.md §3, §6.17, §9.7).

Distances are Euclidean in normalised DRB between the point and each centroid, over all three
axes, or only (right, back) when ``cluster_2d``. Centroids keep their stored down coordinate (0
upstream), so without ``cluster_2d`` a point's altitude adds the same term to every distance:
this does not change the nearest cell but does change the margin test and the blend weights.
With ``boundary_margin > 1`` weights are ``1 / (d + 1e-8)``, zeroed where
``d > margin * d_min`` and normalised to sum to 1; with ``boundary_margin == 1`` they are the
one-hot nearest cell.
"""

from __future__ import annotations

from typing import Sequence

import torch

from .config import CellLayout

_DISTANCE_EPS = 1e-8


def routing_weights(xyz: torch.Tensor, layout: CellLayout, cells: Sequence[int] | None = None) -> torch.Tensor:
    """Blend weights (N, C) of the C = ``layout.cell_count`` cells for points ``xyz`` (N, 3).

    ``cells``: optional subset of cell indices; routing then only considers those cells (the
    nearest *among them*) and every other column is 0. Rows sum to 1. Differentiable w.r.t.
    ``xyz`` (the margin mask is piecewise constant).
    """
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise ValueError(f"routing_weights: expected xyz of shape (N, 3), got {tuple(xyz.shape)}")
    subset = check_cells(cells, layout.cell_count)
    centroids = torch.as_tensor(layout.centroids[subset], dtype=xyz.dtype, device=xyz.device)
    start = 1 if layout.cluster_2d else 0
    d = torch.cdist(xyz[:, start:3], centroids[:, start:], compute_mode="donot_use_mm_for_euclid_dist")
    if layout.boundary_margin > 1:
        inverse = 1 / (d + _DISTANCE_EPS)
        inverse = torch.where(d > layout.boundary_margin * d.min(1, keepdim=True).values, 0.0, inverse)
        w = inverse / inverse.sum(1, keepdim=True)
    else:
        w = torch.zeros_like(d).scatter_(1, d.argmin(1, keepdim=True), 1.0)
    if len(subset) == layout.cell_count:
        return w
    full = torch.zeros(xyz.shape[0], layout.cell_count, dtype=w.dtype, device=w.device)
    return full.index_copy(1, torch.as_tensor(subset, device=w.device), w)


def check_cells(cells: Sequence[int] | None, cell_count: int) -> list[int]:
    """``cells`` as a sorted list of distinct valid indices (all cells when ``None``)."""
    if cells is None:
        return list(range(cell_count))
    subset = sorted({int(c) for c in cells})
    if not subset or subset[0] < 0 or subset[-1] >= cell_count:
        raise ValueError(f"cells: expected a non-empty subset of 0..{cell_count - 1}, got {list(cells)}")
    return subset
