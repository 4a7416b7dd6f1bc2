"""The Levenberg-Marquardt polish on the hand-built slab map (tests/test_refine_scene.py)."""

import numpy as np
import pytest
import torch

from latitude_edge.refine import RefineConfig, pose_errors, preset, refine_pose
from latitude_edge.refine.metrics import photometric_mse
from latitude_edge.refine.parametrisation import TangentPose
from latitude_edge.refine.polish import polish_pose, twist_jacobian
from test_refine_scene import (build_renderer, gt_pose, observation, one_thread, perturbed, sample_pixels,  # noqa: F401
                               scene_camera)


@pytest.fixture(scope="module")
def scene():
    renderer = build_renderer(coarse=16, fine=16)
    renderer.model.requires_grad_(False)
    renderer.model.eval()
    return renderer, observation(renderer)


def test_jacobian_matches_autograd_through_the_pose(scene):
    """The per-ray Jacobian chained to the twist equals the renderer's own autograd Jacobian
    w.r.t. the twist of :class:`TangentPose` and the appearance vector (pixel by pixel)."""
    renderer, image = scene
    uv, _ = sample_pixels(image, 48)
    c2w = perturbed(gt_pose(), [0.4, -0.3, 0.2], [0.5, 0.3, -0.4])
    a = torch.tensor([0.1, -0.2])
    rgb, jac = twist_jacobian(renderer, scene_camera(), c2w, uv, a, [0], with_appearance=True)
    assert jac.shape == (48, 3, 8)

    def render(xi: torch.Tensor, a_vec: torch.Tensor) -> torch.Tensor:
        pose = TangentPose(c2w, 1.0)
        pose.xi = xi
        return renderer.render_pixels(scene_camera(), pose.c2w(), uv, a_vec, cells=[0])[0]

    j_xi, j_a = torch.autograd.functional.jacobian(render, (torch.zeros(6, dtype=torch.float64), a.clone()))
    assert torch.allclose(rgb, render(torch.zeros(6, dtype=torch.float64), a).detach())
    assert torch.allclose(jac[:, :, :6], j_xi.double(), atol=1e-5, rtol=1e-4)
    assert torch.allclose(jac[:, :, 6:], j_a.double(), atol=1e-5, rtol=1e-4)
    assert float(jac[:, :, :6].abs().max()) > 0.01  # not vacuous


def test_polish_recovers_a_small_perturbation_and_the_lighting(scene):
    renderer, image = scene
    uv, observed = sample_pixels(image, 600)
    start = perturbed(gt_pose(), [0.5, -0.4, 0.3], [0.4, -0.3, 0.5])
    a0 = torch.tensor([0.3, 0.0])  # the observation is lit by row 0 = (0, 0)
    out = polish_pose(renderer, scene_camera(), start, uv, observed, a0, [0], iterations=10, appearance_iterations=2)
    dt0, dr0 = pose_errors(start, gt_pose())
    dt, dr = pose_errors(out.c2w, gt_pose())
    assert dt < 0.1 * dt0 and dr < 0.1 * dr0, (dt, dr)
    assert abs(float(out.appearance[0])) < 0.05
    assert out.losses[-1] < 0.05 * out.losses[0] and all(b < a for a, b in zip(out.losses, out.losses[1:]))
    assert out.accepted == len(out.losses) - 1 >= 3 and 1 <= out.iterations <= 10


def test_appearance_iterations_leave_the_pose_and_an_index_is_kept(scene):
    renderer, image = scene
    uv, observed = sample_pixels(image, 300)
    start = perturbed(gt_pose(), [0.5, 0.0, 0.0], [0.0, 0.0, 0.3])
    only_a = polish_pose(renderer, scene_camera(), start, uv, observed, torch.tensor([0.3, 0.0]), [0],
                         iterations=2, appearance_iterations=2)
    assert np.array_equal(only_a.c2w, start) and float(only_a.appearance[0]) < 0.3
    indexed = polish_pose(renderer, scene_camera(), start, uv, observed, torch.tensor(0), [0], iterations=3,
                          appearance_iterations=3)
    assert indexed.appearance is None and pose_errors(indexed.c2w, gt_pose())[0] < 0.5 * pose_errors(start, gt_pose())[0]


