"""Convergence tests over a window of steps: the pose stopped moving, or the loss stopped falling.

Adam's step size shrinks as the gradient's running mean averages out the pixel-sampling noise,
so "the estimate moved less than a threshold over the last W steps" is a plateau test that
does not depend on the loss level (which depends on the scene and the lighting). In a flat
valley of the photometric loss the pose may keep creeping while nothing is gained: the loss
test stops when the mean loss of the last W steps is not at least a fraction ``loss_rel``
below that of the W steps before.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .metrics import pose_errors
from .result import STOP_LOSS_PLATEAU, STOP_POSE_CONVERGED


class ConvergenceMonitor:
    """Feed one metric c2w (3, 4) and the step's loss per step with :meth:`update`.

    Pose test: every pose of the last ``window`` steps lies within ``translation_m`` metres and
    ``rotation_deg`` degrees of the newest one. Loss test (``loss_rel`` not ``None``):
    ``mean(last W losses) > (1 - loss_rel) mean(previous W losses)``.
    """

    def __init__(self, window: int, translation_m: float, rotation_deg: float, loss_rel: float | None = None):
        self._window = window
        self._poses: deque[np.ndarray] = deque(maxlen=window + 1)
        self._losses: deque[float] = deque(maxlen=2 * window)
        self._tol_m = translation_m
        self._tol_deg = rotation_deg
        self._loss_rel = loss_rel

    def update(self, c2w: np.ndarray, loss: float) -> str | None:
        """Add a step; returns :data:`STOP_POSE_CONVERGED`, :data:`STOP_LOSS_PLATEAU` or ``None``."""
        self._poses.append(np.asarray(c2w, dtype=np.float64))
        self._losses.append(float(loss))
        if self._pose_still():
            return STOP_POSE_CONVERGED
        if self._loss_flat():
            return STOP_LOSS_PLATEAU
        return None

    def _pose_still(self) -> bool:
        if len(self._poses) < self._poses.maxlen:
            return False
        newest = self._poses[-1]
        for old in list(self._poses)[:-1]:
            dt, dr = pose_errors(old, newest)
            if dt >= self._tol_m or dr >= self._tol_deg:
                return False
        return True

    def _loss_flat(self) -> bool:
        if self._loss_rel is None or len(self._losses) < self._losses.maxlen:
            return False
        losses = list(self._losses)
        before, last = np.mean(losses[: self._window]), np.mean(losses[self._window:])
        return bool(last > (1 - self._loss_rel) * before)
