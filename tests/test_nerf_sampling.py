"""Ray bounds with altitude-slab clipping, coarse and fine depth sampling (upstream rendering.py)."""

import math

import pytest
import torch

from latitude_edge.nerf.config import SamplingConfig
from latitude_edge.nerf.sampling import coarse_depths, fine_depths, ray_bounds

SLAB = SamplingConfig(coarse_samples=8, fine_samples=8, near=0.01, far=2.0, altitude_range=(-0.5, 0.2))


def bounds(o, d, sampling=SLAB):
    d = torch.nn.functional.normalize(torch.tensor([d], dtype=torch.float64), dim=1)
    near, far = ray_bounds(torch.tensor([o], dtype=torch.float64), d, sampling)
    return float(near[0]), float(far[0])


def test_camera_above_the_slab_looking_down_is_clipped_to_both_planes():
    assert bounds([-1.0, 0.3, 0.2], [1, 0, 0]) == pytest.approx((0.5, 1.2))
    # oblique: distances along the unit ray grow by 1 / cos
    assert bounds([-1.0, 0.0, 0.0], [1, 1, 0]) == pytest.approx((0.5 * math.sqrt(2), 1.2 * math.sqrt(2)))


def test_upward_and_horizontal_rays_keep_the_defaults():
    assert bounds([-1.0, 0.0, 0.0], [-1, 0.2, 0]) == pytest.approx((0.01, 2.0))
    assert bounds([-1.0, 0.0, 0.0], [0, 1, 0]) == pytest.approx((0.01, 2.0))


def test_camera_inside_the_slab_only_far_is_clipped_and_near_is_clamped():
    assert bounds([0.0, 0.0, 0.0], [1, 0, 0]) == pytest.approx((0.01, 0.2))
    assert bounds([-0.5001, 0.0, 0.0], [1, 0, 0]) == pytest.approx((0.01, 0.7001))  # plane closer than near


def test_far_is_never_before_near_and_far_is_capped():
    near, far = bounds([-3.0, 0.0, 0.0], [1, 0, 0])  # top plane 2.5 away, ground 3.2 capped at 2
    assert near == pytest.approx(2.5) and far == pytest.approx(2.5)
    assert bounds([-1.5, 0.0, 0.0], [1, 0, 0]) == pytest.approx((1.0, 1.7))
    assert bounds([-1.0, 0.0, 0.0], [1, 0, 0], SamplingConfig(near=0.01, far=2.0)) == pytest.approx((0.01, 2.0))


def test_bounds_are_differentiable_in_the_origin():
    o = torch.tensor([[-1.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    near, far = ray_bounds(o, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64), SLAB)
    (near + far).sum().backward()
    assert torch.allclose(o.grad, torch.tensor([[-2.0, 0.0, 0.0]], dtype=torch.float64))


def test_coarse_depths_linear_or_stratified():
    near, far = torch.tensor([0.0, 1.0]), torch.tensor([1.0, 3.0])
    z = coarse_depths(near, far, 5, perturb=False)
    assert torch.allclose(z, torch.stack([torch.linspace(0, 1, 5), torch.linspace(1, 3, 5)]))
    g = torch.Generator().manual_seed(0)
    zp = coarse_depths(near, far, 5, perturb=True, generator=g)
    assert torch.equal(zp, coarse_depths(near, far, 5, perturb=True, generator=torch.Generator().manual_seed(0)))
    mids = 0.5 * (z[:, 1:] + z[:, :-1])
    lower, upper = torch.cat([z[:, :1], mids], 1), torch.cat([mids, z[:, -1:]], 1)
    assert torch.all((zp >= lower) & (zp <= upper)) and not torch.allclose(zp, z)


def test_fine_depths_uniform_weights_give_linear_samples_over_the_mid_points():
    coarse = torch.linspace(0, 1, 11).expand(2, 11)
    fine = fine_depths(coarse, torch.full((2, 11), 0.3), 10, deterministic=True)
    assert torch.allclose(fine, torch.linspace(0.05, 0.95, 10).expand(2, 10), atol=1e-6)


def test_fine_depths_are_deterministic_detached_and_concentrated_on_the_weights():
    coarse = torch.linspace(0, 1, 11)[None].requires_grad_(True)
    weights = torch.zeros(1, 11)
    weights[0, 6] = 1.0  # bin between mid-points 0.55 and 0.65
    a = fine_depths(coarse, weights, 64, deterministic=True)
    assert torch.equal(a, fine_depths(coarse, weights, 64, deterministic=True)) and not a.requires_grad
    inside = (a >= 0.55 - 1e-6) & (a <= 0.65 + 1e-6)
    assert inside.float().mean() > 0.95
    assert torch.all(a[:, 1:] >= a[:, :-1])
    r = fine_depths(coarse, weights, 64, deterministic=False, generator=torch.Generator().manual_seed(1))
    assert not torch.equal(r, a) and ((r >= 0.55 - 1e-6) & (r <= 0.65 + 1e-6)).float().mean() > 0.95
    with pytest.raises(ValueError, match="fine_depths"):
        fine_depths(coarse, torch.zeros(1, 10), 4, True)
