"""End-to-end rendering against an independent float64 NumPy re-implementation of upstream,
pose gradients, determinism and the metric front end."""

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.frames import Normalisation
from latitude_edge.nerf.config import CellLayout, FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.precision import field_precision
from latitude_edge.nerf.renderer import MapRenderer, render_rays
from latitude_edge.nerf.routing import routing_weights
from latitude_edge.nerf.sampling import ray_bounds

CFG = FieldConfig(xyz_bands=3, dir_bands=2, layers=3, layer_dim=16, skip_layers=(2,), colour_dim=8,
                  appearance_dim=3, appearance_count=2)
LAYOUT = CellLayout(np.array([[0.0, -0.1, 0.0], [0.0, 0.1, 0.05]]), (2, 1), 1.15, False)
SAMPLING = SamplingConfig(coarse_samples=12, fine_samples=12, near=0.01, far=2.0, altitude_range=(-0.3, 0.25))
NORM = Normalisation(np.array([5.0, -3.0, 2.0]), 50.0)
CAMERA = PinholeCamera(8, 6, 6.0, 7.0, 4.2, 2.9)


def make_model(seed=0, dtype=torch.float32):
    torch.manual_seed(seed)
    cells = [MegaNeRFField(CFG) for _ in range(2)]
    with torch.no_grad():
        for cell in cells:  # denser than the default init so that fine sampling matters
            cell.sigma.bias.fill_(1.5)
    return MegaNeRF(LAYOUT, cells).to(dtype)


def pose():
    """Metric c2w looking down (camera -z = world +x) with a tilt, 30 m above the origin."""
    a = 0.3
    r_down = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # camera z back = world -x
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return np.concatenate([r_down @ tilt, np.array([[5.0 - 30.0], [-1.0], [4.0]])], 1)


# --- independent reference (float64 NumPy, one ray at a time) -------------------------------

def ref_pe(x, bands):
    out = [x]
    for k in range(bands):
        out += [np.sin(2.0 ** k * x), np.cos(2.0 ** k * x)]
    return np.concatenate(out)


def ref_cell(sd, x, d, a):
    lin = lambda name, h: sd[f"{name}.weight"] @ h + sd[f"{name}.bias"]
    pe = ref_pe(x, CFG.xyz_bands)
    h = pe
    for i in range(CFG.layers):
        h = np.maximum(lin(f"xyz_encodings.{i}.0", np.concatenate([pe, h]) if i in CFG.skip_layers else h), 0)
    sigma = np.log1p(np.exp(lin("sigma", h)[0] - 1))
    c = np.concatenate([lin("xyz_encoding_final", h), ref_pe(d, CFG.dir_bands), sd["embedding_a.weight"][a]])
    rgb = 1 / (1 + np.exp(-lin("rgb", np.maximum(lin("dir_a_encoding.0", c), 0))))
    return rgb, sigma


def ref_point(sds, x, d, a):
    dist = np.linalg.norm(LAYOUT.centroids.astype(np.float64) - x, axis=1)
    inv = np.where(dist > 1.15 * dist.min(), 0.0, 1 / (dist + 1e-8))
    w = inv / inv.sum()
    outs = [ref_cell(sd, x, d, a) for sd in sds]
    return sum(wi * o[0] for wi, o in zip(w, outs)), sum(wi * o[1] for wi, o in zip(w, outs))


def ref_composite(z, rgb, sigma):
    delta = np.append(np.diff(z), 1e10)
    alpha = 1 - np.exp(-delta * sigma)
    t, weights = 1.0, []
    for a in alpha:
        weights.append(a * t)
        t *= 1 - a + 1e-8
    weights = np.array(weights)
    return weights @ rgb, weights @ z, weights


def ref_render_pixel(sds, c2w_m, u, v, a):
    d_cam = np.array([(u - CAMERA.cx) / CAMERA.fx, -(v - CAMERA.cy) / CAMERA.fy, -1.0])
    d = c2w_m[:, :3] @ (d_cam / np.linalg.norm(d_cam))
    d /= np.linalg.norm(d)
    o = (c2w_m[:, 3] - NORM.origin_drb) / NORM.pose_scale_factor
    near, far = SAMPLING.near, SAMPLING.far
    top, ground = SAMPLING.altitude_range
    if o[0] < top and d[0] > 0:
        near = max((top - o[0]) / d[0], SAMPLING.near)
    if o[0] < ground and d[0] > 0:
        far = min((ground - o[0]) / d[0], SAMPLING.far)
    far = max(near, far)
    s = np.linspace(0, 1, SAMPLING.coarse_samples)
    zc = near * (1 - s) + far * s
    raw_c = [ref_point(sds, o + z * d, d, a) for z in zc]
    _, _, wc = ref_composite(zc, np.array([r for r, _ in raw_c]), np.array([q for _, q in raw_c]))
    mids = 0.5 * (zc[1:] + zc[:-1])
    pdf = wc[1:-1] + 1e-8
    cdf = np.concatenate([[0.0], np.cumsum(pdf / pdf.sum())])
    zf = []
    for uu in np.linspace(0, 1, SAMPLING.fine_samples):
        i = np.searchsorted(cdf, uu, side="right")
        lo, hi = max(i - 1, 0), min(i, len(mids) - 1)
        den = cdf[hi] - cdf[lo]
        den = 1.0 if den < 1e-8 else den
        zf.append(mids[lo] + (uu - cdf[lo]) / den * (mids[hi] - mids[lo]))
    raw = raw_c + [ref_point(sds, o + z * d, d, a) for z in zf]
    z_all = np.concatenate([zc, zf])
    order = np.argsort(z_all, kind="stable")
    rgb, depth, _ = ref_composite(z_all[order], np.array([raw[i][0] for i in order]), np.array([raw[i][1] for i in order]))
    return rgb, depth * NORM.pose_scale_factor


