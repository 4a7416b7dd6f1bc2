"""latitude_edge.camera.PinholeCamera: upstream ray convention, projection, OpenCV distortion."""

from __future__ import annotations

import math
import re

import cv2
import numpy as np
import pytest
import torch
from geom_strategies import PROFILE, poses
from hypothesis import given
from hypothesis import strategies as st

from latitude_edge.camera import PinholeCamera

F64 = torch.float64

#: Camera looking straight down in DRB: columns (right, up, back) = (+y, -z, -x); 100 m up.
NADIR_C2W = torch.tensor([[0.0, 0.0, -1.0, -100.0], [1.0, 0.0, 0.0, 5.0], [0.0, -1.0, 0.0, 7.0]], dtype=F64)

#: A camera with strong barrel distortion, off-centre principal point and fx != fy.
DISTORTED = PinholeCamera(64, 48, 40.0, 42.0, 31.3, 24.6, (-0.25, 0.06, 0.002, -0.003))


@st.composite
def cameras(draw) -> PinholeCamera:
    w, h = draw(st.integers(2, 800)), draw(st.integers(2, 600))
    f = draw(st.floats(0.3, 3.0)) * w
    return PinholeCamera(w, h, f, f * draw(st.floats(0.8, 1.25)), draw(st.floats(0.3, 0.7)) * w, draw(st.floats(0.3, 0.7)) * h)


@st.composite
def distortions(draw) -> tuple[float, float, float, float]:
    return (draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.005, 0.005)), draw(st.floats(-0.005, 0.005)))


def pixel_centres(cam: PinholeCamera) -> np.ndarray:
    jj, ii = np.mgrid[0 : cam.height, 0 : cam.width]
    return np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], -1)


# --- rays: the upstream convention, by hand ----------------------------------------------------


def test_rays_by_hand_for_a_tiny_camera():
    """4x2 px, fx=2, fy=3, cx=2, cy=1, looking down from NADIR_C2W.

    Pixel centres u in {0.5, 1.5, 2.5, 3.5}, v in {0.5, 1.5}; camera direction before
    normalising ((u - 2)/2, -(v - 1)/3, -1), i.e. x in {-3/4, -1/4, 1/4, 3/4}, y = +1/6 (row 0)
    or -1/6 (row 1). R maps it to (-z, x, -y) = (1, x, -y); times 12: (12, 12x, -12y), norm^2
    144 + 81 + 4 = 229 (outer columns) or 144 + 9 + 4 = 157 (inner columns).
    """
    cam = PinholeCamera(4, 2, 2.0, 3.0, 2.0, 1.0)
    a, b = math.sqrt(229.0), math.sqrt(157.0)
    expected = torch.tensor(
        [
            [12 / a, -9 / a, -2 / a], [12 / b, -3 / b, -2 / b], [12 / b, 3 / b, -2 / b], [12 / a, 9 / a, -2 / a],
            [12 / a, -9 / a, 2 / a], [12 / b, -3 / b, 2 / b], [12 / b, 3 / b, 2 / b], [12 / a, 9 / a, 2 / a],
        ],
        dtype=F64,
    )
    origins, dirs = cam.rays(NADIR_C2W)
    assert origins.shape == dirs.shape == (8, 3) and dirs.dtype == F64
    torch.testing.assert_close(origins, torch.tensor([[-100.0, 5.0, 7.0]] * 8, dtype=F64), atol=0, rtol=0)
    torch.testing.assert_close(dirs, expected, atol=1e-15, rtol=0)
    # Camera frame (identity rotation): the normalised ((u - cx)/fx, -(v - cy)/fy, -1) itself.
    cam_dirs = torch.tensor([[-9 / a, 2 / a, -12 / a], [-3 / b, 2 / b, -12 / b], [3 / b, -2 / b, -12 / b], [9 / a, -2 / a, -12 / a]], dtype=F64)
    uv = torch.tensor([[0.5, 0.5], [1.5, 0.5], [2.5, 1.5], [3.5, 1.5]], dtype=F64)
    torch.testing.assert_close(cam.directions_camera(uv), cam_dirs, atol=1e-15, rtol=0)
    torch.testing.assert_close(cam.rays(torch.eye(4, dtype=F64)[:3], uv)[1], cam_dirs, atol=1e-15, rtol=0)


def test_pixel_grid_is_row_major_with_half_pixel_centres():
    grid = PinholeCamera(4, 2, 2.0, 3.0, 2.0, 1.0).pixel_grid()
    assert grid.dtype == torch.float32
    torch.testing.assert_close(grid, torch.tensor([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [3.5, 0.5], [0.5, 1.5], [1.5, 1.5], [2.5, 1.5], [3.5, 1.5]]))


