"""FLOP formulas of the field, a refinement and the hook counter, against hand counts and
torch's own FLOP counter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from latitude_edge.benchmark.flops import (PASSES_AUTOGRAD, PASSES_FROZEN, FieldEvaluationCounter, field_flops_per_sample,
                                           field_macs_per_sample, refinement_cost)
from latitude_edge.nerf.config import FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.refine import preset
from test_evaluation_scene import one_thread  # noqa: F401 (fixture)
from test_refine_scene import build_renderer, c2w_at, scene_camera

#: Two trunk layers of width 4 (skip into the second), 1 xyz band (9 inputs), no direction bands
#: (3 inputs), colour width 2, 3-d appearance.
TWO_LAYER = FieldConfig(xyz_bands=1, dir_bands=0, layers=2, layer_dim=4, skip_layers=(1,), colour_dim=2,
                        appearance_dim=3, appearance_count=1)


def test_two_layer_mlp_by_hand():
    trunk = 9 * 4 + (4 + 9) * 4  # 36 + 52
    sigma, rgb = 4, 2 * 3
    upstream_colour = 4 * 4 + (4 + 3 + 3) * 2  # xyz_encoding_final, then dir_a over [feature, dir, appearance]
    assert field_macs_per_sample(TWO_LAYER, as_upstream=True) == trunk + sigma + upstream_colour + rgb == 134
    assert field_macs_per_sample(TWO_LAYER) == trunk + sigma + (4 + 3) * 2 + rgb == 112  # folded, shared appearance
    assert field_macs_per_sample(TWO_LAYER, shared_appearance=False) == 112 + 3 * 2
    assert field_flops_per_sample(TWO_LAYER) == 224


def test_paper_field_matches_the_performance_note():
    assert field_macs_per_sample(FieldConfig.paper(1), as_upstream=True) == 605_696  # performance.md §4.1


def _torch_flops(cell: MegaNeRFField, n: int, backward: bool, per_sample_appearance: bool = False) -> int:
    gen = torch.Generator().manual_seed(n)
    xyz = torch.rand(n, 3, generator=gen).requires_grad_(backward)
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=gen), dim=1).requires_grad_(backward)
    dim = cell.config.appearance_dim
    app = torch.zeros(n, dim) if per_sample_appearance else torch.zeros(dim)
    with FlopCounterMode(display=False) as counter:
        rgb, sigma = cell(xyz, dirs, app)
        if backward:
            (rgb.sum() + sigma.sum()).backward()
    return counter.get_total_flops()


@pytest.mark.parametrize("config", [TWO_LAYER, FieldConfig.edge(5), FieldConfig.edge_grid(5, (0, 0, 0), (1, 1, 1))],
                         ids=["two-layer", "edge", "edge-grid"])
def test_per_sample_count_equals_torch_flop_counter(config):
    torch.manual_seed(0)
    cell = MegaNeRFField(config).requires_grad_(False)
    per_sample = lambda **kw: (_torch_flops(cell, 300, **kw) - _torch_flops(cell, 100, **kw)) / 200  # noqa: E731
    assert per_sample(backward=False) == field_flops_per_sample(config)
    assert per_sample(backward=False, per_sample_appearance=True) == field_flops_per_sample(config, shared_appearance=False)
    assert per_sample(backward=True) == PASSES_FROZEN * field_flops_per_sample(config)  # frozen: input gradients only
    cell.requires_grad_(True)
    assert per_sample(backward=True) == PASSES_AUTOGRAD * field_flops_per_sample(config)


def test_refinement_cost_of_the_paper_as_published():
    cost = refinement_cost(FieldConfig.paper(1), preset("paper"), SamplingConfig(), passes=PASSES_AUTOGRAD, as_upstream=True)
    f = 2 * 605_696
    assert (cost.samples_per_ray, cost.rays_per_step, cost.steps) == (768, 2048, 500)
    assert cost.flops_per_step == 2048 * 768 * f * 3
    assert cost.flops_per_pose == 500 * 2048 * 768 * f * 3 + 2 * 2048 * 768 * f  # + residuals before and after
    assert cost.flops_per_pose == pytest.approx(2.86e15, rel=2e-3)  # performance.md §4.3


def test_refinement_cost_takes_samples_from_the_map_and_counts_best_appearance_renders():
    sampling = SamplingConfig(coarse_samples=10, fine_samples=6)
    cfg = preset("edge", coarse_samples=None, fine_samples=None, eval_rays=50, appearance="best", appearance_candidates=4)
    cost = refinement_cost(TWO_LAYER, cfg, sampling, steps=7)
    assert cost.samples_per_ray == 16 and cost.steps == 7 and cost.passes == PASSES_FROZEN
    assert cost.flops_per_pose == 7 * 256 * 16 * 224 * 2 + (2 + 4) * 50 * 16 * 224


def test_counter_counts_every_sample_once_per_cell_and_backward_when_it_happens():
    renderer = build_renderer(cells=1, coarse=6, fine=5)
    model = renderer.model.requires_grad_(False)
    f = field_flops_per_sample(model.cells[0].config)
    uv = torch.tensor([[10.5, 8.5], [20.5, 15.5], [30.5, 4.5]])
    pose = torch.as_tensor(c2w_at([-40.0, 5.0, 8.0])).requires_grad_(True)
    with FieldEvaluationCounter(model) as counter:
        rgb, _ = renderer.render_pixels(scene_camera(), pose, uv, 0)
        assert counter.samples == 3 * 11 and counter.forward_flops == 33 * f and counter.backward_flops == 0
        rgb.sum().backward()
        assert counter.backward_flops == 33 * f and counter.flops == 66 * f
        with torch.no_grad():
            renderer.render_pixels(scene_camera(), pose, uv, 0)
    assert counter.samples == 66 and counter.backward_flops == 33 * f
    renderer.render_pixels(scene_camera(), pose.detach(), uv, 0)  # closed: no longer counted
    assert counter.samples == 66


def test_counter_sees_blended_samples_in_every_cell():
    renderer = build_renderer(cells=2, coarse=6, fine=5)
    rng = np.random.default_rng(0)
    uv = torch.as_tensor(rng.uniform(0.5, 29.5, (40, 2)), dtype=torch.float32)
    with FieldEvaluationCounter(renderer.model) as counter, torch.no_grad():
        renderer.render_pixels(scene_camera(), torch.as_tensor(c2w_at([-40.0, 5.0, 10.0])), uv, 0)
    assert counter.samples > 40 * 11  # the camera looks at the boundary between the two cells (back = 0)
