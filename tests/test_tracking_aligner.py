"""Direct alignment on city RGB-D keyframes: motion recovery, exposure, covariance, FLOPs."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from latitude_edge.geometry import so3_exp
from latitude_edge.tracking.aligner import AlignConfig, GravityPrior, HeightPrior, HorizontalPrior, RotationPrior, align
from latitude_edge.tracking.covariance import pose_covariance
from latitude_edge.tracking.flops import POINT_FLOPS, flops_per_frame, normal_equation_flops
from latitude_edge.tracking.keyframe import keyframe_from_rgbd
from latitude_edge.tracking.pyramid import Pyramid
from latitude_edge.tracking.tracker import pose_difference
from tracking_fixtures import ALIGN, CAMERA, CAMERA_480, KEYFRAME, frame, pose

LEVELS = KEYFRAME.levels


@pytest.fixture(scope="module")
def keyframe():
    rgb, depth = frame(0)
    return keyframe_from_rgbd(CAMERA, pose(0), rgb, depth, KEYFRAME)


def _align(kf, image, config=ALIGN):
    return align(kf, Pyramid.build(image, LEVELS), CAMERA, pose(0), config=config)


@pytest.mark.parametrize("k", [1, 2])
def test_recovers_small_motions_at_60_m(keyframe, k):
    start_m, start_deg = pose_difference(pose(0), pose(k))
    assert 0.8 * k < start_m < 1.0 * k and 1.2 * k < start_deg < 1.4 * k
    result = _align(keyframe, frame(k)[0])
    err_m, err_deg = pose_difference(result.c2w, pose(k))
    # Exact depth; what is left comes from the aliased (unfiltered) geometric edges of the render.
    assert err_m < 0.25 and err_deg < 0.25
    assert result.converged and result.inlier_fraction > 0.7 and result.valid_fraction > 0.9


def test_inlier_fraction_counts_only_points_in_view(keyframe):
    # 5.5 m / 8 deg from the keyframe: a sixth of its points left the view, those in view still fit
    # (counted over all keyframe points the fraction would be about 0.68).
    result = align(keyframe, Pyramid.build(frame(6)[0], LEVELS), CAMERA, pose(6), config=ALIGN)
    err_m, err_deg = pose_difference(result.c2w, pose(6))
    assert err_m < 0.25 and err_deg < 0.25
    assert result.valid_fraction < 0.9 and result.inlier_fraction > 0.75


def test_default_settings_track_a_480x240_frame():
    # Four levels (8-pixel coarse blocks) for the 6-pixel motion of frame 1 at this resolution.
    rgb, depth = frame(0, CAMERA_480)
    kf = keyframe_from_rgbd(CAMERA_480, pose(0), rgb, depth)
    assert kf.rays <= 2048 and len(kf.levels) == 4
    result = align(kf, Pyramid.build(frame(1, CAMERA_480)[0], 4), CAMERA_480, pose(0))
    err_m, err_deg = pose_difference(result.c2w, pose(1))
    assert err_m < 0.1 and err_deg < 0.1 and result.converged


def test_identical_frame_is_a_fixed_point(keyframe):
    result = _align(keyframe, frame(0)[0])
    err_m, err_deg = pose_difference(result.c2w, pose(0))
    assert err_m < 1e-3 and err_deg < 1e-3 and result.rms < 1e-3
    # Coarse points are block means, which project a hair off their block centres.
    assert result.exposure == pytest.approx((1.0, 0.0), abs=2e-3)


def test_exposure_change_is_absorbed(keyframe):
    image = frame(1)[0]
    plain = _align(keyframe, image)
    darker = _align(keyframe, 0.75 * image + 0.1)
    err_m, err_deg = pose_difference(darker.c2w, plain.c2w)
    assert err_m < 0.05 and err_deg < 0.05
    a, b = plain.exposure
    assert darker.exposure == pytest.approx((0.75 * a, 0.75 * b + 0.1), abs=0.02)
    # Without the exposure terms the same change spoils the photometric match.
    fixed = _align(keyframe, 0.75 * image + 0.1, replace(ALIGN, estimate_exposure=False))
    assert fixed.inlier_fraction < 0.7 * darker.inlier_fraction


def _flattened(image: np.ndarray, contrast: float, seed: int) -> np.ndarray:
    """``image`` with its contrast about 0.5 scaled by ``contrast`` plus 0.02 sensor noise (seeded)."""
    out = 0.5 + contrast * (np.asarray(image, np.float64) - 0.5)
    out = out + np.random.default_rng(seed).normal(0.0, 0.02, out.shape)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _sigma(result) -> float:
    """Root of the trace of the translational covariance (metres)."""
    return float(np.sqrt(np.trace(pose_covariance(result.hessian, result.residual_variance)[:3, :3])))


def test_covariance_grows_when_texture_is_removed():
    # Keyframe and frame are two noisy exposures of one view, so the residuals are the sensor
    # noise alone (model errors of the render would scale with the contrast too).
    rgb, depth = frame(0)
    sigmas = {}
    for contrast in (1.0, 0.25):
        kf = keyframe_from_rgbd(CAMERA, pose(0), _flattened(rgb, contrast, 1), depth, replace(KEYFRAME, min_score=0.0))
        result = align(kf, Pyramid.build(_flattened(rgb, contrast, 2), LEVELS), CAMERA, pose(0), config=ALIGN)
        assert result.inlier_fraction > 0.8
        sigmas[contrast] = _sigma(result)
    # Same noise, a quarter of the gradients: about four times the standard deviation.
    assert sigmas[0.25] > 2.5 * sigmas[1.0]


def test_covariance_shrinks_with_more_pixels():
    rgb, depth = frame(0)
    image = Pyramid.build(frame(1)[0], LEVELS)
    sigmas = []
    for patches in (16, 64, 256):
        kf = keyframe_from_rgbd(CAMERA, pose(0), rgb, depth, replace(KEYFRAME, patches=patches))
        sigmas.append(_sigma(align(kf, image, CAMERA, pose(1), config=ALIGN)))
    assert sigmas[0] > 1.4 * sigmas[1] > 1.4 * 1.4 * sigmas[2]


def test_align_rejects_bad_arguments(keyframe):
    pyramid = Pyramid.build(frame(0)[0], LEVELS)
    with pytest.raises(ValueError, match="align.iterations"):
        align(keyframe, pyramid, CAMERA, pose(0), config=AlignConfig(iterations=(3, 3)))
    with pytest.raises(ValueError, match="frame pyramid"):
        align(keyframe, Pyramid.build(frame(0)[0], LEVELS - 1), CAMERA, pose(0), config=ALIGN)
    with pytest.raises(ValueError, match="c2w_init"):
        align(keyframe, pyramid, CAMERA, np.eye(4), config=ALIGN)
    with pytest.raises(ValueError, match="align.huber_delta"):
        AlignConfig(huber_delta=0.0)


def test_flops_per_frame_counts_points_iterations_and_pixels():
    base = flops_per_frame((2000, 500, 125), (4, 6, 8), (480, 240))
    per_point = sum(POINT_FLOPS.values()) + normal_equation_flops(8)
    more = flops_per_frame((3000, 500, 125), (4, 6, 8), (480, 240))
    assert more - base == pytest.approx(1000 * 5 * per_point)
    assert flops_per_frame((2000, 500, 125), (4, 6, 8), (960, 480)) > base
    assert flops_per_frame((2000, 500, 125), (4, 6, 8), parameters=6) < base
    assert 1e6 < base < 1e8
    with pytest.raises(ValueError, match="flops_per_frame"):
        flops_per_frame((100, 10), (3,))


DOWN_MAP = np.array([1.0, 0.0, 0.0])  # metric DRB: x down


def _tilted(down_camera: np.ndarray, degrees: float) -> np.ndarray:
    """``down_camera`` turned by ``degrees`` about the camera x axis (a pitch error)."""
    return so3_exp(torch.tensor([np.radians(degrees), 0.0, 0.0], dtype=torch.float64)).numpy() @ down_camera


def _down_in_camera(c2w: np.ndarray) -> np.ndarray:
    return c2w[:, :3].T @ DOWN_MAP


def test_gravity_prior_sets_the_tilt_and_leaves_a_consistent_fit_alone(keyframe):
    truth = pose(1)
    down = _down_in_camera(truth)
    exact = _align(keyframe, frame(1)[0])
    with_prior = align(keyframe, Pyramid.build(frame(1)[0], LEVELS), CAMERA, pose(0), config=ALIGN,
                       gravity=GravityPrior(down, DOWN_MAP, np.radians(0.1), 9.0))
    assert pose_difference(with_prior.c2w, truth)[0] < 0.25  # agrees with the image: no harm
    # A prior 0.5 degrees off with a tight sigma wins over the image along the tilt...
    off = _tilted(down, 0.5)
    pulled = align(keyframe, Pyramid.build(frame(1)[0], LEVELS), CAMERA, pose(0), config=ALIGN,
                   gravity=GravityPrior(off, DOWN_MAP, np.radians(0.005), 9.0))
    angle = lambda a, b: np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0)))  # noqa: E731
    assert angle(_down_in_camera(pulled.c2w), off) < 0.1
    assert angle(_down_in_camera(exact.c2w), down) < 0.1 and angle(_down_in_camera(exact.c2w), off) > 0.4
    # ... and the information it adds shows in the covariance of the rotation (about the tilt axes).
    loose = pose_covariance(exact.hessian, exact.residual_variance)[3:5, 3:5]
    tight = pose_covariance(pulled.hessian, pulled.residual_variance)[3:5, 3:5]
    assert np.trace(tight) < 0.5 * np.trace(loose)


def test_gravity_prior_rejects_bad_arguments():
    with pytest.raises(ValueError, match="down_camera"):
        GravityPrior(np.array([1.0, 1.0, 0.0]), DOWN_MAP, 0.01)
    with pytest.raises(ValueError, match="sigma_rad"):
        GravityPrior(DOWN_MAP, DOWN_MAP, 0.0)
    with pytest.raises(ValueError, match="residual_inflation"):
        GravityPrior(DOWN_MAP, DOWN_MAP, 0.01, float("nan"))


def test_rotation_prior_holds_the_predicted_heading(keyframe):
    """A tight rotation prior 0.5 degrees off about the optical axis wins over the image there;
    a loose one leaves the image's answer."""
    truth = pose(1)
    turn = so3_exp(torch.tensor([0.0, 0.0, np.radians(0.5)], dtype=torch.float64)).numpy()
    predicted = truth[:, :3] @ turn  # turned about the camera's own z axis
    pyramid = Pyramid.build(frame(1)[0], LEVELS)
    tight = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, rotation=RotationPrior(predicted, np.radians(0.005), 9.0))
    loose = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, rotation=RotationPrior(predicted, np.radians(20.0), 9.0))
    angle = lambda a, b: np.degrees(np.linalg.norm(cv2.Rodrigues(a.T @ b)[0]))  # noqa: E731
    assert angle(tight.c2w[:, :3], predicted) < 0.1
    assert angle(loose.c2w[:, :3], truth[:, :3]) < 0.25 and angle(loose.c2w[:, :3], predicted) > 0.3
    with pytest.raises(ValueError, match="c2w_rotation"):
        RotationPrior(np.ones((3, 3)), 0.01)


