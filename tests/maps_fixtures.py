"""A tiny random-weight 2x2-cell map for the map-file tests (seeded, renders in milliseconds).

Geometry (metric DRB): origin_drb (-40, 5, -5) m, 100 m per normalised unit; centroids at
right 5 +- 25 m, back -5 +- 25 m; altitude slab between the planes down = -30 m and down = 0 m;
geo-reference with back = south, right = east, so the four cells sit in four 30 m tiles.
With ``grid=True`` every cell also has a small hash grid over its quarter of the map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.frames import GeoReference, Normalisation
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.config import CellLayout, FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF

TILE_SIZE_M = 30.0
IMAGE_NAMES = ["000000.jpg", "000001.jpg", "000002.jpg"]
#: Looking straight down (camera -z = DRB +x) from down = -100 m over the map centre.
C2W_DOWN = np.array([[0.0, 0.0, -1.0, -100.0], [1.0, 0.0, 0.0, 5.0], [0.0, -1.0, 0.0, -5.0]])
CAMERA = PinholeCamera(8, 6, 6.0, 6.0, 4.0, 3.0)


def tiny_description(grid: bool = False) -> MapDescription:
    """The map's description (see the module docstring)."""
    norm = Normalisation(np.array([-40.0, 5.0, -5.0]), 100.0)
    centroids = np.array([[0, -0.25, -0.25], [0, -0.25, 0.25], [0, 0.25, -0.25], [0, 0.25, 0.25]], np.float32)
    sampling = SamplingConfig(coarse_samples=8, fine_samples=8, near=0.01, far=2.0,
                              altitude_range=(norm.altitude_to_normalised(-30.0), norm.altitude_to_normalised(0.0)))
    field = FieldConfig(xyz_bands=2, dir_bands=1, layers=3, layer_dim=8, skip_layers=(2,), colour_dim=8,
                        appearance_dim=2, appearance_count=len(IMAGE_NAMES))
    fields = [field] * 4
    if grid:
        top, ground = sampling.altitude_range
        fields = [field.replace(grid_levels=2, grid_log2_table=6, grid_base_resolution=4, grid_finest_resolution=16,
                                grid_min=(top, c[1] - 0.3, c[2] - 0.3), grid_max=(ground, c[1] + 0.3, c[2] + 0.3))
                  for c in centroids]
    return MapDescription(norm, GeoReference(47.37, 8.54, 408.0), sampling, CellLayout(centroids, (2, 2)),
                          fields, IMAGE_NAMES)


def tiny_model(description: MapDescription, seed: int = 0) -> MegaNeRF:
    """Random cells for ``description``; sigma biased up so the slab is visibly dense, hash-grid
    tables drawn at unit scale so that they show in renders."""
    torch.manual_seed(seed)
    cells = [MegaNeRFField(f) for f in description.fields]
    with torch.no_grad():
        for cell in cells:
            cell.sigma.bias.add_(3.0)
            if cell.grid is not None:
                cell.grid.table.normal_()
    return MegaNeRF(description.layout, cells)


def make_checkpoint(directory: Path, grid: bool = False) -> tuple[MapDescription, MegaNeRF]:
    """Write the tiny map's checkpoint to ``directory``; returns what was written."""
    description = tiny_description(grid)
    model = tiny_model(description)
    save_map_checkpoint(directory, description, model)
    return description, model
