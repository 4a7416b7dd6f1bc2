"""The tile-pack manifest (``manifest.json``): format, frames, sampling, layout, tiles and cells.

A tile pack is a directory::

    MAP/manifest.json                 this document
    MAP/cells/cell_<i>.safetensors    cell i's weights (see :mod:`.files`), one file per cell

One file per *cell* (not per tile): the cell is the unit of the field and of routing, its
file is byte-for-byte what :func:`~latitude_edge.maps.files.save_cell` writes for checkpoints,
a corrupt file spoils one cell's tile and nothing else, and re-packing with another tile size
leaves every weights file and hash unchanged. A tile is loaded by loading its cells' files.

``manifest.json`` (version 1)::

    format, version                 "latitude-edge-tile-pack", 1
    geo_reference                   GeoReference.to_dict()
    normalisation                   {"origin_drb": [3] metres, "pose_scale_factor": metres/unit}
    altitude_slab                   {"normalised_down": [top, ground] | null,
                                     "metric_down_drb_m": [top, ground] | null}   (derived)
    sampling                        SamplingConfig.to_dict() (normalised units)
    layout                          {"grid_dim", "boundary_margin", "cluster_2d"} (centroids per cell)
    tile_size_m                     side of the square tiles, metres
    appearance_names                what each appearance-embedding row stands for: an image stem,
                                    or a capture group when appearance_groups is not empty
    appearance_groups               {image stem: capture group} of the training images (optional;
                                    empty or absent: one row per image)
    tiles[]                         {"id", "index": [i_north, j_east], "bounds_ned_m", "cells", "bytes"}
    cells[]                         {"index", "tile", "centroid_normalised", "centroid_ned_m",
                                     "bounds_ned_m", "field", "appearance_count",
                                     "weights_file", "sha256", "bytes"}

``bounds_ned_m`` is ``{"north_m": [min, max], "east_m": [min, max]}`` (see :mod:`.tiling`);
``bytes`` counts the tensor bytes a loaded cell or tile holds in memory. The reader rebuilds the
derived entries (slab in metres, NED centroids, bounds, tile grouping) from the rest and
rejects a manifest whose tiles disagree with its cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from .description import MapDescription
from .files import MapFileError, read_versioned_json, write_json
from .tiling import Rect, assign_tiles, cell_bounds_ned, cell_centroids_ned, tile_bounds, tile_id

PACK_FORMAT = "latitude-edge-tile-pack"
PACK_VERSION = 1
MANIFEST_FILE = "manifest.json"


class TilePackError(MapFileError):
    """A tile pack is malformed, corrupt, incomplete, or a tile does not fit the memory budget."""


@dataclass(frozen=True)
class CellFile:
    """Where cell weights live in a pack: relative ``file``, its hex ``sha256``, tensor ``bytes``."""

    file: str
    sha256: str
    bytes: int


@dataclass(frozen=True)
class TilePackManifest:
    """A parsed manifest. ``description.geo`` is required (tiles are in local NED).

    ``tile_index`` (tile id -> ``(i_north, j_east)``) and ``tile_cells`` (tile id -> cell
    indices) are derived from the cell centroids and ``tile_size_m``.
    """

    description: MapDescription
    tile_size_m: float
    cell_files: list[CellFile]
    tile_index: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)
    tile_cells: dict[str, list[int]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.description.geo is None:
            raise ValueError("geo_reference: a tile pack needs a geo-reference")
        if len(self.cell_files) != self.description.cell_count:
            raise ValueError(f"cells: expected {self.description.cell_count} entries, got {len(self.cell_files)}")
        groups = assign_tiles(self.description, self.tile_size_m)
        object.__setattr__(self, "tile_index", {tile_id(k): k for k in groups})
        object.__setattr__(self, "tile_cells", {tile_id(k): v for k, v in groups.items()})

    @property
    def tile_ids(self) -> list[str]:
        """Every tile's id, sorted by tile index."""
        return list(self.tile_cells)

    def tile_bounds(self, tile: str) -> Rect:
        """NED square of ``tile``."""
        return tile_bounds(self.tile_index[tile], self.tile_size_m)

    def tile_bytes(self, tile: str) -> int:
        """Tensor bytes of all cells of ``tile``."""
        return sum(self.cell_files[c].bytes for c in self.tile_cells[tile])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the layout above)."""
        d = self.description
        tile_of = {c: t for t, cells in self.tile_cells.items() for c in cells}
        slab = d.sampling.altitude_range
        ned = cell_centroids_ned(d)
        bounds = cell_bounds_ned(d)
        return {
            "format": PACK_FORMAT,
            "version": PACK_VERSION,
            "geo_reference": d.geo.to_dict(),
            "normalisation": d.normalisation.to_dict(),
            "altitude_slab": {
                "normalised_down": None if slab is None else list(slab),
                "metric_down_drb_m": None if slab is None else [d.normalisation.altitude_to_metric(a) for a in slab],
            },
            "sampling": d.sampling.to_dict(),
            "layout": {k: v for k, v in d.layout.to_dict().items() if k != "centroids"},
            "tile_size_m": self.tile_size_m,
            "appearance_names": list(d.appearance_names),
            "appearance_groups": {k: d.appearance_groups[k] for k in sorted(d.appearance_groups)},
            "tiles": [
                {"id": t, "index": list(self.tile_index[t]), "bounds_ned_m": self.tile_bounds(t).to_dict(),
                 "cells": cells, "bytes": self.tile_bytes(t)}
                for t, cells in self.tile_cells.items()
            ],
            "cells": [
                {"index": i, "tile": tile_of[i], "centroid_normalised": d.layout.centroids[i].tolist(),
                 "centroid_ned_m": ned[i].tolist(), "bounds_ned_m": bounds[i].to_dict(), "field": d.fields[i].to_dict(),
                 "appearance_count": d.fields[i].appearance_count, "weights_file": f.file, "sha256": f.sha256, "bytes": f.bytes}
                for i, f in enumerate(self.cell_files)
            ],
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str) -> "TilePackManifest":
        """Parse and cross-check :meth:`to_dict` output; errors name ``source`` and the key."""
        cells = _key(doc, "cells", list, source)
        if not cells:
            raise TilePackError(f"{source}: key 'cells': expected at least one cell")
        layout = _key(doc, "layout", dict, source)
        cell_files, centroids, fields = [], [], []
        for i, cell in enumerate(cells):
            where = f"cells[{i}]"
            if not isinstance(cell, dict):
                raise TilePackError(f"{source}: key '{where}': expected an object")
            if _key(cell, "index", int, source, where) != i:
                raise TilePackError(f"{source}: key '{where}.index': expected {i} (cells are listed in index order)")
            centroids.append(_key(cell, "centroid_normalised", list, source, where))
            fields.append(_key(cell, "field", dict, source, where))
            count = _key(cell, "appearance_count", int, source, where)
            if count != fields[-1].get("appearance_count"):
                raise TilePackError(f"{source}: key '{where}.appearance_count': {count} disagrees with {where}.field")
            size = _key(cell, "bytes", int, source, where)
            if size <= 0:
                raise TilePackError(f"{source}: key '{where}.bytes': expected a positive integer, got {size}")
            file = _key(cell, "weights_file", str, source, where)
            if PurePosixPath(file).is_absolute() or ".." in PurePosixPath(file).parts:
                raise TilePackError(f"{source}: key '{where}.weights_file': expected a path inside the pack, got {file!r}")
            cell_files.append(CellFile(file, _key(cell, "sha256", str, source, where), size))
        tile_size = _key(doc, "tile_size_m", (int, float), source)
        try:
            description = MapDescription.from_dict({
                "normalisation": _key(doc, "normalisation", dict, source),
                "geo_reference": _key(doc, "geo_reference", dict, source),
                "sampling": _key(doc, "sampling", dict, source),
                "layout": {"centroids": centroids, "grid_dim": _key(layout, "grid_dim", list, source, "layout"),
                           "boundary_margin": _key(layout, "boundary_margin", (int, float), source, "layout"),
                           "cluster_2d": _key(layout, "cluster_2d", bool, source, "layout")},
                "fields": fields,
                "appearance_names": _key(doc, "appearance_names", list, source),
                "appearance_groups": doc.get("appearance_groups", {}),
            }, "manifest")
            manifest = cls(description, float(tile_size), cell_files)
        except TilePackError:
            raise
        except (TypeError, ValueError) as e:
            raise TilePackError(f"{source}: {e}") from None
        _check_tiles(_key(doc, "tiles", list, source), manifest, source)
        return manifest


def read_manifest(pack_dir: str | Path) -> TilePackManifest:
    """Read and check ``pack_dir/manifest.json`` (format, version, keys, tile grouping)."""
    path = Path(pack_dir) / MANIFEST_FILE
    return TilePackManifest.from_dict(_read(path), str(path))


def write_manifest(pack_dir: str | Path, manifest: TilePackManifest) -> None:
    """Write ``pack_dir/manifest.json`` atomically."""
    write_json(Path(pack_dir) / MANIFEST_FILE, manifest.to_dict())


def _read(path: Path) -> dict[str, Any]:
    try:
        return read_versioned_json(path, PACK_FORMAT, (PACK_VERSION,))
    except TilePackError:
        raise
    except MapFileError as e:
        raise TilePackError(str(e)) from None


def _key(d: dict[str, Any], key: str, kind: type | tuple[type, ...], source: str, where: str = "") -> Any:
    name = f"{where}.{key}" if where else key
    if key not in d:
        raise TilePackError(f"{source}: missing key '{name}'")
    value = d[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    wrong_bool = isinstance(value, bool) and bool not in kinds
    if wrong_bool or not isinstance(value, kinds) or (isinstance(value, float) and not math.isfinite(value)):
        raise TilePackError(f"{source}: key '{name}': expected {_kind_name(kinds)}, got {value!r:.80}")
    return value


def _kind_name(kinds: tuple[type, ...]) -> str:
    names = {int: "an integer", float: "a number", str: "a string", list: "a list", dict: "an object", bool: "a boolean"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _check_tiles(tiles: list[Any], manifest: TilePackManifest, source: str) -> None:
    listed = {}
    for i, tile in enumerate(tiles):
        if not isinstance(tile, dict):
            raise TilePackError(f"{source}: key 'tiles[{i}]': expected an object")
        listed[_key(tile, "id", str, source, f"tiles[{i}]")] = (
            tuple(_key(tile, "index", list, source, f"tiles[{i}]")), _key(tile, "cells", list, source, f"tiles[{i}]"))
    expected = {t: (manifest.tile_index[t], manifest.tile_cells[t]) for t in manifest.tile_ids}
    if listed != expected:
        raise TilePackError(
            f"{source}: key 'tiles': the listed tiles do not match the cell centroids and tile_size_m "
            f"(expected {{id: (index, cells)}} = {expected})"
        )
