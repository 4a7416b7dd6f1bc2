"""Pose error metrics (proper ones, unlike upstream's sum of Euler differences, upstream.md §4.6)
and the photometric residual the refiner reports."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..camera import PinholeCamera
from ..geometry import geodesic_angle
from ..nerf.renderer import MapRenderer


def pose_errors(c2w: np.ndarray, c2w_ref: np.ndarray) -> tuple[float, float]:
    """``(position error in metres, geodesic rotation error in degrees)`` of metric 3x4 c2w poses.

    The position error is the distance between camera centres, the rotation error the angle of
    ``R_ref^T R``.
    """
    a, b = np.asarray(c2w, dtype=np.float64), np.asarray(c2w_ref, dtype=np.float64)
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    dr = float(geodesic_angle(torch.from_numpy(a[:3, :3]), torch.from_numpy(b[:3, :3])))
    return dt, math.degrees(dr)


def photometric_residuals(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                          observed: torch.Tensor, appearance: torch.Tensor, cells: list[int]) -> torch.Tensor:
    """Rendered minus observed colour (N, 3), colours in [0, 1], of ``renderer`` at metric DRB
    ``c2w`` (3, 4) against ``observed`` (N, 3) at pixels ``uv`` (N, 2), at full bandwidth through
    ``cells``, without gradients."""
    with torch.no_grad():
        rgb, _ = renderer.render_pixels(camera, torch.as_tensor(c2w), uv, appearance, cells=cells)
    return rgb - observed


def photometric_mse(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                    observed: torch.Tensor, appearance: torch.Tensor, cells: list[int]) -> float:
    """Photometric MSE (eq. 5: mean over pixels and RGB) of :func:`photometric_residuals`."""
    return float(torch.mean(photometric_residuals(renderer, camera, c2w, uv, observed, appearance, cells) ** 2))