def test_render_pixels_matches_the_independent_reference():
    model = make_model(dtype=torch.float64)
    sds = [{k: v.numpy() for k, v in cell.state_dict().items()} for cell in model.cells]
    renderer = MapRenderer(model, NORM, SAMPLING)
    uv = torch.tensor([[0.5, 0.5], [4.0, 3.0], [7.5, 5.5], [2.5, 4.5], [6.1, 1.3]], dtype=torch.float64)
    with torch.no_grad():
        rgb, depth_m = renderer.render_pixels(CAMERA, torch.tensor(pose()), uv, 1)
        out = render_rays(model, *renderer.rays(CAMERA, pose(), uv), torch.tensor(1), SAMPLING)
    for i, (u, v) in enumerate(uv.tolist()):
        ref_rgb, ref_depth = ref_render_pixel(sds, pose(), u, v, 1)
        assert np.allclose(rgb[i].numpy(), ref_rgb, atol=1e-9), i
        assert abs(float(depth_m[i]) - ref_depth) < 1e-7, i
    # the case exercises slab clipping, blending between both cells and non-uniform fine samples
    origins, dirs = renderer.rays(CAMERA, pose(), uv)
    near, far = ray_bounds(origins, dirs, SAMPLING)
    assert torch.all(near > SAMPLING.near) and torch.all(far < SAMPLING.far)
    w = routing_weights((origins[:, None] + dirs[:, None] * out.depths[..., None]).reshape(-1, 3), LAYOUT)
    assert torch.any((w[:, 0] > 0) & (w[:, 1] > 0))
    assert out.weights.shape == (5, 24) and float(out.coarse_weights.max()) > 0.2


def test_render_image_is_deterministic_and_equals_render_pixels():
    model = make_model()
    renderer = MapRenderer(model, NORM, SAMPLING, chunk=37)
    rgb, depth = renderer.render_image(CAMERA, pose(), 0)
    assert rgb.shape == (6, 8, 3) and depth.shape == (6, 8) and rgb.dtype == depth.dtype == np.float32
    assert np.array_equal(rgb, renderer.render_image(CAMERA, pose(), 0)[0])
    other_chunk, _ = MapRenderer(model, NORM, SAMPLING).render_image(CAMERA, pose(), 0)
    assert np.allclose(rgb, other_chunk, atol=1e-6)
    px_rgb, px_depth = renderer.render_pixels(CAMERA, torch.tensor(pose()), CAMERA.pixel_grid(), 0)
    assert np.allclose(px_rgb.detach().numpy().reshape(6, 8, 3), rgb, atol=1e-6)
    assert np.allclose(px_depth.detach().numpy().reshape(6, 8), depth, atol=1e-4)
    near, far = ray_bounds(*renderer.rays(CAMERA, pose(), None), SAMPLING)
    assert np.all(depth >= near.reshape(6, 8).numpy() * 50 - 1e-3) and np.all(depth <= far.reshape(6, 8).numpy() * 50 + 1e-3)


def test_training_mode_is_stochastic_and_seeded():
    model = make_model()
    o = torch.tensor([[-0.5, 0.0, 0.0]]).expand(4, 3)
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.1, 0.0], [1.0, -0.2, 0.1], [1.0, 0.0, 0.3], [0.5, 0.5, 0.0]]), dim=1)

    def run(seed, training):
        torch.manual_seed(seed)
        return render_rays(model, o, d, torch.tensor([0, 1, 1, 0]), SAMPLING, training=training,
                           generator=torch.Generator().manual_seed(seed)).rgb

    assert torch.equal(run(0, True), run(0, True)) and not torch.allclose(run(0, True), run(1, True))
    assert torch.equal(run(0, False), run(1, False))


