"""Convergence test: the pose stopped moving over a window of steps.

Adam's step size shrinks as the gradient's running mean averages out the pixel-sampling noise,
so "the estimate moved less than a threshold over the last W steps" is a robust plateau test
that does not depend on the loss level (which depends on the scene and the lighting).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .metrics import pose_errors


class ConvergenceMonitor:
    """Converged once every pose of the last ``window`` steps lies within ``translation_m``
    metres and ``rotation_deg`` degrees of the newest one.

    Feed it metric c2w (3, 4) poses, one per step, with :meth:`update`; :meth:`reset` empties
    the window (e.g. when the band weights change, so a plateau is measured at fixed weights).
    """

    def __init__(self, window: int, translation_m: float, rotation_deg: float):
        self._poses: deque[np.ndarray] = deque(maxlen=window + 1)
        self._tol_m = translation_m
        self._tol_deg = rotation_deg

    def reset(self) -> None:
        """Forget the window."""
        self._poses.clear()

    def update(self, c2w: np.ndarray) -> bool:
        """Add the pose after a step; True when the window is full and within the thresholds."""
        self._poses.append(np.asarray(c2w, dtype=np.float64))
        if len(self._poses) < self._poses.maxlen:
            return False
        newest = self._poses[-1]
        for old in list(self._poses)[:-1]:
            dt, dr = pose_errors(old, newest)
            if dt >= self._tol_m or dr >= self._tol_deg:
                return False
        return True
