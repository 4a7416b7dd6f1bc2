"""Compositing against a hand-computed three-sample ray."""

import math

import pytest
import torch

from latitude_edge.nerf.volume_rendering import composite


def test_three_samples_by_hand():
    depths = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    sigma = torch.tensor([[0.5, 1.0, 2.0]], dtype=torch.float64)
    colours = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    rgb, depth, weights = composite(depths, colours, sigma)
    a0, a1, a2 = 1 - math.exp(-0.5 * 1), 1 - math.exp(-1.0 * 2), 1.0  # last delta 1e10
    t1 = 1 - a0 + 1e-8
    t2 = t1 * (1 - a1 + 1e-8)
    w = [a0, t1 * a1, t2 * a2]
    assert weights[0].tolist() == pytest.approx(w, rel=1e-12)
    assert rgb[0].tolist() == pytest.approx(w, rel=1e-12)
    assert float(depth[0]) == pytest.approx(w[0] * 1 + w[1] * 2 + w[2] * 4, rel=1e-12)


def test_empty_space_is_black_and_last_delta_is_configurable():
    depths = torch.tensor([[0.5, 1.0]])
    rgb, depth, weights = composite(depths, torch.ones(1, 2, 3), torch.zeros(1, 2))
    assert torch.equal(rgb, torch.zeros(1, 3)) and torch.equal(depth, torch.zeros(1))
    _, _, w = composite(depths, torch.ones(1, 2, 3), torch.tensor([[0.0, 1.0]]), last_delta=1.0)
    assert w[0, 1] == pytest.approx(1 - math.exp(-1.0), rel=1e-6)
    with pytest.raises(ValueError, match="composite"):
        composite(depths, torch.ones(1, 3, 3), torch.zeros(1, 2))