def test_per_ray_appearance_vectors_equal_indices():
    model = make_model()
    single = MegaNeRF(CellLayout(np.zeros((1, 3)), (1, 1)), [model.cells[0]])
    o = torch.tensor([[-0.5, 0.0, 0.0]]).expand(3, 3)
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.1, 0.0], [1.0, -0.2, 0.1], [1.0, 0.0, 0.3]]), dim=1)
    idx = torch.tensor([1, 0, 1])
    with torch.no_grad():
        by_index = render_rays(single, o, d, idx, SAMPLING).rgb
        by_vector = render_rays(single, o, d, single.cells[0].embedding_a.weight[idx], SAMPLING).rgb
    assert torch.allclose(by_index, by_vector, atol=1e-6)
    assert render_rays(single, o[:0], d[:0], idx[:0], SAMPLING).rgb.shape == (0, 3)


def test_pose_gradient_is_finite_nonzero_and_skips_frozen_weights():
    model = make_model()
    model.requires_grad_(False)
    renderer = MapRenderer(model, NORM, SAMPLING)
    c2w = torch.tensor(pose(), requires_grad=True)
    rgb, depth_m = renderer.render_pixels(CAMERA, c2w, CAMERA.pixel_grid()[::5], 1)
    assert rgb.requires_grad and depth_m.requires_grad
    (rgb.square().sum() + 1e-3 * depth_m.sum()).backward()
    assert torch.all(torch.isfinite(c2w.grad)) and c2w.grad.abs().sum() > 0
    assert all(p.grad is None for p in model.parameters())


def test_pose_gradient_matches_finite_differences_without_fine_samples():
    model = make_model(dtype=torch.float64)
    model.requires_grad_(False)
    sampling = SamplingConfig(coarse_samples=24, fine_samples=0, near=0.01, far=2.0, altitude_range=(-0.3, 0.25))
    renderer = MapRenderer(model, NORM, sampling)
    uv = CAMERA.pixel_grid(torch.float64)[::3]

    def loss(c2w):
        rgb, depth_m = renderer.render_pixels(CAMERA, c2w, uv, 0)
        return rgb.sum() + 1e-2 * depth_m.sum()

    c2w = torch.tensor(pose(), requires_grad=True)
    loss(c2w).backward()
    direction = torch.randn(3, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    direction[:, 3] *= 2.0  # metres
    eps = 1e-5
    fd = (loss(torch.tensor(pose()) + eps * direction) - loss(torch.tensor(pose()) - eps * direction)) / (2 * eps)
    assert float((c2w.grad * direction).sum()) == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_appearance_vector_gradient_and_band_weights():
    model = make_model()
    model.requires_grad_(False)
    renderer = MapRenderer(model, NORM, SAMPLING)
    vec = model.cells[0].embedding_a.weight[1].clone().requires_grad_(True)
    uv = CAMERA.pixel_grid()[:6]
    rgb, _ = renderer.render_pixels(CAMERA, torch.tensor(pose()), uv, vec)
    rgb.sum().backward()
    assert vec.grad.abs().sum() > 0
    low, _ = renderer.render_pixels(CAMERA, torch.tensor(pose()), uv, 1, torch.tensor([1.0, 0.0, 0.0]), torch.tensor([1.0, 0.0]))
    assert not torch.allclose(low, rgb.detach())
    with pytest.raises(ValueError, match="c2w"):
        renderer.render_pixels(CAMERA, torch.eye(4), uv, 1)


def test_cells_near_and_cell_subset():
    model = make_model()
    renderer = MapRenderer(model, NORM, SAMPLING)
    right_cell = NORM.points_to_metric(np.array([-0.8, 0.1, 0.05]))  # high above centroid 1
    assert renderer.cells_near(right_cell, 1.0) == [1]
    assert renderer.cells_near(right_cell, 0.25 * 50) == [0, 1]
    uv = CAMERA.pixel_grid()[:4]
    only0, _ = renderer.render_pixels(CAMERA, torch.tensor(pose()), uv, 0, cells=[0])
    both, _ = renderer.render_pixels(CAMERA, torch.tensor(pose()), uv, 0)
    assert not torch.allclose(only0, both)


def test_bfloat16_field_precision_is_close_float32_out_and_scoped():
    renderer = MapRenderer(make_model().requires_grad_(False), NORM, SAMPLING)
    uv = torch.tensor([[0.5, 0.5], [3.2, 2.7], [7.5, 5.5], [4.0, 1.0]], dtype=torch.float64)
    exact = renderer.render_pixels(CAMERA, pose(), uv, 1)
    with field_precision("bfloat16"):
        low = renderer.render_pixels(CAMERA, pose(), uv, 1)
    after = renderer.render_pixels(CAMERA, pose(), uv, 1)
    assert [t.dtype for t in low] == [torch.float32, torch.float32]
    rgb_err = (low[0] - exact[0]).abs()
    assert 0 < rgb_err.max() < 0.02  # bfloat16 really ran, and stays close
    assert ((low[1] - exact[1]).abs() / exact[1]).max() < 0.02
    for a, b in zip(after, exact):  # the context did not outlive its block
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="precision: expected one of float32, bfloat16, got 'half'"):
        field_precision("half")
