"""Onboard tile-pack reader: loads only the tiles asked for, within a memory budget (LRU).

:class:`TileStore` opens a pack (see :mod:`.manifest`), checks its format and version, and
loads a tile's cells lazily, checking each weights file's SHA-256 as it is read. Loaded cells
are frozen (eval mode, ``requires_grad`` off). Tiles are evicted least-recently-used first so
that the tensor bytes held stay within ``memory_budget_bytes``. A tile that fails to load is
remembered and reported (the pack does not change in flight) without affecting other tiles.

:func:`load_map` is the tools' entry: the whole map (or some tiles) as a
:class:`~latitude_edge.nerf.renderer.MapRenderer`.
"""

from __future__ import annotations

import math
import sys
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..nerf.field import MegaNeRFField
from ..nerf.mega_nerf import MegaNeRF
from ..nerf.renderer import MapRenderer
from .description import MapDescription
from .files import MapFileError, load_cell, state_bytes
from .manifest import MANIFEST_FILE, TilePackError, read_manifest


@dataclass(frozen=True)
class CacheStats:
    """Tile-cache use for the daemon's status.

    ``bytes_used``/``budget_bytes``: tensor bytes held / allowed; ``tiles_loaded``: least
    recently used first; ``hits``/``misses``: tile requests served from memory / needing a
    load (failed loads included); ``evictions``: tiles dropped for room; ``failed_tiles``:
    tile id -> error message.
    """

    budget_bytes: int
    bytes_used: int
    tiles_loaded: list[str]
    hits: int
    misses: int
    evictions: int
    failed_tiles: dict[str, str]

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return asdict(self)