def test_horizontal_prior_holds_the_predicted_position_across_down_only(keyframe):
    """A tight horizontal prior 0.5 m off across the down axis wins there, and leaves the
    height to the image; a loose one leaves the image's answer."""
    truth = pose(1)
    a, b = HorizontalPrior(DOWN_MAP, truth[:, 3], 1.0).axes()
    assert abs(a @ DOWN_MAP) < 1e-12 and abs(b @ DOWN_MAP) < 1e-12 and abs(a @ b) < 1e-12
    target = truth[:, 3] + 0.4 * a - 0.3 * b + 2.0 * DOWN_MAP  # the down part must not count
    pyramid = Pyramid.build(frame(1)[0], LEVELS)
    tight = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, horizontal=HorizontalPrior(DOWN_MAP, target, 0.001, 9.0))
    loose = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, horizontal=HorizontalPrior(DOWN_MAP, target, 50.0, 9.0))
    across = lambda c2w: np.array([a @ c2w[:, 3], b @ c2w[:, 3]])  # noqa: E731
    np.testing.assert_allclose(across(tight.c2w), [a @ target, b @ target], atol=0.05)
    assert abs(float(DOWN_MAP @ (tight.c2w[:, 3] - truth[:, 3]))) < 0.3
    assert pose_difference(loose.c2w, truth)[0] < 0.25
    with pytest.raises(ValueError, match="position_m"):
        HorizontalPrior(DOWN_MAP, np.array([np.nan, 0.0, 0.0]), 0.1)
    with pytest.raises(ValueError, match="sigma_m"):
        HorizontalPrior(DOWN_MAP, np.zeros(3), -1.0)


