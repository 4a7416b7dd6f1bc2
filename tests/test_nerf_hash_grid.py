"""The hash-grid encoding: indexing, trilinear blend, gradients, level weights, field and config."""

import math

import numpy as np
import pytest
import torch

from latitude_edge.nerf.band_schedules import hard_mask
from latitude_edge.nerf.config import FieldConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.hash_grid import HashGrid, level_resolutions
from latitude_export.nerf_training.grid import cell_boxes, grid_layout

BOX = ((0.0, -1.0, -0.5), (0.5, 1.0, 1.5))  # side 2: a unit step in the box is 2 normalised units


def grid(levels=3, log2_table=10, base=4, finest=64) -> HashGrid:
    torch.manual_seed(0)
    g = HashGrid(levels, log2_table, base, finest, *BOX)
    with torch.no_grad():
        g.table.normal_()
    return g


def vertex_row(g: HashGrid, level: int, v: tuple[int, int, int]) -> int:
    """The table row of vertex ``v`` on ``level``, computed independently of the module."""
    r = g.resolutions[level]
    if (r + 1) ** 3 <= g.rows_per_level:
        local = v[0] + v[1] * (r + 1) + v[2] * (r + 1) ** 2
    else:
        local = (v[0] * 1) ^ (v[1] * 2654435761) ^ (v[2] * 805459861)
    return level * g.rows_per_level + local % g.rows_per_level


def test_resolutions_grow_geometrically_between_base_and_finest():
    assert level_resolutions(5, 16, 256) == [16, 32, 64, 128, 256]
    assert level_resolutions(1, 8, 512) == [8]


def test_a_vertex_reads_its_own_row_on_dense_and_hashed_levels():
    g = grid(levels=3, log2_table=10, base=4, finest=64)  # 5^3 fits 1024 rows, 17^3 and 65^3 do not
    lo, side = torch.tensor(BOX[0]), 2.0
    for level, r in enumerate(g.resolutions):
        for v in [(0, 0, 0), (1, 2, 0), (r // 4, r // 2, r // 3)]:  # the down side is a quarter of the box
            xyz = lo + torch.tensor(v, dtype=torch.float32) * side / r
            out = g(xyz[None]).view(3, 2)[level]
            assert torch.allclose(out, g.table[vertex_row(g, level, v)], atol=1e-5), (level, v)


def test_between_vertices_the_blend_is_trilinear():
    g = grid(levels=1, base=4, finest=4)
    lo = torch.tensor(BOX[0])
    f = torch.tensor([0.25, 0.5, 0.8])
    out = g((lo + (torch.tensor([0.0, 1.0, 2.0]) + f) * 2.0 / 4)[None])[0]
    expected = torch.zeros(2)
    for corner in range(8):
        bits = [(corner >> 2) & 1, (corner >> 1) & 1, corner & 1]
        weight = math.prod(float(f[a]) if bits[a] else 1 - float(f[a]) for a in range(3))
        expected += weight * g.table[vertex_row(g, 0, (bits[0], 1 + bits[1], 2 + bits[2]))]
    assert torch.allclose(out, expected, atol=1e-5)


def test_points_outside_the_box_are_clamped_onto_it():
    g = grid()
    inside = torch.tensor([[0.5, 1.0, 0.2]])
    assert torch.allclose(g(torch.tensor([[0.9, 3.0, 0.2]])), g(inside))


def test_gradients_match_finite_differences_for_table_and_positions():
    g = grid(levels=2, log2_table=8, base=3, finest=9).double()
    xyz = torch.tensor([[0.21, -0.33, 0.41], [0.05, 0.62, 1.1]], dtype=torch.float64, requires_grad=True)
    table = g.table.detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda t, x: torch.func.functional_call(g, {"table": t}, (x,)),
                                    (table, xyz), eps=1e-6, atol=1e-5)


def test_level_weights_follow_the_band_each_level_resolves():
    g = grid(levels=4, log2_table=12, base=2, finest=16)
    k = g.equivalent_bands()
    assert torch.allclose(k, torch.log2(math.pi * torch.tensor([2.0, 4.0, 8.0, 16.0], dtype=torch.float64) / 2.0))
    bands = 6
    for fraction in (0.0, 0.3, 0.6, 1.0):
        w = g.level_weights(hard_mask(bands, fraction))
        mask = hard_mask(bands, fraction)
        for level in range(4):  # a level between two bands gets the linear blend of their weights
            lo = math.floor(float(k[level]))
            frac = float(k[level]) - lo
            w_lo = 1.0 if lo < 0 else float(mask[min(lo, bands - 1)])
            w_hi = float(mask[min(lo + 1, bands - 1)])
            assert float(w[level]) == pytest.approx((1 - frac) * w_lo + frac * w_hi), (fraction, level)
    assert torch.equal(g.level_weights(torch.ones(bands)), torch.ones(4))


def test_band_weights_scale_each_level_of_the_encoding():
    g = grid(levels=3)
    xyz = torch.tensor([[0.2, 0.1, 0.3]])
    weights = torch.tensor([1.0, 0.0, 0.5, 0.25, 0.0, 1.0])
    scale = g.level_weights(weights)
    assert torch.allclose(g(xyz, weights).view(3, 2), g(xyz).view(3, 2) * scale[:, None])


def test_field_with_a_grid_appends_its_features_to_the_trunk_input():
    config = FieldConfig(xyz_bands=3, dir_bands=2, layers=3, layer_dim=16, skip_layers=(2,), colour_dim=8,
                         appearance_dim=4, appearance_count=5, grid_levels=3, grid_log2_table=8,
                         grid_base_resolution=4, grid_finest_resolution=32, grid_min=BOX[0], grid_max=BOX[1])
    field = MegaNeRFField(config)
    shapes = {k: tuple(v.shape) for k, v in field.state_dict().items()}
    assert shapes["grid.table"] == (3 * 256, 2)
    assert shapes["xyz_encodings.0.0.weight"] == (16, 21 + 6)
    assert shapes["xyz_encodings.2.0.weight"] == (16, 16 + 21 + 6)
    xyz = torch.tensor([[0.1, 0.2, 0.3], [0.3, -0.5, 1.0]], requires_grad=True)
    dirs = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -1.0]]), dim=1)
    rgb, sigma = field(xyz, dirs, torch.tensor([0, 4]))
    (rgb.sum() + sigma.sum()).backward()
    assert field.grid.table.grad.abs().sum() > 0 and xyz.grad.abs().sum() > 0


