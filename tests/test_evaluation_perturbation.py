"""Initial poses at an exact error from the truth (latitude_edge.evaluation.perturbation)."""

import numpy as np
import pytest

from latitude_edge.evaluation.perturbation import perturb_pose
from latitude_edge.refine import pose_errors
from test_refine_scene import c2w_at

TRUTH = c2w_at([-40.0, 5.0, 8.0], tilt_deg=30.0, yaw_deg=25.0)


@pytest.mark.parametrize("direction", ["horizontal", "3d"])
@pytest.mark.parametrize("translation_m, rotation_deg", [(4.0, 0.0), (0.0, 16.0), (8.0, 8.0), (16.0, 12.0), (0.5, 179.0)])
def test_the_requested_error_is_exact(direction, translation_m, rotation_deg):
    for seed in range(5):
        p = perturb_pose(TRUTH, translation_m, rotation_deg, seed, direction)
        dt, dr = pose_errors(p.c2w, TRUTH)
        assert dt == pytest.approx(translation_m, abs=1e-9) and dr == pytest.approx(rotation_deg, abs=1e-7)
        r = p.c2w[:, :3]
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
        assert np.linalg.norm(p.direction) == pytest.approx(1.0) and np.linalg.norm(p.axis) == pytest.approx(1.0)
        # The offset is the stated direction; the rotation turns about the camera centre.
        assert np.allclose(p.c2w[:, 3] - TRUTH[:, 3], translation_m * p.direction)


def test_horizontal_keeps_the_altitude_and_3d_does_not():
    downs = []
    for seed in range(20):
        assert perturb_pose(TRUTH, 8.0, 0.0, seed, "horizontal").c2w[0, 3] == TRUTH[0, 3]
        downs.append(perturb_pose(TRUTH, 8.0, 0.0, seed, "3d").c2w[0, 3] - TRUTH[0, 3])
    assert np.abs(downs).max() > 2.0


def test_seeded_and_spread_over_directions_and_axes():
    a, b = perturb_pose(TRUTH, 8.0, 8.0, 3), perturb_pose(TRUTH, 8.0, 8.0, 3)
    assert np.array_equal(a.c2w, b.c2w)
    assert not np.allclose(perturb_pose(TRUTH, 8.0, 8.0, 4).c2w, a.c2w)
    dirs = np.array([perturb_pose(TRUTH, 1.0, 1.0, s, "3d").direction for s in range(400)])
    axes = np.array([perturb_pose(TRUTH, 1.0, 1.0, s).axis for s in range(400)])
    for v in (dirs, axes):  # uniform on the sphere: mean near 0, each coordinate's second moment near 1/3
        assert np.abs(v.mean(0)).max() < 0.1 and np.allclose((v ** 2).mean(0), 1 / 3, atol=0.06)


@pytest.mark.parametrize("kwargs, match", [
    (dict(translation_m=-1.0), "translation_m"), (dict(rotation_deg=181.0), "rotation_deg"),
    (dict(rotation_deg=float("nan")), "rotation_deg"), (dict(direction="up"), "direction"),
])
def test_bad_input_is_named(kwargs, match):
    args = dict(translation_m=1.0, rotation_deg=1.0, seed=0) | kwargs
    with pytest.raises(ValueError, match=match):
        perturb_pose(TRUTH, **args)
    with pytest.raises(ValueError, match="c2w_true"):
        perturb_pose(np.eye(4), 1.0, 1.0, 0)
