"""Field layout (upstream parameter names/shapes), positional encoding and band weights."""

import pytest
import torch

from latitude_edge.nerf.config import FieldConfig
from latitude_edge.nerf.encoding import positional_encoding
from latitude_edge.nerf.field import MegaNeRFField

# upstream.md §1.1: foreground NeRF state dict with the paper defaults.
UPSTREAM_SHAPES = {
    "xyz_encodings.0.0.weight": (256, 75), "xyz_encodings.0.0.bias": (256,),
    **{f"xyz_encodings.{i}.0.weight": (256, 256) for i in (1, 2, 3, 5, 6, 7)},
    **{f"xyz_encodings.{i}.0.bias": (256,) for i in (1, 2, 3, 5, 6, 7)},
    "xyz_encodings.4.0.weight": (256, 331), "xyz_encodings.4.0.bias": (256,),
    "xyz_encoding_final.weight": (256, 256), "xyz_encoding_final.bias": (256,),
    "dir_a_encoding.0.weight": (128, 331), "dir_a_encoding.0.bias": (128,),
    "sigma.weight": (1, 256), "sigma.bias": (1,),
    "rgb.weight": (3, 128), "rgb.bias": (3,),
}


def tiny_config(**kw) -> FieldConfig:
    base = dict(xyz_bands=3, dir_bands=2, layers=3, layer_dim=16, skip_layers=(2,), colour_dim=8,
                appearance_dim=4, appearance_count=5)
    return FieldConfig(**{**base, **kw})


@pytest.mark.parametrize("n_images", [1, 37])
def test_paper_profile_matches_upstream_state_dict(n_images):
    field = MegaNeRFField(FieldConfig.paper(n_images))
    shapes = {k: tuple(v.shape) for k, v in field.state_dict().items()}
    assert shapes == {**UPSTREAM_SHAPES, "embedding_a.weight": (n_images, 48)}
    assert sum(p.numel() for p in field.parameters()) == 608_132 + 48 * n_images


def test_background_layout_takes_four_input_dims():
    shapes = {k: tuple(v.shape) for k, v in MegaNeRFField(FieldConfig(xyz_dim=4, appearance_count=2)).state_dict().items()}
    assert shapes["xyz_encodings.0.0.weight"] == (256, 100)
    assert shapes["xyz_encodings.4.0.weight"] == (256, 356)


def test_encoding_layout_is_upstream_interleaved_without_pi():
    x = torch.tensor([[0.1, -0.2, 0.3], [1.0, 2.0, -3.0]], dtype=torch.float64)
    pe = positional_encoding(x, 3)
    assert pe.shape == (2, 3 + 2 * 3 * 3)
    assert torch.equal(pe[:, :3], x)
    for k in range(3):
        block = pe[:, 3 + 6 * k: 3 + 6 * (k + 1)]
        assert torch.allclose(block[:, :3], torch.sin(2.0 ** k * x))
        assert torch.allclose(block[:, 3:], torch.cos(2.0 ** k * x))
    assert torch.equal(positional_encoding(x, 0), x)


def test_band_weights_scale_whole_bands_and_leave_raw_x():
    x = torch.randn(4, 3, generator=torch.Generator().manual_seed(0))
    w = torch.tensor([1.0, 0.25, 0.0])
    full, weighted = positional_encoding(x, 3), positional_encoding(x, 3, w)
    assert torch.equal(weighted[:, :3], x)
    for k in range(3):
        sl = slice(3 + 6 * k, 3 + 6 * (k + 1))
        assert torch.allclose(weighted[:, sl], w[k] * full[:, sl])
    assert torch.equal(positional_encoding(x, 3, torch.ones(3)), full)
    with pytest.raises(ValueError, match="band_weights"):
        positional_encoding(x, 3, torch.ones(2))


