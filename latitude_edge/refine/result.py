"""What a refinement returns: the pose, why it stopped, residuals, timings and the history."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: ``RefineResult.stop_reason`` values.
STOP_MAX_STEPS = "max_steps"
STOP_POSE_CONVERGED = "pose_converged"
STOP_LOSS_PLATEAU = "loss_plateau"


@dataclass
class RefineHistory:
    """Per-step records (index = step) and the pose every ``pose_every`` steps.

    ``losses``: the step's photometric MSE (mean over pixels and RGB channels, [0, 1] colours)
    at the pose *before* the step's update. ``xyz_bands_on`` / ``dir_bands_on``: sum of the band
    weights in force (L when at full bandwidth). ``learning_rates``: the pose learning rate.
    ``pose_steps`` / ``poses``: metric c2w (3, 4) after those steps (step -1 = the initial pose).
    ``cells``: the cells rendered at each step. ``polish_losses``: with a polish, the MSE on its
    pixels before it and after each accepted Levenberg-Marquardt step (empty without).
    """

    losses: list[float] = field(default_factory=list)
    xyz_bands_on: list[float] = field(default_factory=list)
    dir_bands_on: list[float] = field(default_factory=list)
    learning_rates: list[float] = field(default_factory=list)
    cells: list[list[int]] = field(default_factory=list)
    pose_steps: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    polish_losses: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready form (poses as nested lists)."""
        return {"losses": self.losses, "xyz_bands_on": self.xyz_bands_on, "dir_bands_on": self.dir_bands_on,
                "learning_rates": self.learning_rates, "cells": self.cells, "pose_steps": self.pose_steps,
                "poses": [p.tolist() for p in self.poses], "polish_losses": self.polish_losses}


@dataclass
class RefineResult:
    """Outcome of :func:`latitude_edge.refine.refine_pose`.

    ``c2w``: refined metric c2w (3, 4) float64 (a proper rigid pose; with
    ``average_last_steps`` the mean of the last iterates, which ``history`` keeps; with
    ``polish_iterations`` that pose polished). ``stop_reason``:
    :data:`STOP_MAX_STEPS`, :data:`STOP_POSE_CONVERGED` or :data:`STOP_LOSS_PLATEAU`. ``steps``: Adam steps taken.
    ``initial_residual`` / ``final_residual``: photometric MSE at the initial / refined pose on
    the same fixed random pixels at full bandwidth. ``wall_time_s``: seconds for the whole call.
    ``method``: ``"<parametrisation>+<schedule>"``. ``appearance``: what was rendered with
    (:meth:`~latitude_edge.refine.appearance.Appearance.to_dict`). ``notes``: fallbacks taken.
    """

    c2w: np.ndarray
    stop_reason: str
    steps: int
    initial_residual: float
    final_residual: float
    wall_time_s: float
    method: str
    appearance: dict
    notes: list[str]
    history: RefineHistory

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"c2w": self.c2w.tolist(), "stop_reason": self.stop_reason, "steps": self.steps,
                "initial_residual": self.initial_residual, "final_residual": self.final_residual,
                "wall_time_s": self.wall_time_s, "method": self.method, "appearance": self.appearance,
                "notes": self.notes, "history": self.history.to_dict()}