def test_refine_pose_polishes_after_the_adam_steps(scene):
    renderer, image = scene
    start = perturbed(gt_pose(), [1.5, -2.0, 1.5], [1.5, -1.0, 2.0])
    cfg = RefineConfig(steps=20, rays_per_step=128, band_update_every=4, lr_decay_steps=10.0, appearance="optimise")
    plain = refine_pose(image, scene_camera(), start, renderer, cfg)
    polished = refine_pose(image, scene_camera(), start, renderer, cfg.replace(polish_iterations=6, polish_rays=600,
                                                                                polish_appearance_iterations=1))
    assert [np.array_equal(a, b) for a, b in zip(polished.history.poses, plain.history.poses)] == [True] * 3
    assert pose_errors(polished.c2w, gt_pose())[0] < 0.5 * pose_errors(plain.c2w, gt_pose())[0]
    assert polished.final_residual < plain.final_residual
    assert plain.history.polish_losses == [] and len(polished.history.polish_losses) >= 2
    assert any(n.startswith("Levenberg-Marquardt polish:") for n in polished.notes)
    assert polished.appearance["vector"] != plain.appearance["vector"]


def test_a_robust_polish_discounts_pixels_the_map_cannot_explain(scene):
    """A fifth of the observed pixels replaced by random colours (what a moved edge or a blurred
    facade looks like to the polish): least squares ends farther from the truth than the Cauchy
    polish, whose cost equals the MSE per channel where the errors are small."""
    renderer, image = scene
    uv, observed = sample_pixels(image, 600)
    g = torch.Generator().manual_seed(1)
    bad = torch.rand(600, generator=g) < 0.2
    corrupted = observed.clone()
    corrupted[bad] = torch.rand(int(bad.sum()), 3, generator=g, dtype=observed.dtype)
    start = perturbed(gt_pose(), [0.3, -0.2, 0.2], [0.3, -0.2, 0.3])
    a0 = torch.tensor([0.0, 0.0])
    plain = polish_pose(renderer, scene_camera(), start, uv, corrupted, a0, [0], iterations=10)
    robust = polish_pose(renderer, scene_camera(), start, uv, corrupted, a0, [0], iterations=10, robust_scale=0.05)
    dt_plain, dr_plain = pose_errors(plain.c2w, gt_pose())
    dt_robust, dr_robust = pose_errors(robust.c2w, gt_pose())
    assert dt_robust < 0.5 * dt_plain and dr_robust < dr_plain, (dt_plain, dt_robust, dr_plain, dr_robust)
    mse = photometric_mse(renderer, scene_camera(), start, uv, observed, a0, [0])
    wide = polish_pose(renderer, scene_camera(), start, uv, observed, a0, [0], iterations=1, robust_scale=10.0)
    assert mse > 1e-4 and wide.losses[0] == pytest.approx(mse, rel=1e-3)
    with pytest.raises(ValueError, match="refine.polish_robust_scale"):
        RefineConfig(polish_robust_scale=0.0)


def test_polished_preset_is_thorough_with_a_polish():
    assert preset("polished") == preset("thorough").replace(polish_iterations=16)
    assert preset("robust") == preset("polished").replace(polish_robust_scale=0.1)
    assert preset("thorough").polish_iterations == 0
    for key, value in (("polish_iterations", -1), ("polish_rays", 0), ("polish_appearance_iterations", -2)):
        with pytest.raises(ValueError, match=f"refine.{key}"):
            RefineConfig(**{key: value})


def test_polish_at_the_optimum_stops_without_moving(scene):
    """At the true pose and lighting no step lowers the error: one appearance-only and one joint
    attempt, then the polish stops, leaving both unchanged."""
    renderer, image = scene
    uv, observed = sample_pixels(image, 300)
    out = polish_pose(renderer, scene_camera(), gt_pose(), uv, observed, torch.tensor([0.0, 0.0]), [0],
                      iterations=10, appearance_iterations=3)
    assert (out.iterations, out.accepted) == (2, 0)
    assert np.array_equal(out.c2w, gt_pose()) and torch.equal(out.appearance, torch.zeros(2))