def test_height_prior_holds_the_predicted_height(keyframe):
    """A tight height prior 0.6 m off along the map's down axis wins over the image there (and
    its information shows in the covariance along down); a loose one leaves the image's answer."""
    truth = pose(1)
    height = float(DOWN_MAP @ truth[:, 3]) + 0.6
    pyramid = Pyramid.build(frame(1)[0], LEVELS)
    tight = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, height=HeightPrior(DOWN_MAP, height, 0.001, 9.0))
    loose = align(keyframe, pyramid, CAMERA, pose(0), config=ALIGN, height=HeightPrior(DOWN_MAP, height, 50.0, 9.0))
    assert abs(float(DOWN_MAP @ tight.c2w[:, 3]) - height) < 0.1
    assert pose_difference(loose.c2w, truth)[0] < 0.25 and abs(float(DOWN_MAP @ loose.c2w[:, 3]) - height) > 0.4

    def down_variance(result):  # camera-frame translation covariance, projected on the map's down axis
        a = result.c2w[:, :3].T @ DOWN_MAP
        return float(a @ pose_covariance(result.hessian, result.residual_variance)[:3, :3] @ a)

    assert down_variance(tight) < 0.1 * down_variance(loose)
    with pytest.raises(ValueError, match="sigma_m"):
        HeightPrior(DOWN_MAP, 1.0, 0.0)
    with pytest.raises(ValueError, match="height_m"):
        HeightPrior(DOWN_MAP, float("inf"), 0.1)
