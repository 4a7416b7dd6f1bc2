"""Pyramids, patch selection, keyframe construction, and a keyframe rendered through a tiny field."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.frames import Normalisation
from latitude_edge.geometry import se3_exp
from latitude_edge.nerf.config import CellLayout, FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.renderer import MapRenderer
from latitude_edge.sim.city_renderer import look_at
from latitude_edge.tracking.aligner import AlignConfig, align
from latitude_edge.tracking.keyframe import (KeyframeConfig, keyframe_from_rgbd, keyframe_from_samples, reproject_guide,
                                             keyframe_pixels, patch_pixels, render_keyframe, select_patches)
from latitude_edge.tracking.pyramid import Pyramid, grey_image, luma, sample
from latitude_edge.tracking.tracker import pose_difference

SMALL = PinholeCamera(64, 32, 32.0, 32.0, 32.0, 16.0)


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth random RGB texture (H, W, 3) float32 in [0, 1]."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((h // 4 + 2, w // 4 + 2, 3)).astype(np.float32)
    return np.kron(coarse, np.ones((4, 4, 1), np.float32))[:h, :w]


def test_box_pyramid_coordinates_and_gradients():
    u = np.arange(64) + 0.5
    v = np.arange(32) + 0.5
    grey = (0.01 * u[None, :] + 0.003 * v[:, None]).astype(np.float32)  # a linear ramp in level-0 units
    pyr = Pyramid.build(grey, 3)
    assert [(lv.width, lv.height) for lv in pyr.levels] == [(64, 32), (32, 16), (16, 8)]
    uv0 = np.array([[20.3, 10.7], [33.0, 17.25], [40.5, 12.5]])
    for level, lv in enumerate(pyr.levels):
        values, ok = sample(lv, uv0 / 2**level)
        assert ok.all()
        np.testing.assert_allclose(values[:, 0], 0.01 * uv0[:, 0] + 0.003 * uv0[:, 1], atol=1e-6)
        np.testing.assert_allclose(values[:, 1:], np.tile([0.01 * 2**level, 0.003 * 2**level], (3, 1)), atol=1e-6)
    values, ok = sample(pyr.levels[0], np.array([[0.6, 10.0], [63.0, 10.0], [10.0, 31.9]]))
    assert not ok.any() and not values.any()


def test_pyramid_crops_and_converts():
    rgb = _texture(34, 70)
    pyr = Pyramid.build((rgb * 255).round().astype(np.uint8), 3)
    assert pyr.size == (68, 32)
    np.testing.assert_allclose(pyr.levels[0].intensity, luma(rgb)[:32, :68], atol=3e-3)
    np.testing.assert_allclose(pyr.levels[1].intensity[3, 5], pyr.levels[0].intensity[6:8, 10:12].mean(), atol=1e-6)
    with pytest.raises(ValueError, match="frame: expected an"):
        grey_image(np.zeros((4, 4, 2)), "frame")
    with pytest.raises(ValueError, match="dtype"):
        grey_image(np.zeros((4, 4), np.int32))
    with pytest.raises(ValueError, match="finite"):
        grey_image(np.full((8, 8), np.nan, np.float32))
    with pytest.raises(ValueError, match="too small"):
        Pyramid.build(np.zeros((12, 64), np.float32), 3)


def test_patches_prefer_texture_and_spread_over_the_image():
    rgb = _texture(96, 192)
    rgb[:, :96] = 0.5  # the left half is flat
    config = KeyframeConfig(levels=3, patches=64)
    patches = select_patches(Pyramid.build(rgb, 3), config)
    assert 0 < len(patches) <= 64
    assert (patches[:, 0] * 4 >= 96 - 4).all()  # nothing on the flat half (a patch may touch its edge)
    np.testing.assert_array_equal(patches, select_patches(Pyramid.build(rgb, 3), config))
    uniform = select_patches(Pyramid.build(_texture(96, 192, seed=1), 3), config)
    counts = np.zeros((4, 4), int)  # over a 4 x 4 grid of the 48 x 24 patch positions
    np.add.at(counts, (uniform[:, 1] * 4 // 24, uniform[:, 0] * 4 // 48), 1)
    assert len(uniform) == 64 and counts.min() >= 1 and counts.max() <= 8  # fair share: 4
    assert len(select_patches(Pyramid.build(np.full((96, 192), 0.3, np.float32), 3), config)) == 0


def test_patch_pixels_nest_into_the_pyramid():
    config = KeyframeConfig(levels=3)
    uv = patch_pixels(np.array([[5, 2], [9, 6]]), config)
    assert uv.shape == (32, 2)
    # Every run of 4^l rays is one level-l pixel: its mean is that pixel's centre in level-0 units.
    for level in range(3):
        centres = uv.reshape(-1, 4**level, 2).mean(1)
        np.testing.assert_allclose((centres / 2**level - 0.5) % 1.0, 0.0, atol=1e-12)
    np.testing.assert_allclose(uv.reshape(2, 16, 2).mean(1), [[22.0, 10.0], [38.0, 26.0]])


def test_keyframe_points_and_dropped_patches():
    config = KeyframeConfig(levels=2, patches=8)
    uv = patch_pixels(np.array([[3, 3], [6, 3], [9, 3]]), config)  # three 2 x 2 patches
    depth = np.full(len(uv), 50.0)
    depth[4] = 20.0  # patch 1 straddles a depth edge
    depth[10] = np.inf  # patch 2 sees sky
    rgb = np.full((len(uv), 3), 0.25)
    kf = keyframe_from_samples(SMALL, np.eye(3, 4), uv, rgb, depth, config)
    assert kf.point_counts == (4, 1) and kf.rays == 12
    level0 = kf.levels[0]
    np.testing.assert_allclose(np.linalg.norm(level0.points, axis=1), 50.0)
    projected, z = SMALL.project(torch.from_numpy(level0.points))
    np.testing.assert_allclose(projected.numpy(), level0.uv, atol=1e-9)
    np.testing.assert_allclose(level0.intensity, 0.25)
    with pytest.raises(ValueError, match="keyframe uv"):
        keyframe_from_samples(SMALL, np.eye(3, 4), uv[:5], rgb[:5], depth[:5], config)
    with pytest.raises(ValueError, match="keyframe samples"):
        keyframe_from_samples(SMALL, np.eye(3, 4), uv, rgb[:, :2], depth, config)
    with pytest.raises(ValueError, match="keyframe c2w"):
        keyframe_from_samples(SMALL, np.eye(4), uv, rgb, depth, config)
    with pytest.raises(ValueError, match="keyframe.patches"):
        KeyframeConfig(patches=0)
    with pytest.raises(ValueError, match="keyframe.precision: expected one of float32, bfloat16, got 'float16'"):
        KeyframeConfig(precision="float16")


def test_a_sloped_plane_is_kept_and_a_step_is_not():
    # Inverse depth affine in (u, v) is a plane (kept however oblique); a 10 % step is an edge.
    config = KeyframeConfig(levels=3, patches=2)
    uv = patch_pixels(np.array([[2, 2], [5, 2]]), config)
    plane = 1.0 / (0.02 + 0.001 * uv[:, 0] - 0.0008 * uv[:, 1])
    dirs_z = -SMALL.directions_camera(torch.from_numpy(uv)).numpy()[:, 2]
    depth = plane / dirs_z  # along the ray
    depth[16 + 7] *= 1.1
    kf = keyframe_from_samples(SMALL, np.eye(3, 4), uv, np.full((32, 3), 0.5), depth, config)
    assert kf.point_counts == (16, 4, 1)
    np.testing.assert_allclose(-kf.levels[0].points[:, 2], plane[:16])


def test_a_guide_reprojected_over_a_plane_is_the_frame_shifted():
    """A frame of a fronto-parallel plane 40 m away, seen from a view 10 m to its right (camera
    x): every point moves 8 pixels left in the view (f = 32 px), so the reprojected guide is the
    frame shifted by 8 columns exactly (bilinear at whole pixels); the 8 columns the frame did
    not see repeat its border."""
    rng = np.random.default_rng(3)
    image = rng.uniform(0.0, 1.0, (32, 64)).astype(np.float32)
    camera = PinholeCamera(64, 32, 32.0, 32.0, 32.0, 16.0)
    frame_c2w = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    view_c2w = frame_c2w.copy()
    view_c2w[0, 3] = 10.0
    guide = Pyramid.build(image, 3)
    out = reproject_guide(guide, camera, frame_c2w, view_c2w, 40.0)
    assert len(out.levels) == 3 and out.size == guide.size
    warped = out.levels[0].intensity
    assert np.allclose(warped[:, :-8], image[:, 8:], atol=1e-6)
    assert np.allclose(warped[:, -8:], image[:, -1:], atol=1e-6)
    assert np.allclose(reproject_guide(guide, camera, frame_c2w, frame_c2w, 40.0).levels[0].intensity, image, atol=1e-6)
    with pytest.raises(ValueError, match="depth_m"):
        reproject_guide(guide, camera, frame_c2w, view_c2w, 0.0)


def test_keyframe_from_rgbd_checks_sizes():
    rgb = _texture(32, 64)
    with pytest.raises(ValueError, match="keyframe depth"):
        keyframe_from_rgbd(SMALL, np.eye(3, 4), rgb, np.ones((32, 63)))
    with pytest.raises(ValueError, match="keyframe rgb"):
        keyframe_from_rgbd(SMALL, np.eye(3, 4), rgb[:, :60], np.ones((32, 64)))
    config = KeyframeConfig(levels=3)
    kf = keyframe_from_rgbd(SMALL, np.eye(3, 4), (rgb * 255).astype(np.uint8), np.full((32, 64), 30.0), config)
    assert kf.point_counts[0] == kf.rays and kf.rays == len(keyframe_pixels(Pyramid.build(rgb, 3), config))


def _textured_plane_map() -> MapRenderer:
    """A one-cell random field made opaque just under the slab top, down = -2 m, and view
    independent: a textured plane (seeded; sigma and colour scaled so that it looks like one)."""
    torch.manual_seed(0)
    config = FieldConfig(xyz_bands=4, dir_bands=1, layers=3, layer_dim=64, skip_layers=(), colour_dim=32, appearance_dim=0)
    cell = MegaNeRFField(config)
    with torch.no_grad():
        cell.sigma.bias.fill_(5000.0)
        cell.dir_a_encoding[0].weight[:, config.layer_dim:config.layer_dim + cell.dir_pe_dim] = 0.0
        cell.rgb.weight.mul_(10.0)
        for layer in cell.xyz_encodings:
            layer[0].weight.mul_(3.0)
    model = MegaNeRF(CellLayout(np.zeros((1, 3), np.float32), (1, 1)), [cell]).requires_grad_(False)
    sampling = SamplingConfig(coarse_samples=4, fine_samples=0, near=0.0, far=3.0, altitude_range=(-0.02, 0.0))
    return MapRenderer(model, Normalisation(np.zeros(3), 100.0), sampling)


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_keyframe_rendered_through_a_field_tracks_its_renders(precision):
    # A bfloat16 keyframe (the field's matrix products) against float32 frames. Its rounding moves the
    # rendered texture: 0.09 m in float32, 0.15 m in bfloat16 on an AVX-512 BF16 CPU (AMD EPYC, December
    # 2026; less where AMX accumulates), so bfloat16 gets a wider position bound.
    renderer = _textured_plane_map()
    camera = PinholeCamera(96, 48, 48.0, 48.0, 48.0, 24.0)
    c2w_a = look_at((-60.0, 0.0, 30.0), (0.0, 0.0, -30.0))
    step = se3_exp(torch.tensor([1.0, -0.7, 0.4, *np.radians([1.0, -0.8, 1.2])], dtype=torch.float64)).numpy()
    c2w_b = np.concatenate([c2w_a, [[0, 0, 0, 1]]]) @ step
    rgb_a, _ = renderer.render_image(camera, torch.from_numpy(c2w_a), 0)
    # A 96 x 48 frame: three levels (a basin of ~2.5 pixels, enough for this 3-pixel motion).
    kf = render_keyframe(renderer, camera, c2w_a, Pyramid.build(rgb_a, 3), 0, KeyframeConfig(levels=3, patches=64, precision=precision))
    assert kf.point_counts == (1024, 256, 64)
    world = kf.levels[0].points @ c2w_a[:, :3].T + c2w_a[:, 3]
    np.testing.assert_allclose(world[:, 0], -2.0, atol=0.01)  # on the plane
    rgb_b, _ = renderer.render_image(camera, torch.from_numpy(c2w_b[:3]), 0)
    result = align(kf, Pyramid.build(rgb_b, 3), camera, c2w_a, config=AlignConfig(iterations=(6, 6, 8)))
    start = pose_difference(c2w_a, c2w_b[:3])
    err_m, err_deg = pose_difference(result.c2w, c2w_b[:3])
    assert start[0] > 1.0 and start[1] > 1.5
    assert err_m < (0.15 if precision == "float32" else 0.2) and err_deg < 0.1
    with pytest.raises(ValueError, match="keyframe guide"):
        render_keyframe(renderer, camera, c2w_a, Pyramid.build(rgb_a[:, :48], 4), 0)
