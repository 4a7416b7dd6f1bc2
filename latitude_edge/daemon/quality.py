"""The quality gate: is a :class:`LocalisationResult` good enough to send to the autopilot?

Checks, in order (the first failure names the verdict): a finite pose with a proper rotation
(``nonfinite``), the map box (``bounds``), the photometric residual (``residual``), agreement
with the regressor prior (``prior``), and, while tracking, the motion bound from the last
accepted pose (``motion``): ``motion_slack_m + max_speed_m_s * dt`` metres and
``motion_slack_deg + max_angular_rate_deg_s * dt`` degrees, ``dt`` from the capture stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..config import GateSection
from ..geometry import geodesic_angle
from .localiser import LocalisationResult


@dataclass(frozen=True)
class Verdict:
    """``ok``, or the failed check's ``reason`` with a human-readable ``detail``."""

    ok: bool
    reason: str = ""
    detail: str = ""


@dataclass(frozen=True)
class PoseStamp:
    """A map-frame camera pose ``c2w`` (3, 4), metric DRB, at capture time ``usec``."""

    usec: int
    c2w: np.ndarray


PASS = Verdict(True)
#: The gate's failure reasons, in the order they are checked.
REASONS = ("nonfinite", "bounds", "residual", "prior", "motion")


def motion_bound(gate: GateSection, dt_s: float) -> tuple[float, float]:
    """How far (metres, degrees) the camera may plausibly move in ``dt_s`` seconds."""
    dt_s = max(dt_s, 0.0)
    return gate.motion_slack_m + gate.max_speed_m_s * dt_s, gate.motion_slack_deg + gate.max_angular_rate_deg_s * dt_s


def pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (metres) and rotation (degrees) between two (3, 4) poses."""
    ang = geodesic_angle(torch.from_numpy(np.asarray(a[:, :3], np.float64)), torch.from_numpy(np.asarray(b[:, :3], np.float64)))
    return float(np.linalg.norm(np.asarray(a)[:, 3] - np.asarray(b)[:, 3])), math.degrees(float(ang))


def check(result: LocalisationResult, usec: int, gate: GateSection, previous: PoseStamp | None) -> Verdict:
    """Judge ``result`` for the frame captured at ``usec``; ``previous`` only while tracking."""
    c2w = np.asarray(result.c2w, dtype=np.float64)
    if c2w.shape != (3, 4) or not np.all(np.isfinite(c2w)):
        return Verdict(False, "nonfinite", f"c2w must be a finite 3x4 matrix, got shape {c2w.shape}")
    r = c2w[:, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        return Verdict(False, "nonfinite", "c2w rotation is not a proper rotation")
    if gate.bounds_min_drb_m:
        t = c2w[:, 3]
        if np.any(t < gate.bounds_min_drb_m) or np.any(t > gate.bounds_max_drb_m):
            return Verdict(False, "bounds", f"position {np.round(t, 2).tolist()} m is outside the map box")
    if not (np.isfinite(result.residual) and result.residual <= gate.max_residual):
        return Verdict(False, "residual", f"photometric residual {result.residual:.4g} > {gate.max_residual:g}")
    if result.prior_c2w is not None:
        dist, ang = pose_distance(c2w, result.prior_c2w)
        if dist > gate.max_prior_position_m or ang > gate.max_prior_angle_deg:
            return Verdict(False, "prior", f"{dist:.1f} m / {ang:.1f} deg from the prior")
    if previous is not None:
        dist, ang = pose_distance(c2w, previous.c2w)
        max_m, max_deg = motion_bound(gate, (usec - previous.usec) * 1e-6)
        if dist > max_m or ang > max_deg:
            return Verdict(False, "motion", f"moved {dist:.1f} m / {ang:.1f} deg, bound {max_m:.1f} m / {max_deg:.1f} deg")
    return PASS
