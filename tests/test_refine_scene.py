"""A tiny hand-built Mega-NeRF map for the refinement tests: a textured, gently undulating
ground slab seen obliquely from 40 m, rendered in milliseconds.

The cell's weights are set by hand (no training): with ReLU pairs ``relu(q), relu(-q)`` the
trunk carries linear functions of the positional encoding, so

- density ``sigma = softplus(K (x - g + h(y, z)))`` (DRB: x down): opaque below the surface
  ``x = g - h(y, z)``, empty above; ``h`` is a sum of sin/cos PE terms (3-D structure);
- colour ``rgb_c = sigmoid(t_c(y, z) + a_0)``: a plaid of sin/cos PE terms of bands 2..6 plus
  the appearance vector's first entry (rows 0, 1, 2 of ``embedding_a``: a_0 = 0, +0.6, -0.6).

Because the texture lives in the PE bands, the band masks low-pass it as on a trained field.
Helpers are imported by the other ``test_refine_*`` modules.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.frames import Normalisation
from latitude_edge.geometry import euler321_to_matrix
from latitude_edge.nerf.config import CellLayout, FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.renderer import MapRenderer

XYZ_BANDS, DIR_BANDS = 7, 2
SCALE_M = 100.0
GROUND = 0.0  # normalised DRB down coordinate of the mean surface
SHARPNESS = 400.0
APPEARANCE_ROWS = ((0.0, 0.0), (0.6, 0.0), (-0.6, 0.0))
# (band, axis 1 = right / 2 = back, "sin" | "cos", amplitude)
HEIGHT = ((2, 1, "sin", 0.03), (3, 2, "cos", 0.02))
TEXTURE = (
    ((2, 1, "sin", 1.5), (4, 2, "cos", 1.0), (5, 1, "cos", 0.6)),
    ((3, 2, "sin", 1.5), (4, 1, "sin", 1.0), (6, 2, "cos", 0.5)),
    ((2, 2, "cos", 1.2), (3, 1, "cos", 1.0), (5, 2, "sin", 0.7)),
)


def _pe_row(terms, raw_down: float = 0.0) -> torch.Tensor:
    """Weights over the xyz PE entries giving ``raw_down * x + sum amp * f(2^band * axis)``."""
    row = torch.zeros(3 * (1 + 2 * XYZ_BANDS))
    row[0] = raw_down
    for band, axis, fn, amp in terms:
        row[3 + 6 * band + (0 if fn == "sin" else 3) + axis] += amp
    return row


def build_field() -> MegaNeRFField:
    """The hand-set slab cell (see the module docstring)."""
    cfg = FieldConfig(xyz_bands=XYZ_BANDS, dir_bands=DIR_BANDS, layers=2, layer_dim=8, skip_layers=(), colour_dim=6,
                      appearance_dim=2, appearance_count=len(APPEARANCE_ROWS))
    f = MegaNeRFField(cfg)
    with torch.no_grad():
        for p in f.parameters():
            p.zero_()
        q = _pe_row(HEIGHT, raw_down=1.0)
        rows = [q, -q]
        for terms in TEXTURE:
            t = _pe_row(terms)
            rows += [t, -t]
        f.xyz_encodings[0][0].weight.copy_(torch.stack(rows))
        f.xyz_encodings[0][0].bias[0], f.xyz_encodings[0][0].bias[1] = -GROUND, GROUND
        f.xyz_encodings[1][0].weight.copy_(torch.eye(8))
        f.sigma.weight[0, 0], f.sigma.weight[0, 1], f.sigma.bias[0] = SHARPNESS, -SHARPNESS, 1.0
        for c in range(3):
            f.xyz_encoding_final.weight[c, 2 + 2 * c], f.xyz_encoding_final.weight[c, 3 + 2 * c] = 1.0, -1.0
            app0 = cfg.layer_dim + (3 + 6 * DIR_BANDS)  # first appearance entry in the colour input
            for sign, unit in ((1.0, 2 * c), (-1.0, 2 * c + 1)):
                f.dir_a_encoding[0].weight[unit, c] = sign
                f.dir_a_encoding[0].weight[unit, app0] = sign
            f.rgb.weight[c, 2 * c], f.rgb.weight[c, 2 * c + 1] = 1.0, -1.0
        f.embedding_a.weight.copy_(torch.tensor(APPEARANCE_ROWS))
    return f


def build_renderer(cells: int = 1, coarse: int = 24, fine: int = 24) -> MapRenderer:
    """A map of ``cells`` identical slab cells, centroids 100 m apart along 'back'."""
    backs = (np.arange(cells) - (cells - 1) / 2.0)
    layout = CellLayout(np.stack([np.zeros(cells), np.zeros(cells), backs], 1), (1, cells))
    sampling = SamplingConfig(coarse_samples=coarse, fine_samples=fine, near=0.0, far=2.0, altitude_range=(-0.08, 0.06))
    model = MegaNeRF(layout, [build_field() for _ in range(cells)])
    return MapRenderer(model, Normalisation(np.zeros(3), SCALE_M), sampling)


def scene_camera() -> PinholeCamera:
    """40 x 30 pixels, fx != fy (about 58 x 46 degrees)."""
    return PinholeCamera(40, 30, 36.0, 34.0, 20.3, 14.8)


def c2w_at(position_m, tilt_deg: float = 35.0, yaw_deg: float = 10.0) -> np.ndarray:
    """Metric c2w (3, 4): a nadir camera (looking +x down, image right = +y) tilted forward by
    ``tilt_deg`` about its right axis and turned by ``yaw_deg`` about the world down axis."""
    nadir = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]).T  # columns: right, up, back
    # Both are rotations about an x axis: the camera's right axis, and DRB's down axis.
    tilt = euler321_to_matrix(torch.tensor([np.radians(tilt_deg), 0.0, 0.0], dtype=torch.float64)).numpy()
    yaw = euler321_to_matrix(torch.tensor([np.radians(yaw_deg), 0.0, 0.0], dtype=torch.float64)).numpy()
    r = yaw @ nadir @ tilt
    return np.concatenate([r, np.asarray(position_m, np.float64)[:, None]], 1)


def gt_pose() -> np.ndarray:
    """The query's true pose: 40 m above the mean ground."""
    return c2w_at([-40.0, 5.0, 8.0])


