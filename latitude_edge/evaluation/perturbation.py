"""Seeded initial poses at an exact error from the truth (the paper's Tables II-IV, iNeRF-style).

A perturbed pose keeps the true camera's frame conventions (metric DRB c2w (3, 4), camera axes
x right, y up, z back) and differs from it by

- a translation of exactly ``translation_m`` metres along a random unit direction: uniform on
  the horizontal circle of the map frame (DRB y-z plane, the 'down' coordinate unchanged) for
  ``direction="horizontal"``, or uniform on the sphere for ``direction="3d"``;
- a rotation of exactly ``rotation_deg`` degrees about a random axis (uniform on the sphere,
  world-frame axes) through the camera centre: ``R' = Exp(angle * axis) R``.

So :func:`latitude_edge.refine.pose_errors` of the result against the truth returns
``(translation_m, rotation_deg)`` up to rounding (the geodesic angle of ``R^T R'`` is the angle
of ``Exp(angle * axis)``, for angles up to 180 degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import so3_exp

#: ``perturb_pose`` direction modes.
DIRECTIONS = ("horizontal", "3d")


@dataclass(frozen=True)
class Perturbation:
    """An initial pose and how it was made: ``c2w`` (3, 4) metric DRB float64, the unit
    ``direction`` (3,) of the centre's offset (DRB) and the unit rotation ``axis`` (3,) (DRB)."""

    c2w: np.ndarray
    direction: np.ndarray
    axis: np.ndarray


def perturb_pose(c2w_true: np.ndarray, translation_m: float, rotation_deg: float, seed: int,
                 direction: str = "horizontal") -> Perturbation:
    """``c2w_true`` (3, 4) metric DRB moved by exactly ``translation_m`` metres and rotated by
    exactly ``rotation_deg`` degrees (0 .. 180) about its own centre; deterministic in ``seed``.

    ``direction``: ``"horizontal"`` (offset in the DRB y-z plane) or ``"3d"`` (any direction).
    """
    c2w = np.asarray(c2w_true, dtype=np.float64)
    if c2w.shape != (3, 4) or not np.all(np.isfinite(c2w)):
        raise ValueError(f"c2w_true: expected a finite (3, 4) metric c2w, got shape {c2w.shape}")
    if not (math.isfinite(translation_m) and translation_m >= 0):
        raise ValueError(f"translation_m: expected a non-negative number of metres, got {translation_m!r}")
    if not (math.isfinite(rotation_deg) and 0 <= rotation_deg <= 180):
        raise ValueError(f"rotation_deg: expected degrees in [0, 180], got {rotation_deg!r}")
    if direction not in DIRECTIONS:
        raise ValueError(f"direction: expected one of {list(DIRECTIONS)}, got {direction!r}")
    rng = np.random.default_rng(seed)
    offset_dir = _unit(rng, horizontal=direction == "horizontal")
    axis = _unit(rng, horizontal=False)
    rot = so3_exp(torch.from_numpy(axis * math.radians(rotation_deg))).numpy()
    out = np.concatenate([rot @ c2w[:, :3], (c2w[:, 3] + translation_m * offset_dir)[:, None]], 1)
    return Perturbation(out, offset_dir, axis)


def _unit(rng: np.random.Generator, horizontal: bool) -> np.ndarray:
    """A uniformly random unit vector (3,): on the sphere, or on the DRB y-z circle."""
    if horizontal:
        phi = rng.uniform(0.0, 2 * math.pi)
        return np.array([0.0, math.cos(phi), math.sin(phi)])
    while True:
        v = rng.standard_normal(3)
        n = float(np.linalg.norm(v))
        if n > 1e-9:
            return v / n
