"""A tiny evaluation scene on disk: the hand-built slab map of ``test_refine_scene`` as a tile pack
and a 4-image test flight over it (40 x 32 pixels, upstream dataset layout, split ``test``).

Helpers are imported by the other ``test_evaluation_*`` modules; building the scene takes well
under a second.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset import load_dataset
from latitude_edge.frames import GeoReference
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.nerf.renderer import MapRenderer
from latitude_edge.geometry import matrix_to_quat
from latitude_edge.prior import PriorEstimate
from latitude_export.dataset_writer import DatasetWriter
from latitude_export.pack import pack_checkpoint
from test_refine_scene import APPEARANCE_ROWS, build_renderer, c2w_at

#: Test-flight camera (sizes divisible by 4, as the dataset writer requires).
CAMERA = PinholeCamera(40, 32, 36.0, 34.0, 20.0, 16.0)
#: The flight: 40 m above the slab, flying along 'back' and drifting right (metric DRB).
FLIGHT = [c2w_at([-40.0, 5.0 + 1.5 * k, 8.0 + 4.0 * k], yaw_deg=10.0 + 3 * k) for k in range(4)]
NAMES = [f"{k:06d}" for k in range(len(FLIGHT))]
GEO = GeoReference(47.37, 8.54, 408.0)


@pytest.fixture(scope="module", autouse=True)
def one_thread() -> Iterator[None]:
    """One torch thread (import it into a module to apply it there): on the shared 2-core
    machine two threads made the scene 20x slower under load."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def slab_renderer() -> MapRenderer:
    """The slab map with few samples per ray (fast)."""
    return build_renderer(coarse=12, fine=12)


def write_scene(root: Path) -> tuple[Path, Path]:
    """Write the tile pack (``root/map``) and the test flight (``root/flight``); return both."""
    renderer = slab_renderer()
    model = renderer.model
    description = MapDescription(renderer.normalisation, GEO, renderer.sampling, model.layout,
                                 [c.config for c in model.cells], [f"{i:06d}.jpg" for i in range(len(APPEARANCE_ROWS))])
    save_map_checkpoint(root / "checkpoint", description, model)
    pack_checkpoint(root / "checkpoint", root / "map", 100.0, progress=False)
    writer = DatasetWriter(root / "flight", renderer.normalisation)
    for name, c2w in zip(NAMES, FLIGHT):
        rgb, _ = renderer.render_image(CAMERA, c2w, 1)
        writer.add(name, "test", CAMERA, c2w, rgb)
    writer.close()
    return root / "map", root / "flight"


class OffsetPrior:
    """A stand-in regressor: the true pose of the image it is given, moved by ``offset_m``
    (metric DRB), found by matching the image against the flight's renders."""

    def __init__(self, images: dict[str, np.ndarray], truths: dict[str, np.ndarray], offset_m: np.ndarray):
        self._images, self._truths, self._offset = images, truths, np.asarray(offset_m, np.float64)
        self.calls = 0

    def predict(self, rgb: np.ndarray) -> PriorEstimate:
        self.calls += 1
        name = min(self._images, key=lambda n: float(np.abs(self._images[n] - rgb).mean()))
        c2w = self._truths[name].copy()
        c2w[:, 3] += self._offset
        q = matrix_to_quat(torch.from_numpy(c2w[:, :3])).numpy()
        return PriorEstimate(c2w[:, 3], q, c2w)


def test_scene_round_trips_through_the_pack_and_the_dataset(tmp_path):
    map_dir, flight_dir = write_scene(tmp_path)
    description, renderer = load_map(map_dir)
    dataset = load_dataset(flight_dir, ("test",))
    assert [r.name for r in dataset.split("test")] == NAMES and description.geo.to_dict() == GEO.to_dict()
    for record, c2w in zip(dataset.split("test"), FLIGHT):
        assert np.allclose(record.c2w_metric, c2w, atol=1e-4)  # float32 metadata
        rgb = dataset.load_rgb(record)
        again, _ = renderer.render_image(CAMERA, c2w, 1)
        assert rgb.shape == (32, 40, 3) and np.abs(rgb - again).max() <= 0.5 / 255 + 1e-6  # 8-bit PNG
        assert rgb.std() > 0.05  # textured
