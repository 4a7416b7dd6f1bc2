"""Roll augmentation: the rolled image is the view of the rolled camera, with the rolled label."""

from __future__ import annotations

import math

import pytest
import torch
from regressor_fixtures import one_torch_thread  # noqa: F401 (autouse fixture)

from latitude_edge.camera import PinholeCamera
from latitude_edge.geometry import geodesic_angle, matrix_to_quat, quat_to_matrix, so3_exp
from latitude_export.regressor.roll_augmentation import RollAugmentation, roll_images, roll_quaternions

CAMERA = PinholeCamera(64, 32, 40.0, 40.0, 32.0, 16.0)


def _view(c2w_r: torch.Tensor) -> torch.Tensor:
    """(3, H, W) image whose colour is a smooth function of each pixel's world ray direction."""
    d = CAMERA.directions_camera(CAMERA.pixel_grid(torch.float64)) @ c2w_r.T
    rgb = 0.5 + 0.5 * torch.stack([torch.sin(3 * d[:, 0] + 1), torch.cos(2 * d[:, 1]), torch.sin(4 * d[:, 2] - d[:, 0])], -1)
    return rgb.T.reshape(3, CAMERA.height, CAMERA.width).float()


@pytest.mark.parametrize("phi_deg", [30.0, -90.0, 180.0])
def test_rolled_image_is_the_rolled_cameras_view(phi_deg):
    r = so3_exp(torch.tensor([2.9, 0.3, -0.2], dtype=torch.float64))
    phi = torch.tensor([math.radians(phi_deg)], dtype=torch.float64)
    q_new = roll_quaternions(matrix_to_quat(r)[None], phi)
    rolled = roll_images(_view(r)[None], CAMERA, phi)[0]
    expected = _view(quat_to_matrix(q_new[0]))
    inside = rolled.sum(0) > 0  # pixels whose ray the original image saw
    assert inside.float().mean() > 0.4
    err = (rolled - expected).abs().amax(0)[inside]
    # bilinear interpolation of a smooth image (the outermost ring samples the border)
    assert float(err.quantile(0.95)) < 0.02
    # the label of the opposite roll (or no roll at 180 deg, where both signs agree) does not fit
    wrong = -phi if phi_deg != 180.0 else torch.zeros(1, dtype=torch.float64)
    other = _view(quat_to_matrix(roll_quaternions(matrix_to_quat(r)[None], wrong)[0]))
    assert float((rolled - other).abs().amax(0)[inside].mean()) > 0.05


def test_roll_quaternion_quarter_turn_makes_up_the_new_right():
    r = so3_exp(torch.tensor([0.4, -1.0, 2.0], dtype=torch.float64))
    r_new = quat_to_matrix(roll_quaternions(matrix_to_quat(r)[None], torch.tensor([math.pi / 2]))[0])
    assert torch.allclose(r_new[:, 0], r[:, 1], atol=1e-6)
    assert torch.allclose(r_new[:, 2], r[:, 2], atol=1e-6)


def test_augmentation_is_seeded_and_bounded():
    aug = RollAugmentation(CAMERA, max_deg=20.0)
    images = torch.rand(5, 3, 32, 64, generator=torch.Generator().manual_seed(0))
    q = matrix_to_quat(so3_exp(torch.randn(5, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64))).float()
    a = aug(images, q, torch.Generator().manual_seed(2))
    b = aug(images, q, torch.Generator().manual_seed(2))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    angle = torch.rad2deg(geodesic_angle(quat_to_matrix(a[1].double()), quat_to_matrix(q.double())))
    assert float(angle.max()) <= 20.0 + 1e-3 and float(angle.min()) > 0.0


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="max_deg"):
        RollAugmentation(CAMERA, max_deg=0.0)
    with pytest.raises(ValueError, match="16x16 images.*64x32 camera"):
        roll_images(torch.zeros(2, 3, 16, 16), CAMERA, torch.zeros(2))