def perturbed(c2w: np.ndarray, translation_m, rotation_deg) -> np.ndarray:
    """``c2w`` moved by a world-frame offset (metres) and rotated about its own centre by the
    world-frame rotation vector ``rotation_deg`` (degrees)."""
    from latitude_edge.geometry import so3_exp
    r = so3_exp(torch.tensor(np.radians(rotation_deg), dtype=torch.float64)).numpy()
    return np.concatenate([r @ c2w[:, :3], (c2w[:, 3] + np.asarray(translation_m, np.float64))[:, None]], 1)


def observation(renderer: MapRenderer, appearance: int = 0) -> np.ndarray:
    """The query image: the map rendered at :func:`gt_pose` (float32 (H, W, 3) in [0, 1])."""
    rgb, _ = renderer.render_image(scene_camera(), gt_pose(), appearance)
    return rgb


def sample_pixels(image: np.ndarray, n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` distinct pixels of ``image`` (H, W, 3): their centres ``uv`` (n, 2) float64 (+0.5) and
    colours (n, 3), drawn with ``seed``."""
    h, w = image.shape[:2]
    idx = torch.randperm(h * w, generator=torch.Generator().manual_seed(seed))[:n]
    uv = torch.stack([(idx % w).double() + 0.5, (idx // w).double() + 0.5], 1)
    return uv, torch.as_tensor(image.reshape(-1, 3)[idx.numpy()])


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread (autouse here and where imported): on the shared 2-core machine two
    threads were 13x slower than one under load."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_scene_is_textured_and_opaque_at_the_expected_range():
    renderer = build_renderer()
    rgb, depth = renderer.render_image(scene_camera(), gt_pose(), 0)
    assert rgb.shape == (30, 40, 3) and rgb.dtype == np.float32
    assert rgb.std(axis=(0, 1)).min() > 0.08  # every channel carries texture
    # The centre ray points 35 deg off nadir: it meets the ground about 40 / cos(35 deg) m away.
    assert abs(depth[15, 20] - 40.0 / np.cos(np.radians(35.0))) < 6.0  # the terrain undulates by +-5 m


def test_appearance_rows_shift_brightness():
    renderer = build_renderer()
    mean = [observation(renderer, a).mean() for a in range(3)]
    assert mean[1] > mean[0] + 0.05 and mean[2] < mean[0] - 0.05


def _gradient_energy(rgb: np.ndarray) -> float:
    return float(np.abs(np.diff(rgb, axis=0)).mean() + np.abs(np.diff(rgb, axis=1)).mean())


def test_low_bands_blur_the_texture():
    renderer = build_renderer()
    cam, pose = scene_camera(), torch.as_tensor(gt_pose())
    with torch.no_grad():
        full, _ = renderer.render_pixels(cam, pose, cam.pixel_grid(), 0)
        low, _ = renderer.render_pixels(cam, pose, cam.pixel_grid(), 0, xyz_band_weights=torch.tensor([1.0, 1, 1, 0, 0, 0, 0]))
    full, low = (x.numpy().reshape(30, 40, 3) for x in (full, low))
    assert _gradient_energy(low) < 0.3 * _gradient_energy(full)
