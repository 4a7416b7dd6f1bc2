"""The cells read from an upstream model file, before they are interpreted (:class:`UpstreamCells`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class UpstreamCells:
    """Per-cell NeRF state dicts plus what the file says about the layout.

    ``foreground[i]`` / ``background[i]``: cell i's state dict under upstream ``NeRF`` keys
    (``xyz_encodings.0.0.weight``, ..., LATITUDE's ``embedding_xyz.progress``), in centroid
    order; ``cell_names[i]`` names cell i in messages (``<file>: sub_module_3``).
    ``centroids`` (C, 3) normalised DRB, ``grid_dim``, ``cluster_2d``, ``need_viewdir``,
    ``need_appearance_embedding``: the container's attributes, ``None`` when the file has none
    (raw checkpoints). ``freq_bands``: the encodings' ``freq_bands`` attributes by module path
    (``sub_module_0.embedding_xyz``). ``placeholder_layout``: the one-cell layout of
    ``convert_to_container.py`` (zero centroid, ``max_position`` ones), not real bounds.
    """

    source: str
    foreground: list[dict[str, torch.Tensor]]
    cell_names: list[str]
    background: list[dict[str, torch.Tensor]] = field(default_factory=list)
    centroids: np.ndarray | None = None
    grid_dim: tuple[int, int] | None = None
    cluster_2d: bool | None = None
    need_viewdir: bool | None = None
    need_appearance_embedding: bool | None = None
    freq_bands: dict[str, torch.Tensor] = field(default_factory=dict)
    placeholder_layout: bool = False

    @property
    def cell_count(self) -> int:
        """Number of foreground cells."""
        return len(self.foreground)
