"""Tile packing: a map checkpoint -> a tile pack (``manifest.json`` + one safetensors file per cell).

Cells are grouped into square tiles of ``tile_size_m`` metres in the map's local NED frame
(:mod:`latitude_edge.maps.tiling`); the pack format is described in
:mod:`latitude_edge.maps.manifest`. Every cell is loaded (hash- and shape-checked) from the
checkpoint and written again with :func:`~latitude_edge.maps.files.save_cell`, so the pack's
files are exactly what the onboard reader expects; the manifest is written last.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from latitude_edge.frames import GeoReference
from latitude_edge.maps.checkpoint import cell_file_name, load_map_checkpoint
from latitude_edge.maps.files import save_cell, state_bytes
from latitude_edge.maps.manifest import CellFile, TilePackManifest, write_manifest
from latitude_edge.maps.tiling import assign_tiles


def pack_checkpoint(checkpoint_dir: str | Path, out_dir: str | Path, tile_size_m: float,
                    geo: GeoReference | None = None, progress: bool = True) -> TilePackManifest:
    """Pack the checkpoint at ``checkpoint_dir`` into a new tile pack at ``out_dir``.

    ``geo`` replaces the checkpoint's geo-reference (required when the checkpoint has none);
    ``tile_size_m`` is the tile side in metres. ``out_dir`` must not exist or be empty.
    Raises ``ValueError`` (a :class:`~latitude_edge.maps.files.MapFileError` for bad checkpoint
    files) naming what is wrong. Prints one progress line per cell on stderr when ``progress``.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out}: the output must be a new or empty directory")
    description, model = load_map_checkpoint(checkpoint_dir)
    if geo is not None:
        description = dataclasses.replace(description, geo=geo)
    if description.geo is None:
        raise ValueError(f"{checkpoint_dir}: the map has no geo-reference; give one (tiles are laid out in local NED)")
    assign_tiles(description, tile_size_m)  # checks the tile size before anything is written
    files = []
    for i, field in enumerate(model.cells):
        name = cell_file_name(i)
        files.append(CellFile(name, save_cell(out / name, field), state_bytes(field)))
        if progress:
            print(f"\rpack: cell {i + 1}/{description.cell_count}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    manifest = TilePackManifest(description, float(tile_size_m), files)
    write_manifest(out, manifest)
    return manifest
