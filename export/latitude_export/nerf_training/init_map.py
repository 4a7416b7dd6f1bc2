"""Starting map training from an existing map instead of a fresh initialisation.

A fine-tune keeps the map's description (normalisation, geo reference, sampling, cell layout,
field architectures, appearance rows) and trains its cells' weights further, e.g. with
``--band-truncation`` so that a full-bandwidth map (ours, or one imported from upstream) also
renders usable images under TDLF's truncated masks. The map must belong to the dataset: the
same normalisation and the same appearance rows (image names), else the rays would land
elsewhere in the field and the embeddings would index other images.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from latitude_edge.dataset import Dataset
from latitude_edge.maps.checkpoint import MODEL_FILE, load_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.manifest import MANIFEST_FILE
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF


@functools.lru_cache(maxsize=1)
def load_init_map(path: Path) -> tuple[MapDescription, MegaNeRF]:
    """The map at ``path``: a map checkpoint (``model.json``, as ``train-nerf`` writes) or a tile
    pack (``manifest.json``); every cell's SHA-256 is checked. Raises ``ValueError`` naming the path.
    Cached: a process that trains several cells reads the map once (callers copy, never modify it)."""
    if (path / MODEL_FILE).is_file():
        return load_map_checkpoint(path)
    if (path / MANIFEST_FILE).is_file():
        description, renderer = load_map(path)
        return description, renderer.model
    raise ValueError(f"{path}: neither a map checkpoint ({MODEL_FILE}) nor a tile pack ({MANIFEST_FILE})")


def check_map_fits(description: MapDescription, dataset: Dataset, path: Path) -> None:
    """Raise ``ValueError`` naming ``path`` unless the map at ``path`` (its ``description``) was
    built for ``dataset``: same normalisation, and the dataset's appearance rows (images or capture
    groups, see :func:`~latitude_edge.dataset.load_dataset`) as its own."""
    norm, ours = description.normalisation, dataset.normalisation
    if not (np.allclose(norm.origin_drb, ours.origin_drb, rtol=0, atol=1e-6)
            and abs(norm.pose_scale_factor - ours.pose_scale_factor) <= 1e-9 * ours.pose_scale_factor):
        raise ValueError(f"{path}: the map's normalisation (origin {list(norm.origin_drb)}, scale {norm.pose_scale_factor}) "
                         f"is not the dataset's (origin {list(ours.origin_drb)}, scale {ours.pose_scale_factor})")
    names = list(dataset.appearance_names)
    if names != description.appearance_names:
        first = next((k for k, (a, b) in enumerate(zip(names, description.appearance_names)) if a != b),
                     min(len(names), len(description.appearance_names)))
        raise ValueError(f"{path}: the map's {len(description.appearance_names)} appearance rows are not the dataset's "
                         f"{len(names)} (they first differ at row {first})")
    if dict(dataset.appearance_groups) != description.appearance_groups:
        raise ValueError(f"{path}: the map's appearance groups are not the dataset's (load it with the map's appearance_groups)")


def init_cell(path: Path, description: MapDescription, c: int) -> MegaNeRFField:
    """Cell ``c`` of the map at ``path`` as a fresh trainable field of ``description.fields[c]``."""
    _, model = load_init_map(path)
    field = MegaNeRFField(description.fields[c])
    field.load_state_dict(model.cells[c].state_dict())
    return field