def test_forward_matches_hand_written_upstream_forward():
    torch.manual_seed(0)
    cfg = tiny_config()
    field = MegaNeRFField(cfg)
    sd = field.state_dict()
    xyz, dirs = torch.randn(6, 3), torch.nn.functional.normalize(torch.randn(6, 3), dim=1)
    idx = torch.tensor([0, 1, 2, 3, 4, 0])
    rgb, sigma = field(xyz, dirs, idx)

    lin = lambda name, h: h @ sd[f"{name}.weight"].T + sd[f"{name}.bias"]
    pe = positional_encoding(xyz, 3)
    h = torch.relu(lin("xyz_encodings.0.0", pe))
    h = torch.relu(lin("xyz_encodings.1.0", h))
    h = torch.relu(lin("xyz_encodings.2.0", torch.cat([pe, h], 1)))
    sigma_ref = torch.log1p(torch.exp(lin("sigma", h)[:, 0] - 1))
    colour_in = torch.cat([lin("xyz_encoding_final", h), positional_encoding(dirs, 2), sd["embedding_a.weight"][idx]], 1)
    rgb_ref = torch.sigmoid(lin("rgb", torch.relu(lin("dir_a_encoding.0", colour_in))))
    assert torch.allclose(rgb, rgb_ref, atol=1e-6) and torch.allclose(sigma, sigma_ref, atol=1e-6)
    assert torch.allclose(field.density(xyz), sigma_ref, atol=1e-6)
    assert torch.all((rgb > 0) & (rgb < 1)) and torch.all(sigma > 0)


def test_appearance_vectors_equal_indices_and_carry_gradients():
    torch.manual_seed(1)
    field = MegaNeRFField(tiny_config())
    xyz, dirs = torch.randn(5, 3), torch.nn.functional.normalize(torch.randn(5, 3), dim=1)
    by_index, _ = field(xyz, dirs, torch.full((5,), 2))
    vec = field.embedding_a.weight[2].detach().clone().requires_grad_(True)
    by_vector, _ = field(xyz, dirs, vec)
    assert torch.allclose(by_index, by_vector)
    by_vector.sum().backward()
    assert vec.grad is not None and vec.grad.abs().sum() > 0
    shared_index, _ = field(xyz, dirs, torch.tensor(2))
    assert torch.allclose(shared_index, by_index)
    with pytest.raises(ValueError, match="appearance"):
        field(xyz, dirs, torch.full((5,), 5))
    with pytest.raises(ValueError, match="appearance"):
        field(xyz, dirs, torch.zeros(5, 3))


def test_appearance_does_not_change_density_and_sigma_noise_only_when_asked():
    torch.manual_seed(2)
    field = MegaNeRFField(tiny_config())
    xyz, dirs = torch.randn(7, 3), torch.nn.functional.normalize(torch.randn(7, 3), dim=1)
    rgb0, s0 = field(xyz, dirs, torch.zeros(7, dtype=torch.long))
    rgb1, s1 = field(xyz, dirs, torch.ones(7, dtype=torch.long))
    assert torch.equal(s0, s1) and not torch.allclose(rgb0, rgb1)
    assert torch.equal(field(xyz, dirs, torch.tensor(0))[1], s0)
    _, noisy = field(xyz, dirs, torch.tensor(0), sigma_noise=True)
    assert torch.all(noisy >= s0) and not torch.allclose(noisy, s0)


def test_relu_density_and_band_weights_reach_the_trunk():
    torch.manual_seed(3)
    field = MegaNeRFField(tiny_config(shifted_softplus=False))
    xyz, dirs = torch.randn(50, 3), torch.nn.functional.normalize(torch.randn(50, 3), dim=1)
    _, sigma = field(xyz, dirs, torch.tensor(0))
    raw = field.sigma(field._trunk(xyz, None))[:, 0]
    assert torch.equal(sigma, torch.relu(raw))
    low = field.density(xyz, torch.tensor([1.0, 0.0, 0.0]))
    assert not torch.allclose(low, field.density(xyz))
    with pytest.raises(ValueError, match="xyz"):
        field.density(torch.zeros(3, 4))
