"""Map checkpoints: a directory that training and the upstream importer write, and packing reads.

Layout (no pickle anywhere)::

    DIR/model.json                  {"format": "latitude-edge-map-checkpoint", "version": 1,
                                     "map": MapDescription.to_dict(),
                                     "cells": [{"file": "cells/cell_0.safetensors", "sha256": ...}, ...]}
    DIR/cells/cell_<i>.safetensors  cell i's state dict under upstream names (see :mod:`.files`)

Training may keep its own resume files beside these; this module reads and writes only the
two above. ``model.json`` is written last (atomically), so a directory with a ``model.json``
always names complete cell files.
"""

from __future__ import annotations

from pathlib import Path

from ..nerf.mega_nerf import MegaNeRF
from .description import MapDescription
from .files import MapFileError, load_cell, read_versioned_json, save_cell, write_json

CHECKPOINT_FORMAT = "latitude-edge-map-checkpoint"
CHECKPOINT_VERSION = 1
MODEL_FILE = "model.json"


def cell_file_name(index: int) -> str:
    """Relative path of cell ``index``'s weights inside a checkpoint or tile pack."""
    return f"cells/cell_{index}.safetensors"


def save_map_checkpoint(directory: str | Path, description: MapDescription, model: MegaNeRF) -> None:
    """Write ``model`` (cells in layout order) and its ``description`` to ``directory``."""
    directory = Path(directory)
    if len(model.cells) != description.cell_count:
        raise ValueError(f"model has {len(model.cells)} cells but the description lists {description.cell_count}")
    cells = []
    for i, field in enumerate(model.cells):
        name = cell_file_name(i)
        cells.append({"file": name, "sha256": save_cell(directory / name, field)})
    write_json(directory / MODEL_FILE, {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "map": description.to_dict(), "cells": cells,
    })


def load_map_checkpoint(directory: str | Path) -> tuple[MapDescription, MegaNeRF]:
    """Read a checkpoint written by :func:`save_map_checkpoint`; checks every cell's SHA-256.

    Returns the description and a :class:`MegaNeRF` (fp32, CPU, module in its default training
    mode, parameters trainable). Raises :class:`~latitude_edge.maps.files.MapFileError` naming
    the file and key that is missing or wrong.
    """
    directory = Path(directory)
    path = directory / MODEL_FILE
    document = read_versioned_json(path, CHECKPOINT_FORMAT, (CHECKPOINT_VERSION,))
    try:
        description = MapDescription.from_dict(document.get("map"), "map")
    except ValueError as e:
        raise MapFileError(f"{path}: {e}") from None
    cells = document.get("cells")
    if not isinstance(cells, list) or len(cells) != description.cell_count:
        raise MapFileError(f"{path}: key 'cells': expected a list of {description.cell_count} entries")
    fields = []
    for i, entry in enumerate(cells):
        if not (isinstance(entry, dict) and isinstance(entry.get("file"), str) and isinstance(entry.get("sha256"), str)):
            raise MapFileError(f"{path}: cells[{i}]: expected an object with string keys 'file' and 'sha256'")
        fields.append(load_cell(directory / entry["file"], description.fields[i], entry["sha256"]))
    return description, MegaNeRF(description.layout, fields)
