"""The Mega-NeRF map as the :class:`~.augmentation.ViewRenderer` of regressor augmentation.

Every cell of a Mega-NeRF has its own appearance table (``embedding_a``, rows = the map's
``appearance_names``), while :meth:`MapRenderer.render_image` takes one float vector for all cells.
The interpolated vector ``(1 - w) E[i] + w E[j]`` is therefore built from the table of the cell
nearest (horizontally) to the view's position; at cell boundaries the neighbouring cells see
that cell's vector. Maps without appearance (``appearance_dim == 0``) get row ``i``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import PurePath

import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset.reader import ImageRecord
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.renderer import MapRenderer

from .augmentation import mix_appearance


class MapViewRenderer:
    """Renders augmentation views with a loaded map (``latitude_edge.maps.tile_pack.load_map``)."""

    def __init__(self, renderer: MapRenderer) -> None:
        self.renderer = renderer

    def __call__(self, camera: PinholeCamera, c2w_metric: np.ndarray, rows: tuple[int, int], weight: float) -> np.ndarray:
        """float32 (H, W, 3) RGB in [0, 1] at ``c2w_metric`` (3, 4) metric DRB."""
        cell = self.renderer.model.cells[self.renderer.cells_near(c2w_metric[:, 3], 0.0)[0]]
        if cell.config.appearance_dim == 0:
            appearance: int | torch.Tensor = rows[0]
        else:
            table = cell.embedding_a.weight.detach()
            appearance = mix_appearance(table, torch.tensor([rows]), torch.tensor([weight]))[0]
        rgb, _ = self.renderer.render_image(camera, torch.as_tensor(c2w_metric, dtype=torch.float64), appearance)
        return rgb


def check_appearance_rows(description: MapDescription, records: Sequence[ImageRecord], where: str) -> None:
    """Check that each record's ``appearance_index`` is its row in the map: the row named after the
    image (by file stem) or, in a map with ``appearance_groups``, after the image's capture group
    (load the dataset with the map's groups); raise ``ValueError`` naming ``where`` otherwise."""
    names, groups = description.appearance_names, description.appearance_groups
    for r in records:
        k = r.appearance_index
        row = None if k is None or not 0 <= k < len(names) else names[k] if groups else PurePath(names[k]).stem
        expected = groups.get(r.name) if groups else r.name
        if row is None or row != expected:
            what = f"capture group {expected!r}" if groups else "the image"
            raise ValueError(f"{where}: appearance row {k} of training image {r.name!r} ({what}) is "
                             f"{'nothing' if row is None else repr(names[k])} in the map; the map was not trained on this dataset")
