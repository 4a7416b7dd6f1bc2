"""The Mega-NeRF map as the :class:`~.augmentation.ViewRenderer` of regressor augmentation.

Every cell of a Mega-NeRF has its own appearance table (``embedding_a``, rows = the map's
``image_names``), while :meth:`MapRenderer.render_image` takes one float vector for all cells.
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


def check_appearance_rows(image_names: Sequence[str], records: Sequence[ImageRecord], where: str) -> None:
    """Check that each record's ``appearance_index`` names the same image in the map
    (``image_names``, matched by file stem); raise ``ValueError`` naming ``where`` otherwise."""
    for r in records:
        k = r.appearance_index
        if k is None or not 0 <= k < len(image_names) or PurePath(image_names[k]).stem != r.name:
            got = image_names[k] if k is not None and 0 <= k < len(image_names) else "nothing"
            raise ValueError(f"{where}: appearance row {k} of training image {r.name!r} is {got!r} in the map; "
                             "the map was not trained on this dataset")
