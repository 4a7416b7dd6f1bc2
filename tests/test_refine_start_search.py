"""The search over the start's pitch and yaw, on the hand-built slab map (tests/test_refine_scene.py)."""

import numpy as np
import pytest
import torch

from latitude_edge.nerf.band_schedules import full_band
from latitude_edge.refine import RefineConfig, preset
from latitude_edge.refine.start_search import search_start, standardised_error, turned
from test_refine_scene import (DIR_BANDS, XYZ_BANDS, build_renderer, gt_pose, observation, one_thread,  # noqa: F401
                               sample_pixels, scene_camera)

# The true pose turned by -4 deg yaw then -2 deg pitch: turned(START, 2, 4) is the truth again.
START = turned(turned(gt_pose(), 0.0, -4.0), -2.0, 0.0)


@pytest.fixture(scope="module")
def renderer():
    r = build_renderer(coarse=16, fine=16)
    r.model.requires_grad_(False)
    r.model.eval()
    return r


def test_turned_keeps_the_centre_and_moves_the_view_up_and_left():
    c2w = gt_pose()
    up, right = c2w[:, 1], c2w[:, 0]
    looking = lambda pose: -pose[:, 2]  # the camera looks along -z  # noqa: E731
    pitched, yawed = turned(c2w, 5.0, 0.0), turned(c2w, 0.0, 5.0)
    assert np.array_equal(pitched[:, 3], c2w[:, 3]) and np.array_equal(yawed[:, 3], c2w[:, 3])
    assert looking(pitched) @ up == pytest.approx(np.sin(np.radians(5.0)))
    assert looking(yawed) @ right == pytest.approx(-np.sin(np.radians(5.0)))
    r = pitched[:, :3]
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)


def test_standardised_error_ignores_a_per_channel_gain_and_offset_only():
    x = torch.rand(200, 3, generator=torch.Generator().manual_seed(1))
    relit = x * torch.tensor([0.5, 1.3, 0.8]) + torch.tensor([0.2, -0.1, 0.05])
    assert standardised_error(relit, x) < 1e-10
    assert standardised_error(x.flip(0), x) > 1.0  # unrelated pixels: about 2 (1 - 0)


@pytest.mark.parametrize("lighting", [0, 1, 2])
def test_search_undoes_a_turn_whatever_the_lighting(renderer, lighting):
    """Observed under lighting row ``lighting``, scored with row 0: the search finds the turn
    back to the truth on its 2-degree grid."""
    uv, observed = sample_pixels(observation(renderer, lighting), 400)
    found = search_start(renderer, scene_camera(), START, uv, observed, torch.tensor(0), [0], full_band(XYZ_BANDS),
                         full_band(DIR_BANDS), half_width_deg=6.0, step_deg=2.0)
    assert (found.pitch_deg, found.yaw_deg, found.candidates) == (2.0, 4.0, 49)
    assert np.allclose(found.c2w, gt_pose(), atol=1e-9)
    assert found.score < 0.1 * found.start_score
    assert "+2 deg pitch, +4 deg yaw" in found.note()


def test_bad_search_settings_are_rejected(renderer):
    with pytest.raises(ValueError, match="refine.start_search_deg"):
        RefineConfig(start_search_deg=-3.0)
    with pytest.raises(ValueError, match="refine.start_search_step_deg"):
        RefineConfig(start_search_step_deg=0.0)
    with pytest.raises(ValueError, match="refine.start_search_rays"):
        RefineConfig(start_search_rays=0)
    uv, observed = sample_pixels(observation(renderer), 10)
    with pytest.raises(ValueError, match="start search"):
        search_start(renderer, scene_camera(), START, uv, observed, torch.tensor(0), [0], full_band(XYZ_BANDS),
                     full_band(DIR_BANDS), half_width_deg=0.0, step_deg=2.0)


def test_searched_preset_is_robust_with_the_search():
    assert preset("searched") == preset("robust").replace(start_search_deg=12.0)
    assert preset("robust").start_search_deg == 0.0 and preset("edge").start_search_deg == 0.0
