"""Cell routing: inverse-distance blend within the boundary margin, as upstream MegaNeRF."""

import numpy as np
import pytest
import torch

from latitude_edge.nerf.config import CellLayout, FieldConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.routing import routing_weights

LINE = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def layout(margin=1.15, cluster_2d=False, centroids=LINE):
    return CellLayout(centroids, (len(centroids), 1), margin, cluster_2d)


def test_margin_blend_is_normalised_inverse_distance():
    w = routing_weights(torch.tensor([[0.0, 0.48, 0.0]], dtype=torch.float64), layout())
    # d = (1.48, 0.48, 0.52); 0.52 <= 1.15 * 0.48 -> cells 1 and 2 blend by 1/d.
    assert torch.allclose(w, torch.tensor([[0.0, 0.52, 0.48]], dtype=torch.float64), atol=1e-7)


def test_cells_beyond_margin_get_zero_weight():
    w = routing_weights(torch.tensor([[0.0, 0.45, 0.0]]), layout())  # 0.55 > 1.15 * 0.45
    assert torch.equal(w, torch.tensor([[0.0, 1.0, 0.0]]))


def test_rows_sum_to_one_and_gradients_are_finite():
    xyz = (torch.rand(200, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1).requires_grad_(True)
    w = routing_weights(xyz, layout())
    assert torch.allclose(w.sum(1), torch.ones(200, dtype=torch.float64))
    assert torch.all(w >= 0)
    (w * torch.arange(3.0, dtype=torch.float64)).sum().backward()
    assert torch.all(torch.isfinite(xyz.grad)) and xyz.grad.abs().sum() > 0


def test_cluster_2d_ignores_altitude():
    base = torch.tensor([[0.0, 0.45, 0.1], [0.0, -0.3, -0.2]])
    lifted = base.clone()
    lifted[:, 0] = torch.tensor([-3.0, 5.0])
    assert torch.equal(routing_weights(base, layout(cluster_2d=True)), routing_weights(lifted, layout(cluster_2d=True)))


def test_centroid_altitude_zero_widens_the_margin_for_high_points():
    p = torch.tensor([[-1.0, 0.45, 0.0]], dtype=torch.float64)
    w3d = routing_weights(p, layout())
    w2d = routing_weights(p, layout(cluster_2d=True))
    assert torch.equal(w2d, torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64))
    d1, d2 = np.hypot(1.0, 0.45), np.hypot(1.0, 0.55)  # both within 1.15 d_min once altitude counts
    expected = np.array([0.0, 1 / d1, 1 / d2]) / (1 / d1 + 1 / d2)
    assert np.allclose(w3d.numpy()[0], expected, atol=1e-7)


def test_margin_one_is_hard_argmin():
    xyz = torch.rand(100, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    w = routing_weights(xyz, layout(margin=1.0))
    d = torch.cdist(xyz, torch.tensor(LINE, dtype=torch.float32))
    assert torch.equal(w, torch.nn.functional.one_hot(d.argmin(1), 3).float())


def test_cell_subset_routes_among_the_subset_only():
    w = routing_weights(torch.tensor([[0.0, 0.1, 0.0], [0.0, 0.9, 0.0]]), layout(), cells=[2, 0])
    assert torch.equal(w[:, 1], torch.zeros(2))
    assert torch.equal(w[1], torch.tensor([0.0, 0.0, 1.0]))
    assert torch.allclose(w.sum(1), torch.ones(2))
    with pytest.raises(ValueError, match="cells"):
        routing_weights(torch.zeros(1, 3), layout(), cells=[3])


class CountingField(MegaNeRFField):
    """Records how many points each call sees."""

    def __init__(self, config):
        super().__init__(config)
        self.seen = []

    def forward(self, xyz, *args, **kw):
        self.seen.append(xyz.shape[0])
        return super().forward(xyz, *args, **kw)


def test_mega_nerf_blends_after_activation_and_runs_cells_on_their_points_only():
    torch.manual_seed(0)
    cfg = FieldConfig(xyz_bands=2, dir_bands=1, layers=2, layer_dim=8, skip_layers=(1,), colour_dim=8,
                      appearance_dim=2, appearance_count=2)
    lay = layout()
    model = MegaNeRF(lay, [CountingField(cfg) for _ in range(3)])
    xyz = torch.tensor([[0.0, 0.48, 0.0], [0.0, -0.9, 0.1], [0.2, 0.05, 0.0], [0.0, 0.47, 0.0]])
    dirs = torch.nn.functional.normalize(torch.randn(4, 3), dim=1)
    app = torch.tensor([0, 1, 1, 0])
    rgb, sigma = model(xyz, dirs, app, chunk=1)
    w = routing_weights(xyz, lay)
    expect_rgb, expect_sigma = torch.zeros(4, 3), torch.zeros(4)
    for c, cell in enumerate(model.cells):
        r, s = MegaNeRFField.forward(cell, xyz, dirs, app)
        expect_rgb += w[:, c:c + 1] * r
        expect_sigma += w[:, c] * s
    assert torch.allclose(rgb, expect_rgb, atol=1e-6) and torch.allclose(sigma, expect_sigma, atol=1e-6)
    points_per_cell = [sum(cell.seen) for cell in model.cells]
    assert points_per_cell == [int(n) for n in (w > 0).sum(0)] == [1, 3, 2]
    assert max(n for cell in model.cells for n in cell.seen) == 1  # chunk = 1 point per call
    with pytest.raises(ValueError, match="centroids"):
        MegaNeRF(lay, list(model.cells)[:2])
