"""The Mega-NeRF map model: one :class:`MegaNeRFField` per cell, blended by routing weights."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .config import CellLayout
from .field import MegaNeRFField
from .routing import routing_weights

#: Points per MLP call (CPU throughput peaks at 2^12-2^14, machine-notes.md).
DEFAULT_CHUNK = 1 << 14


class MegaNeRF(nn.Module):
    """Cells ``self.cells[i]`` (centroid ``layout.centroids[i]``) over normalised DRB space.

    Colour and density are blended *after* activation, ``sum_i w_i out_i`` with
    :func:`routing_weights`, as upstream; a cell runs only on the points it has weight for.
    """

    def __init__(self, layout: CellLayout, cells: Sequence[MegaNeRFField]) -> None:
        super().__init__()
        if len(cells) != layout.cell_count:
            raise ValueError(f"MegaNeRF: layout has {layout.cell_count} centroids but {len(cells)} cells were given")
        self.layout = layout
        self.cells = nn.ModuleList(cells)

    def forward(self, xyz: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                xyz_band_weights: torch.Tensor | None = None, dir_band_weights: torch.Tensor | None = None,
                cells: Sequence[int] | None = None, sigma_noise: bool = False,
                chunk: int = DEFAULT_CHUNK) -> tuple[torch.Tensor, torch.Tensor]:
        """Blended ``rgb`` (N, 3) in [0, 1] and ``sigma`` (N,) at ``xyz`` (N, 3) normalised DRB.

        ``dirs`` (N, 3) unit; ``appearance`` as :meth:`MegaNeRFField.appearance_vectors` (one per
        point or one shared): an index selects each cell's own ``embedding_a`` row, a float
        vector is fed as-is to every cell. ``cells`` restricts routing to a subset; each cell's
        MLP is called on at most ``chunk`` points at a time.
        """
        n = xyz.shape[0]
        weights = routing_weights(xyz, self.layout, cells)
        rgb = xyz.new_zeros(n, 3)
        sigma = xyz.new_zeros(n)
        per_point = _per_point(appearance, n)
        for c in torch.nonzero(weights.gt(0).any(0)).flatten().tolist():
            w = weights[:, c]
            idx = torch.nonzero(w > 0).flatten()
            if idx.numel() == n:  # the cell covers every point: no gather / scatter
                cell_rgb, cell_sigma = self._run_cell(c, xyz, dirs, appearance, xyz_band_weights, dir_band_weights,
                                                      sigma_noise, chunk)
                rgb = rgb + w[:, None] * cell_rgb
                sigma = sigma + w * cell_sigma
                continue
            app = appearance.index_select(0, idx) if per_point else appearance
            cell_rgb, cell_sigma = self._run_cell(c, xyz.index_select(0, idx), dirs.index_select(0, idx), app,
                                                  xyz_band_weights, dir_band_weights, sigma_noise, chunk)
            w = w.index_select(0, idx)
            rgb = rgb.index_add(0, idx, w[:, None] * cell_rgb)
            sigma = sigma.index_add(0, idx, w * cell_sigma)
        return rgb, sigma

    def _run_cell(self, c: int, xyz: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                  xyz_band_weights: torch.Tensor | None, dir_band_weights: torch.Tensor | None,
                  sigma_noise: bool, chunk: int) -> tuple[torch.Tensor, torch.Tensor]:
        field = self.cells[c]
        n = xyz.shape[0]
        per_point = _per_point(appearance, n)
        outputs = [
            field(xyz[s:s + chunk], dirs[s:s + chunk], appearance[s:s + chunk] if per_point else appearance,
                  xyz_band_weights, dir_band_weights, sigma_noise)
            for s in range(0, n, chunk)
        ]
        # Under a bfloat16 field precision the layers answer in bfloat16: blend in the points' dtype.
        if len(outputs) == 1:
            return outputs[0][0].to(xyz.dtype), outputs[0][1].to(xyz.dtype)
        return torch.cat([o[0] for o in outputs]).to(xyz.dtype), torch.cat([o[1] for o in outputs]).to(xyz.dtype)


def _per_point(appearance: torch.Tensor, n: int) -> bool:
    """Whether ``appearance`` holds one entry per point ((N,) indices / (N, D) vectors) or one shared."""
    return appearance.ndim == (2 if appearance.is_floating_point() else 1) and appearance.shape[0] == n