class TileStore:
    """Lazy, hash-checked, memory-bounded access to the tiles of the pack at ``pack_dir``.

    Raises :class:`TilePackError` (naming the file and key) when the manifest is missing,
    malformed, or of an unknown format or version.
    """

    def __init__(self, pack_dir: str | Path, memory_budget_bytes: int) -> None:
        if isinstance(memory_budget_bytes, bool) or not isinstance(memory_budget_bytes, (int, np.integer)) or memory_budget_bytes <= 0:
            raise ValueError(f"memory_budget_bytes: expected a positive integer, got {memory_budget_bytes!r}")
        self.pack_dir = Path(pack_dir)
        self.manifest = read_manifest(self.pack_dir)
        self.budget_bytes = int(memory_budget_bytes)
        self._loaded: OrderedDict[str, dict[int, MegaNeRFField]] = OrderedDict()
        self._failed: dict[str, str] = {}
        self._hits = self._misses = self._evictions = 0
        self._lock = threading.RLock()

    @property
    def description(self) -> MapDescription:
        """The whole map's description (all cells)."""
        return self.manifest.description

    def tiles_near(self, position_m: Sequence[float] | np.ndarray, radius_m: float, *, frame: Literal["ned", "drb"]) -> list[str]:
        """Tiles whose square lies within ``radius_m`` metres (horizontally) of a position.

        ``position_m`` (3,) metres: local NED when ``frame="ned"``, metric map DRB when
        ``frame="drb"``. Returns tile ids, nearest first (ties by id); loads nothing.
        """
        p = np.asarray(position_m, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position_m: expected 3 finite numbers, got {position_m!r}")
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise ValueError(f"radius_m: expected a non-negative number, got {radius_m!r}")
        if frame == "drb":
            p = self.description.geo.points_drb_to_ned(p)
        elif frame != "ned":
            raise ValueError(f"frame: expected 'ned' or 'drb', got {frame!r}")
        near = [(self.manifest.tile_bounds(t).distance_m(p[0], p[1]), t) for t in self.manifest.tile_ids]
        return [t for d, t in sorted(near) if d <= radius_m]

    def ensure_loaded(self, tile_ids: Sequence[str]) -> None:
        """Make every tile of ``tile_ids`` resident, evicting least-recently-used other tiles.

        Every tile that can be loaded is, even when another fails; afterwards one
        :class:`TilePackError` lists each tile that failed (bad hash, missing or corrupt file)
        naming its file. Asking for more bytes than the budget raises before anything loads.
        """
        wanted = list(dict.fromkeys(tile_ids))
        unknown = [t for t in wanted if t not in self.manifest.tile_cells]
        if unknown:
            raise TilePackError(f"{self.pack_dir / MANIFEST_FILE}: unknown tile id(s) {unknown} (the pack has {self.manifest.tile_ids})")
        for t in wanted:
            if self.manifest.tile_bytes(t) > self.budget_bytes:
                raise TilePackError(
                    f"{self.pack_dir / MANIFEST_FILE}: tile {t} needs {self.manifest.tile_bytes(t)} bytes, "
                    f"more than the memory budget of {self.budget_bytes} bytes"
                )
        need = sum(self.manifest.tile_bytes(t) for t in wanted)
        if need > self.budget_bytes:
            raise TilePackError(f"tiles {wanted} together need {need} bytes, more than the memory budget of {self.budget_bytes} bytes")
        errors = []
        with self._lock:
            for t in wanted:
                if t in self._loaded:
                    self._hits += 1
                    self._loaded.move_to_end(t)
                    continue
                self._misses += 1
                if t not in self._failed:
                    self._make_room(self.manifest.tile_bytes(t), keep=wanted)
                    self._load(t)
                if t in self._failed:
                    errors.append(f"tile {t}: {self._failed[t]}")
        if errors:
            raise TilePackError("; ".join(errors))

    def fields(self, tile_ids: Sequence[str]) -> tuple[list[int], list[MegaNeRFField]]:
        """Load ``tile_ids`` and return their cells: global cell indices ascending, and fields."""
        with self._lock:
            self.ensure_loaded(tile_ids)
            by_cell = {c: f for t in dict.fromkeys(tile_ids) for c, f in self._loaded[t].items()}
        cells = sorted(by_cell)
        return cells, [by_cell[c] for c in cells]

    def renderer(self, tile_ids: Sequence[str]) -> tuple[MapRenderer, list[int]]:
        """A renderer over the cells of ``tile_ids`` (loading them) and their global indices.

        Local cell ``k`` of the renderer is global cell ``cells[k]``; routing runs among these
        cells only, so it matches the whole map wherever the cells that matter are loaded. The
        renderer keeps its cells alive after an eviction: build a new one when the tiles change.
        """
        cells, fields = self.fields(tile_ids)
        description = self.description_for(cells)
        model = MegaNeRF(description.layout, fields).eval()
        return MapRenderer(model, description.normalisation, description.sampling), cells

    def stats(self) -> CacheStats:
        """Current cache use (see :class:`CacheStats`)."""
        with self._lock:
            return CacheStats(self.budget_bytes, self._bytes_used(), list(self._loaded), self._hits, self._misses,
                              self._evictions, dict(self._failed))

    def description_for(self, cells: list[int]) -> MapDescription:
        """The description of global ``cells`` (ascending): the whole map's when all, else a subset."""
        full = self.description
        return full if cells == list(range(full.cell_count)) else full.subset(cells)

    def _bytes_used(self) -> int:
        return sum(self.manifest.tile_bytes(t) for t in self._loaded)

    def _make_room(self, size: int, keep: list[str]) -> None:
        for t in list(self._loaded):
            if self._bytes_used() + size <= self.budget_bytes:
                return
            if t not in keep:
                del self._loaded[t]
                self._evictions += 1

    def _load(self, tile: str) -> None:
        fields = {}
        try:
            for c in self.manifest.tile_cells[tile]:
                entry = self.manifest.cell_files[c]
                field = load_cell(self.pack_dir / entry.file, self.description.fields[c], entry.sha256)
                if state_bytes(field) != entry.bytes:
                    raise MapFileError(f"{self.pack_dir / entry.file}: holds {state_bytes(field)} tensor bytes, the manifest says {entry.bytes}")
                fields[c] = field.eval().requires_grad_(False)
        except MapFileError as e:
            self._failed[tile] = str(e)
            return
        self._loaded[tile] = fields


def load_map(pack_dir: str | Path, tiles: Sequence[str] | None = None) -> tuple[MapDescription, MapRenderer]:
    """Load a pack's whole map (``tiles=None``) or the cells of some tiles, for tools (no memory budget).

    Returns the description of the loaded cells (the full map's when all are loaded, else
    :meth:`MapDescription.subset` of them, in ascending global order) and a renderer over them.
    Raises :class:`TilePackError` naming the file at fault.
    """
    store = TileStore(pack_dir, sys.maxsize)
    renderer, cells = store.renderer(store.manifest.tile_ids if tiles is None else tiles)
    return store.description_for(cells), renderer
