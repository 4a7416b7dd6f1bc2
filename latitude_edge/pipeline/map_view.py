"""Which tiles a camera needs, and a renderer over them (built once per tile set).

Frames and units: poses are metric DRB c2w (3, 4) (camera x right, y up, z back); distances are
horizontal metres. The *footprint* of a camera is the farthest horizontal distance from the
camera at which its image corners or centre meet the map's ground plane (the ground of the
altitude slab, or the map origin's altitude without one), capped at ``max_footprint_m`` (rays
at or above the horizon never meet it). Tiles within footprint + margin of the camera are
loaded, nearest first, as many as the tile cache's memory budget holds.
"""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import torch

from ..camera import PinholeCamera
from ..maps.tile_pack import TileStore
from ..nerf.renderer import MapRenderer

#: Rays whose downward direction component is below this never meet the ground plane.
_MIN_DOWN = 1e-3


class MapView:
    """Tile selection and renderers over a :class:`TileStore` (thread-safe).

    ``keyframe_samples``: ``(coarse, fine)`` samples per ray of the keyframe renderers
    (:meth:`renderers`); a ``None`` entry keeps the map's.
    """

    def __init__(self, store: TileStore, max_footprint_m: float,
                 keyframe_samples: tuple[int | None, int | None] = (None, None)) -> None:
        self.store = store
        self.max_footprint_m = float(max_footprint_m)
        self.keyframe_samples = keyframe_samples
        description = store.description
        slab = description.sampling.altitude_range
        norm = description.normalisation
        #: Metric DRB 'down' coordinate of the ground plane.
        self.ground_down_m = norm.altitude_to_metric(slab[1]) if slab is not None else float(norm.origin_drb[0])
        self._lock = threading.Lock()
        self._cached: tuple[tuple[str, ...], MapRenderer, MapRenderer] | None = None

    def footprint_m(self, camera: PinholeCamera, c2w: np.ndarray) -> float:
        """Horizontal footprint radius (metres) of ``camera`` at metric DRB ``c2w`` (see module doc)."""
        c2w = np.asarray(c2w, dtype=np.float64)
        height = self.ground_down_m - c2w[0, 3]
        if height <= 0:
            return self.max_footprint_m
        w, h = camera.width, camera.height
        uv = torch.tensor([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h], [w / 2, h / 2]], dtype=torch.float64)
        dirs = camera.directions_camera(uv).numpy() @ c2w[:, :3].T
        down = dirs[:, 0]
        if np.any(down < _MIN_DOWN):
            return self.max_footprint_m
        reach = height * np.hypot(dirs[:, 1], dirs[:, 2]) / down
        return float(min(reach.max(), self.max_footprint_m))

    def tiles_near(self, camera: PinholeCamera, c2w: np.ndarray, margin_m: float) -> list[str]:
        """Tile ids within footprint + ``margin_m`` of the camera, nearest first, cut to the
        memory budget (always at least the nearest one; none when the pack has no tile there)."""
        radius = self.footprint_m(camera, c2w) + margin_m
        tiles = self.store.tiles_near(np.asarray(c2w, dtype=np.float64)[:, 3], radius, frame="drb")
        chosen, used = [], 0
        for t in tiles:
            size = self.store.manifest.tile_bytes(t)
            if chosen and used + size > self.store.budget_bytes:
                break
            chosen.append(t)
            used += size
        return chosen

    def renderers(self, tiles: list[str]) -> tuple[MapRenderer, MapRenderer]:
        """``(renderer, keyframe_renderer)`` over the cells of ``tiles`` (loading them; raises
        :class:`~latitude_edge.maps.tile_pack.TilePackError` naming the file of a tile that
        fails). The keyframe renderer shares the model, with :attr:`keyframe_samples`."""
        key = tuple(sorted(tiles))
        with self._lock:
            if self._cached is not None and self._cached[0] == key:
                self.store.ensure_loaded(key)  # keeps the tiles most recently used in the cache
                return self._cached[1], self._cached[2]
            renderer, _ = self.store.renderer(list(key))
            s = renderer.sampling
            coarse, fine = self.keyframe_samples
            sampling = replace(s, coarse_samples=s.coarse_samples if coarse is None else coarse,
                               fine_samples=s.fine_samples if fine is None else fine)
            keyframe = MapRenderer(renderer.model, renderer.normalisation, sampling, renderer.chunk)
            self._cached = (key, renderer, keyframe)
            return renderer, keyframe
