"""Pose error metrics (proper ones, unlike upstream's sum of Euler differences, upstream.md §4.6)."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry import geodesic_angle


def pose_errors(c2w: np.ndarray, c2w_ref: np.ndarray) -> tuple[float, float]:
    """``(position error in metres, geodesic rotation error in degrees)`` of metric 3x4 c2w poses.

    The position error is the distance between camera centres, the rotation error the angle of
    ``R_ref^T R``.
    """
    a, b = np.asarray(c2w, dtype=np.float64), np.asarray(c2w_ref, dtype=np.float64)
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    dr = float(geodesic_angle(torch.from_numpy(a[:3, :3]), torch.from_numpy(b[:3, :3])))
    return dt, math.degrees(dr)