def test_grid_config_round_trips_and_grid_less_configs_keep_their_keys():
    config = FieldConfig.edge_grid(7, BOX[0], BOX[1])
    d = config.to_dict()
    assert d["grid_levels"] == 16 and d["grid_min"] == list(BOX[0])
    assert FieldConfig.from_dict(d) == config
    plain = FieldConfig.edge(7).to_dict()
    assert not any(k.startswith("grid_") for k in plain)
    assert FieldConfig.from_dict(plain).grid_levels == 0


@pytest.mark.parametrize("change, field", [
    (dict(grid_min=(0.0, 0.0, 1.0), grid_max=(1.0, 1.0, 1.0)), "grid_min / grid_max"),
    (dict(grid_base_resolution=64, grid_finest_resolution=32), "grid_base_resolution"),
    (dict(grid_log2_table=30), "grid_log2_table"),
    (dict(xyz_dim=4), "grid_levels"),
    (dict(grid_levels=128, grid_log2_table=24), "exceed 2\\^31 table rows"),
])
def test_bad_grid_configs_are_refused_by_name(change, field):
    with pytest.raises(ValueError, match=field):
        FieldConfig.edge_grid(3, BOX[0], BOX[1]).replace(**change)


def test_cell_boxes_cover_each_cell_s_share_of_the_cameras_with_overlap():
    cameras = np.array([[0.0, -1.0, -2.0], [0.1, 1.0, 2.0], [0.05, 0.0, 0.0]])
    layout = grid_layout(cameras, (2, 2))
    boxes = cell_boxes(cameras, (2, 2), (0.02, 0.4), pad=0.25)
    assert len(boxes) == 4
    for centroid, (lo, hi) in zip(layout.centroids, boxes):
        assert (lo[0], hi[0]) == (0.02, 0.4)  # the altitude slab, down
        assert lo[1] < centroid[1] < hi[1] and lo[2] < centroid[2] < hi[2]
        assert hi[1] - lo[1] == pytest.approx(1.5) and hi[2] - lo[2] == pytest.approx(3.0)  # a cell + 2 x 25 %
    assert boxes[0][0][1:] == pytest.approx((-1.25, -2.5)) and boxes[3][1][1:] == pytest.approx((1.25, 2.5))
    assert boxes[0][1][2] - boxes[1][0][2] == pytest.approx(1.0)  # neighbours overlap by half a cell width