@PROFILE
@given(cameras(), poses())
def test_optical_axis_ray(cam, pose):
    c2w = torch.as_tensor(pose)
    origins, dirs = cam.rays(c2w, torch.tensor([[cam.cx, cam.cy]], dtype=F64))
    torch.testing.assert_close(dirs[0], -c2w[:, 2], atol=1e-14, rtol=0)
    torch.testing.assert_close(origins[0], c2w[:, 3], atol=0, rtol=0)


@PROFILE
@given(cameras(), poses(), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.1, 1e3))
def test_project_inverts_rays(cam, pose, fu, fv, s):
    """project(R^T (o + s d - t)) is the pixel again, with depth s * |d_cam . -z|."""
    c2w = torch.as_tensor(pose)
    uv = torch.tensor([[fu * cam.width, fv * cam.height]], dtype=F64)
    o, d = cam.rays(c2w, uv)
    p_cam = (o + s * d - c2w[:, 3]) @ c2w[:, :3]
    back, depth = cam.project(p_cam)
    torch.testing.assert_close(back, uv, atol=1e-9 * max(cam.width, s), rtol=0)
    assert float(depth[0]) == pytest.approx(s * float(-cam.directions_camera(uv)[0, 2]), rel=1e-12)
    assert float(depth[0]) > 0


def test_project_hand_values_and_points_behind():
    cam = PinholeCamera(4, 2, 2.0, 3.0, 2.0, 1.0)
    uv, depth = cam.project(torch.tensor([[1.0, 1.0, -2.0], [0.0, 0.0, 5.0]], dtype=F64))
    torch.testing.assert_close(uv[0], torch.tensor([3.0, -0.5], dtype=F64))  # (2 + 2*1/2, 1 - 3*1/2)
    assert float(depth[0]) == 2.0 and float(depth[1]) == -5.0  # negative depth: behind the camera


@PROFILE
@given(cameras(), st.sampled_from([0.5, 0.25, 2.0]), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_scaled_camera_sees_the_same_rays(cam, factor, fu, fv):
    """Corner-origin pixel coordinates scale exactly: the ray through (u, v) is the ray through
    (u * sx, v * sy) of the scaled camera (no half-pixel fudge needed)."""
    small = cam.scaled(factor)
    assert (small.width, small.height) == (round(cam.width * factor), round(cam.height * factor))
    sx, sy = small.width / cam.width, small.height / cam.height
    uv = torch.tensor([[fu * cam.width, fv * cam.height]], dtype=F64)
    torch.testing.assert_close(small.directions_camera(uv * torch.tensor([sx, sy], dtype=F64)), cam.directions_camera(uv), atol=1e-12, rtol=0)


def test_rays_follow_the_dtype_of_c2w():
    cam = PinholeCamera(8, 6, 5.0, 5.0, 4.0, 3.0)
    o, d = cam.rays(NADIR_C2W.float())
    assert o.dtype == d.dtype == torch.float32 and d.shape == (48, 3)
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(48))


# --- distortion ------------------------------------------------------------------------------


