"""Augmentation pose sampling (rectangle, altitude, angle bounds), appearance mixing, rendering
and the refresh schedule, with a fake renderer."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from maps_fixtures import C2W_DOWN, CAMERA, IMAGE_NAMES, tiny_description, tiny_model

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset.reader import ImageRecord
from latitude_edge.nerf.renderer import MapRenderer
from latitude_edge.geometry import so3_exp
from latitude_export.regressor.augmentation import (
    AugmentationConfig, Synthesiser, camera_at_size, mix_appearance, perturbation_angles, render_views, sample_poses,
)
from latitude_export.regressor.map_views import MapViewRenderer, check_appearance_rows


def _train_poses(n: int = 6, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    r = so3_exp(torch.randn(n, 3, generator=g, dtype=torch.float64))
    t = torch.randn(n, 3, generator=g, dtype=torch.float64) * 50
    return torch.cat([r, t[..., None]], -1)


CONFIG = AugmentationConfig(height_m=10.0, width_m=4.0, theta_deg=7.0, views_per_pose=50)


def test_positions_stay_in_the_horizontal_rectangle_at_the_same_altitude():
    train = _train_poses()
    poses = sample_poses(train, [3, 5, 8], CONFIG, torch.Generator().manual_seed(1))
    assert len(poses) == 300
    delta = poses.c2w_metric[:, :, 3] - train[poses.source, :, 3]
    assert torch.equal(poses.c2w_metric[:, 0, 3], train[poses.source, 0, 3])  # altitude (-x) kept exactly
    assert delta[:, 1].abs().max() <= 2.0 and delta[:, 2].abs().max() <= 5.0  # W along y (right), H along z (back)
    assert delta[:, 1].abs().max() > 1.8 and delta[:, 2].abs().max() > 4.5   # and the rectangle is used
    assert abs(float(delta[:, 1].mean())) < 0.3 and abs(float(delta[:, 2].mean())) < 0.6  # centred on the pose


def test_orientation_perturbation_is_within_theta_on_each_axis():
    train = _train_poses()
    poses = sample_poses(train, [0], CONFIG, torch.Generator().manual_seed(2))
    r = poses.c2w_metric[:, :, :3]
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand_as(r))
    angles = perturbation_angles(poses.c2w_metric, train[poses.source])
    theta = math.radians(7.0)
    assert angles.abs().max() <= theta + 1e-9
    assert (angles.abs().amax(0) > 0.9 * theta).all()  # every axis is perturbed


def test_appearance_mixing_rows_and_weights():
    poses = sample_poses(_train_poses(), [3, 5, 8], CONFIG, torch.Generator().manual_seed(3))
    assert set(poses.appearance_rows.unique().tolist()) == {3, 5, 8}
    assert (poses.appearance_weight >= 0).all() and (poses.appearance_weight <= 1).all()
    table = torch.arange(20.0).reshape(10, 2)
    mixed = mix_appearance(table, torch.tensor([[3, 5], [8, 8]]), torch.tensor([0.25, 0.9]))
    torch.testing.assert_close(mixed, torch.tensor([[0.75 * 6 + 0.25 * 10, 0.75 * 7 + 0.25 * 11], [16.0, 17.0]]))


def test_sampling_is_seeded_and_capped():
    a = sample_poses(_train_poses(), [0], CONFIG, torch.Generator().manual_seed(4), max_views=7)
    b = sample_poses(_train_poses(), [0], CONFIG, torch.Generator().manual_seed(4), max_views=7)
    assert len(a) == 7 and torch.equal(a.c2w_metric, b.c2w_metric) and torch.equal(a.source, b.source)


def test_config_validation_and_budget():
    assert AugmentationConfig(memory_budget_bytes=3 * 8 * 4 * 3).max_views(4, 8) == 3
    with pytest.raises(ValueError, match="theta_deg"):
        AugmentationConfig(theta_deg=-1.0)
    with pytest.raises(ValueError, match="render_scale"):
        AugmentationConfig(render_scale=2.0)


class FakeRenderer:
    """Colour = appearance weight; remembers the calls."""

    def __init__(self) -> None:
        self.calls: list[tuple[PinholeCamera, np.ndarray, tuple[int, int], float]] = []

    def __call__(self, camera, c2w_metric, rows, weight):
        self.calls.append((camera, c2w_metric, rows, weight))
        return np.full((camera.height, camera.width, 3), weight, np.float32)


def test_render_views_uses_the_source_camera_at_render_size():
    cams = [PinholeCamera(64, 32, 50.0, 40.0, 30.0, 17.0, (0.1, 0.0, 0.0, 0.0)), PinholeCamera(32, 16, 20.0, 20.0, 16.0, 8.0)]
    poses = sample_poses(_train_poses(2), [0, 1], AugmentationConfig(views_per_pose=2), torch.Generator().manual_seed(5))
    fake = FakeRenderer()
    views = render_views(poses, cams, fake, height=8, width=16, render_scale=0.5)
    assert views.images.shape == (4, 8, 16, 3) and views.images.dtype == torch.uint8
    for k, (camera, c2w, rows, weight) in enumerate(fake.calls):
        assert camera == camera_at_size(cams[int(poses.source[k])], 8, 4) and camera.distortion == (0.0, 0.0, 0.0, 0.0)
        np.testing.assert_array_equal(c2w, poses.c2w_metric[k].numpy())
        assert rows == tuple(poses.appearance_rows[k].tolist()) and int(views.images[k, 0, 0, 0]) == round(weight * 255)
    small = camera_at_size(cams[0], 8, 4)
    assert (small.fx, small.fy, small.cx, small.cy) == (6.25, 5.0, 3.75, 2.125)
    torch.testing.assert_close(views.positions, poses.c2w_metric[:, :, 3].float())


def test_synthesiser_renders_only_on_refresh_epochs_within_budget():
    cam = PinholeCamera(16, 8, 10.0, 10.0, 8.0, 4.0)
    fake = FakeRenderer()
    cfg = AugmentationConfig(views_per_pose=4, refresh_every=3, memory_budget_bytes=5 * 8 * 16 * 3)
    synth = Synthesiser(cfg, fake, _train_poses(3), [cam] * 3, [0, 1, 2], 8, 16, seed=0)
    done = [synth.refresh(e) for e in range(7)]
    assert done == [True, False, False, True, False, False, True]
    assert len(fake.calls) == 15 and len(synth.views) == 5  # 12 candidate views capped at 5
    with pytest.raises(ValueError, match="memory_budget_bytes"):
        Synthesiser(AugmentationConfig(memory_budget_bytes=10), fake, _train_poses(3), [cam] * 3, [0, 1, 2], 8, 16, seed=0)


def test_map_view_renderer_mixes_the_nearest_cells_appearance():
    description = tiny_description()
    model = tiny_model(description)
    renderer = MapRenderer(model, description.normalisation, description.sampling)
    c2w = C2W_DOWN.copy()
    c2w[1:, 3] = [30.0, 20.0]  # over the centroid of cell 3 (normalised right 0.25, back 0.25)
    rgb = MapViewRenderer(renderer)(CAMERA, c2w, (0, 2), 0.25)
    tables = [cell.embedding_a.weight.detach() for cell in model.cells]
    expected, _ = renderer.render_image(CAMERA, c2w, 0.75 * tables[3][0] + 0.25 * tables[3][2])
    np.testing.assert_array_equal(rgb, expected)
    other, _ = renderer.render_image(CAMERA, c2w, 0.75 * tables[0][0] + 0.25 * tables[0][2])
    assert np.abs(other - rgb).max() > 1e-4  # the cell's own table matters


def test_appearance_rows_must_name_the_same_images_as_the_map():
    cam = PinholeCamera(8, 6, 6.0, 6.0, 4.0, 3.0)
    norm = tiny_description().normalisation
    record = ImageRecord("000001", "train", 1, cam, np.zeros((3, 4)), norm, Path("x.png"))
    description = tiny_description()
    assert description.appearance_names == IMAGE_NAMES
    check_appearance_rows(description, [record], "pack")
    with pytest.raises(ValueError, match=r"pack: appearance row 1 of training image '000009' \(the image\) is '000001.jpg'"):
        check_appearance_rows(description, [replace(record, name="000009")], "pack")
    with pytest.raises(ValueError, match="row 5 .* is nothing"):
        check_appearance_rows(description, [replace(record, appearance_index=5)], "pack")


def test_appearance_rows_of_a_grouped_map_are_the_capture_groups():
    cam = PinholeCamera(8, 6, 6.0, 6.0, 4.0, 3.0)
    base = tiny_description()
    groups = {"000000": "line-a", "000001": "line-b", "000002": "line-b"}
    description = replace(base, fields=[replace(f, appearance_count=2) for f in base.fields],
                          appearance_names=["line-a", "line-b"], appearance_groups=groups)
    record = ImageRecord("000002", "train", 1, cam, np.zeros((3, 4)), description.normalisation, Path("x.png"))
    check_appearance_rows(description, [record], "pack")
    with pytest.raises(ValueError, match=r"row 0 of training image '000002' \(capture group 'line-b'\) is 'line-a'"):
        check_appearance_rows(description, [replace(record, appearance_index=0)], "pack")
