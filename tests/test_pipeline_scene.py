"""The pipeline tests' world: the hand-built slab map of ``test_refine_scene`` as a three-tile
pack, a 96 x 64 camera flying over it, and a tiny *linear* ONNX regressor fitted to the
scene's renders (so that the real onnxruntime prior path runs and its output depends on the
image).

- Map: three identical slab cells, centroids at back -100, 0, +100 m (metric DRB, 100 m per
  normalised unit); geo-reference back = south, so the cells sit in the 100 m tiles n1_e0,
  n0_e0 and n-1_e0. Ground plane (slab bottom) at down = 6 m.
- Flight: frame k at ``c2w_at([-40, 5 + 0.5 k, 8 + 1.5 k], yaw 10 + 0.5 k)`` (1.6 m per frame),
  stamped ``T0_US + k * FRAME_US``; ``JUMP`` poses 60 m further north (back -52 and on) are where
  the camera "teleports" in the relocalisation tests.
- Prior: ``position, quaternion = W x + b`` over the 16 x 32 input pixels, least-squares
  fitted (minimum norm, so exact on these images) to each scene pose moved by ``PRIOR_OFFSET``
  (2.9 m, 2.7 degrees); a garbage image gets an arbitrary prior tens of metres away.

Everything is built once per test session (a few seconds) by :func:`scene`.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.config import DaemonConfig, config_from_dict
from latitude_edge.daemon.localiser import Frame
from latitude_edge.frames import GeoReference
from latitude_edge.geometry import matrix_to_quat
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.tile_pack import TileStore
from latitude_edge.pipeline.map_view import MapView
from latitude_edge.prior import PosePrior, PriorContract, prepare_image
from latitude_export.pack import pack_checkpoint
from latitude_export.regressor.onnx_export import export_prior
from test_refine_scene import APPEARANCE_ROWS, build_renderer, c2w_at, perturbed

CAMERA = PinholeCamera(96, 64, 86.0, 86.0, 48.0, 32.0)
GEO = {"latitude_deg": 47.37, "longitude_deg": 8.54, "altitude_m": 408.0}
TILE_SIZE_M = 100.0
T0_US = 1_000_000
FRAME_US = 100_000
PATH = [c2w_at([-40.0, 5.0 + 0.5 * k, 8.0 + 1.5 * k], yaw_deg=10.0 + 0.5 * k) for k in range(10)]
JUMP = [c2w_at([-40.0, 5.0 + 0.5 * k, -52.0 + 1.5 * k], yaw_deg=15.0 + 0.5 * k) for k in range(4)]
#: World-frame offset of the prior from the truth: metres and a rotation vector in degrees.
PRIOR_OFFSET = ([1.5, -2.0, 1.5], [1.5, -1.0, 2.0])
PRIOR_SIZE = (16, 32)
APPEARANCE = 1  # the flight's lighting: embedding row 1 (brighter than row 0)
#: The tile holding the cell at back -100 m (north +100 m): far from the flight, near the jump.
FAR_TILE = "n1_e0"

#: Pipeline options for the tiny scene (budget sized for seconds per global fix).
OPTIONS = {
    "refine": {"steps": 100, "rays_per_step": 128, "coarse_samples": 12, "fine_samples": 12},
    "tracker": {"renew_translation_m": 2.5, "keyframe": {"levels": 3, "patches": 96}, "align": {"iterations": [6, 6, 8]}},
    "prior_uncertainty_m": 10.0,
    "max_footprint_m": 150.0,
}


@lru_cache(maxsize=None)
def _render(c2w_bytes: bytes) -> np.ndarray:
    c2w = np.frombuffer(c2w_bytes).reshape(3, 4).copy()
    rgb, _ = build_renderer(cells=3, coarse=12, fine=12).render_image(CAMERA, c2w, APPEARANCE)
    image = np.round(rgb * 255).astype(np.uint8)
    image.setflags(write=False)
    return image


def image_at(c2w: np.ndarray) -> np.ndarray:
    """The uint8 (64, 96, 3) frame seen at metric DRB ``c2w`` (rendered once per pose)."""
    return _render(np.ascontiguousarray(c2w, dtype=np.float64).tobytes())


def garbage_image(seed: int = 0) -> np.ndarray:
    """Seeded uint8 noise of the camera's size."""
    return np.random.default_rng(seed).integers(0, 256, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)


def frame(image: np.ndarray, k: float, camera: PinholeCamera = CAMERA) -> Frame:
    """A daemon frame of ``image`` stamped at frame time ``k`` (``T0_US + k * FRAME_US``)."""
    return Frame(image, camera, int(T0_US + k * FRAME_US), int(k), "test/camera")


def prior_truth(c2w: np.ndarray) -> np.ndarray:
    """What the linear regressor was fitted to give for the image at ``c2w``."""
    return perturbed(c2w, *PRIOR_OFFSET)


class LinearRegressor(torch.nn.Module):
    """``(position, quaternion) = W flatten(image) + b`` (the pose-prior ONNX contract)."""

    def __init__(self, weight: np.ndarray, bias: np.ndarray) -> None:
        super().__init__()
        self.linear = torch.nn.Linear(weight.shape[1], 7)
        with torch.no_grad():
            self.linear.weight.copy_(torch.from_numpy(weight))
            self.linear.bias.copy_(torch.from_numpy(bias))

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.linear(image.flatten(1))
        return out[:, :3], out[:, 3:]