@PROFILE
@given(cameras(), distortions(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_distort_points_equals_cv2_project_points(cam, dist, fu, fv):
    """Same coefficients, OpenCV's integer pixel centres: K_cv has cx - 0.5, cy - 0.5."""
    cam = PinholeCamera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, dist)
    uv = np.array([[fu * cam.width, fv * cam.height]])
    xy1 = np.array([[(uv[0, 0] - cam.cx) / cam.fx, (uv[0, 1] - cam.cy) / cam.fy, 1.0]])
    k_cv = np.array([[cam.fx, 0.0, cam.cx - 0.5], [0.0, cam.fy, cam.cy - 0.5], [0.0, 0.0, 1.0]])
    cv_uv, _ = cv2.projectPoints(xy1, np.zeros(3), np.zeros(3), k_cv, np.array(dist))
    np.testing.assert_allclose(cam.distort_points(uv), cv_uv.reshape(1, 2) + 0.5, rtol=0, atol=1e-9)


@PROFILE
@given(distortions(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_undistort_points_inverts_distort_points(dist, fu, fv):
    cam = PinholeCamera(640, 480, 500.0, 510.0, 322.5, 237.25, dist)
    uv = np.array([[fu * 640, fv * 480], [320.0, 240.0]])
    np.testing.assert_allclose(cam.undistort_points(cam.distort_points(uv)), uv, rtol=0, atol=1e-6)


def test_no_distortion_is_the_identity():
    cam = PinholeCamera(8, 6, 5.0, 5.0, 4.0, 3.0)
    uv = pixel_centres(cam)
    assert not cam.has_distortion and DISTORTED.has_distortion
    np.testing.assert_array_equal(cam.distort_points(uv), uv)
    np.testing.assert_allclose(cam.undistort_points(uv), uv, atol=1e-12)
    map_x, map_y = cam.undistort_maps()
    np.testing.assert_allclose(map_x, np.tile(np.arange(8.0), (6, 1)), atol=1e-5)
    np.testing.assert_allclose(map_y, np.tile(np.arange(6.0)[:, None], (1, 8)), atol=1e-5)


def test_undistort_maps_sample_the_distorted_pixel_centres():
    """map[j, i] (OpenCV coordinates) is where our undistorted pixel (i + .5, j + .5) lies raw."""
    map_x, map_y = DISTORTED.undistort_maps()
    assert map_x.shape == map_y.shape == (48, 64) and map_x.dtype == np.float32
    raw = DISTORTED.distort_points(pixel_centres(DISTORTED)) - 0.5
    np.testing.assert_allclose(map_x.ravel(), raw[:, 0], atol=2e-4)
    np.testing.assert_allclose(map_y.ravel(), raw[:, 1], atol=2e-4)


def _centroid(img: np.ndarray) -> np.ndarray:
    """Intensity centroid in our pixel convention (centres at +0.5)."""
    jj, ii = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return np.array([(img * (ii + 0.5)).sum(), (img * (jj + 0.5)).sum()]) / img.sum()


@pytest.mark.parametrize("dot", [(8.3, 7.1), (55.2, 40.7), (20.6, 30.2), (31.8, 24.1)])
def test_remap_puts_a_distorted_dot_back_in_place(dot):
    """Raw image of a Gaussian dot whose *undistorted* centre is ``dot``; after remapping with
    undistort_maps its centroid is ``dot``. The same maps built without the half-pixel shift
    miss the corner dots by about a quarter pixel."""
    dot = np.array(dot)
    und_of_raw = DISTORTED.undistort_points(pixel_centres(DISTORTED))
    raw = np.exp(-((und_of_raw - dot) ** 2).sum(-1) / (2 * 2.0**2)).reshape(48, 64).astype(np.float32)
    fixed = cv2.remap(raw, *DISTORTED.undistort_maps(), cv2.INTER_LINEAR)
    np.testing.assert_allclose(_centroid(fixed), dot, atol=0.04)
    if np.abs(dot - [DISTORTED.cx, DISTORTED.cy]).max() > 15:  # near a corner
        assert np.abs(_centroid(raw) - dot).max() > 2.0  # the distortion did move it
        k = DISTORTED.k_matrix
        naive = cv2.initUndistortRectifyMap(k, np.array(DISTORTED.distortion), None, k, (64, 48), cv2.CV_32FC1)
        assert np.abs(_centroid(cv2.remap(raw, *naive, cv2.INTER_LINEAR)) - dot).max() > 0.15


# --- construction and errors -----------------------------------------------------------------


def test_from_intrinsics_and_properties():
    cam = PinholeCamera.from_intrinsics(640, 480, np.array([500, 510, 320, 240], dtype=np.float32), np.array([0.1, 0, 0, 0], dtype=np.float32))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.0, 510.0, 320.0, 240.0)
    assert isinstance(cam.fx, float) and cam.distortion == pytest.approx((0.1, 0.0, 0.0, 0.0))
    np.testing.assert_array_equal(cam.intrinsics, [500.0, 510.0, 320.0, 240.0])
    np.testing.assert_array_equal(cam.k_matrix, [[500.0, 0, 320.0], [0, 510.0, 240.0], [0, 0, 1.0]])
    assert PinholeCamera(640.0, np.int64(480), 1, 1, 0, 0).width == 640  # integral values are accepted
    with pytest.raises(ValueError, match=r"camera intrinsics: expected 4 numbers"):
        PinholeCamera.from_intrinsics(640, 480, [500, 510, 320])
    with pytest.raises(ValueError, match=r"camera distortion: expected 4 finite numbers"):
        PinholeCamera.from_intrinsics(640, 480, [500, 510, 320, 240], [0.1, 0.0])


@pytest.mark.parametrize(
    "field, value",
    [
        ("width", 0), ("width", 2.5), ("width", True), ("height", -3), ("height", "480"),
        ("fx", 0.0), ("fx", -1.0), ("fx", math.nan), ("fy", math.inf), ("fy", None),
        ("cx", math.nan), ("cy", "centre"), ("distortion", (0.1, 0.0, 0.0)), ("distortion", (math.nan, 0, 0, 0)), ("distortion", None),
    ],
)
def test_bad_camera_parameters_name_the_field(field, value):
    args = {"width": 4, "height": 2, "fx": 2.0, "fy": 3.0, "cx": 2.0, "cy": 1.0, "distortion": (0.0, 0.0, 0.0, 0.0), field: value}
    with pytest.raises(ValueError, match=rf"camera {field}: expected .* got {re.escape(repr(value))}"):
        PinholeCamera(**args)