def fit_regressor(poses: list[np.ndarray]) -> LinearRegressor:
    """Minimum-norm least squares from the prepared images at ``poses`` to their priors."""
    x = np.stack([prepare_image(image_at(p), *PRIOR_SIZE).transpose(2, 0, 1).reshape(-1) for p in poses]).astype(np.float64)
    targets = []
    for p in poses:
        q = prior_truth(p)
        quat = matrix_to_quat(torch.from_numpy(q[:, :3])).numpy()
        targets.append(np.concatenate([q[:, 3], quat * np.sign(quat[0])]))
    y = np.stack(targets)
    xm, ym = x.mean(0), y.mean(0)
    weight = np.linalg.pinv(x - xm) @ (y - ym)
    return LinearRegressor(weight.T.astype(np.float32), (ym - xm @ weight).astype(np.float32))


@dataclass(frozen=True)
class Scene:
    """Where the session's scene lives: the tile pack and the regressor ONNX."""

    root: Path
    map_dir: Path
    regressor: Path

    def config(self, directory: Path | None = None, **options) -> DaemonConfig:
        """A daemon config over this scene (absolute paths), ``OPTIONS`` updated with ``options``."""
        table = {"map": str(self.map_dir), "regressor": str(self.regressor), **OPTIONS, **options}
        data = {"geo_reference": dict(GEO), "localiser": {"factory": "latitude_edge.pipeline:build_localiser", "options": table}}
        return config_from_dict(data, str((directory or self.root) / "latitude-edge.toml"))

    def copy_map(self, directory: Path) -> Path:
        """A private copy of the tile pack (to corrupt)."""
        return Path(shutil.copytree(self.map_dir, directory / "map"))


def _write(root: Path) -> Scene:
    renderer = build_renderer(cells=3, coarse=12, fine=12)
    model = renderer.model
    description = MapDescription(renderer.normalisation, GeoReference(**GEO), renderer.sampling, model.layout,
                                 [c.config for c in model.cells], [f"{i:06d}.jpg" for i in range(len(APPEARANCE_ROWS))])
    save_map_checkpoint(root / "checkpoint", description, model)
    pack_checkpoint(root / "checkpoint", root / "map", TILE_SIZE_M, progress=False)
    contract = PriorContract(*PRIOR_SIZE, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), "linear test regressor")
    export_prior(fit_regressor(PATH + JUMP), root / "regressor.onnx", contract)
    return Scene(root, root / "map", root / "regressor.onnx")


@pytest.fixture(scope="session")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Scene:
    """The scene on disk, built once per session."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _write(tmp_path_factory.mktemp("pipeline-scene"))
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread (imported by the other test_pipeline_* modules): the machine has 2 cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between two c2w."""
    from latitude_edge.tracking.tracker import pose_difference
    return pose_difference(np.asarray(a, np.float64), np.asarray(b, np.float64))


# -- the scene itself -------------------------------------------------------------------------


def test_the_linear_prior_gives_the_offset_pose_and_garbage_gives_nonsense(scene):
    prior = PosePrior(scene.regressor)
    for c2w in (PATH[0], PATH[-1], JUMP[2]):
        est = prior.predict(image_at(c2w))
        dist, ang = pose_error(est.c2w_metric, prior_truth(c2w))
        assert dist < 0.05 and ang < 0.2, (dist, ang)
        assert 2.5 < pose_error(est.c2w_metric, c2w)[0] < 3.3
    assert np.linalg.norm(prior.predict(garbage_image()).position_m - PATH[0][:, 3]) > 20.0


def test_tiles_and_footprint(scene):
    store = TileStore(scene.map_dir, 1 << 30)
    assert sorted(store.manifest.tile_ids) == sorted(["n1_e0", "n0_e0", "n-1_e0"])
    view = MapView(store, 150.0)
    assert view.ground_down_m == pytest.approx(6.0)
    # A nadir camera 46 m above the ground reaches 46 m * |corner| / f.
    nadir = np.array([[0.0, 0.0, -1.0, -40.0], [1.0, 0.0, 0.0, 5.0], [0.0, -1.0, 0.0, 8.0]])
    assert view.footprint_m(CAMERA, nadir) == pytest.approx(46.0 * np.hypot(48.0, 32.0) / 86.0, rel=1e-6)
    # Looking at the horizon, or from below the ground: the cap.
    level = np.array([[0.0, -1.0, 0.0, -40.0], [1.0, 0.0, 0.0, 5.0], [0.0, 0.0, 1.0, 8.0]])
    assert view.footprint_m(CAMERA, level) == 150.0
    assert view.footprint_m(CAMERA, nadir + np.array([[0, 0, 0, 50.0], [0] * 4, [0] * 4])) == 150.0
    oblique = view.footprint_m(CAMERA, PATH[0])
    assert 60.0 < oblique < 100.0
    assert FAR_TILE not in view.tiles_near(CAMERA, PATH[0], 10.0)
    assert FAR_TILE in view.tiles_near(CAMERA, JUMP[0], 10.0)
    # The memory budget keeps the nearest tiles (at least one).
    one_tile = TileStore(scene.map_dir, store.manifest.tile_bytes("n0_e0"))
    assert MapView(one_tile, 150.0).tiles_near(CAMERA, PATH[0], 10.0) == ["n-1_e0"]
