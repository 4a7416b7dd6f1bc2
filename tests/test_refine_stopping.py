"""ConvergenceMonitor on synthetic pose and loss sequences."""

import numpy as np

from latitude_edge.refine import STOP_LOSS_PLATEAU, STOP_POSE_CONVERGED
from latitude_edge.refine.stopping import ConvergenceMonitor


def _pose(x: float) -> np.ndarray:
    return np.concatenate([np.eye(3), [[x], [0.0], [0.0]]], 1)


def test_pose_test_needs_a_full_window_within_the_thresholds():
    m = ConvergenceMonitor(window=3, translation_m=0.01, rotation_deg=0.1)
    reasons = [m.update(_pose(x), 1.0 / (i + 1)) for i, x in enumerate([0.0, 0.5, 0.502, 0.504, 0.506, 0.507])]
    # window of 3 steps = 4 poses: [0.5, 0.502, 0.504, 0.506] is the first one within 1 cm
    assert reasons == [None, None, None, None, STOP_POSE_CONVERGED, STOP_POSE_CONVERGED]


def test_rotation_threshold_counts_too():
    m = ConvergenceMonitor(window=1, translation_m=1.0, rotation_deg=0.1)
    m.update(_pose(0.0), 1.0)
    turned = _pose(0.0)
    turned[:, :3] = [[1, 0, 0], [0, np.cos(0.01), -np.sin(0.01)], [0, np.sin(0.01), np.cos(0.01)]]  # 0.57 deg
    assert m.update(turned, 1.0) is None


def test_loss_plateau_compares_consecutive_window_means():
    m = ConvergenceMonitor(window=2, translation_m=1e-9, rotation_deg=1e-9, loss_rel=0.1)
    falling = [m.update(_pose(float(i)), 0.5 ** i) for i in range(6)]
    assert falling == [None] * 6
    m = ConvergenceMonitor(window=2, translation_m=1e-9, rotation_deg=1e-9, loss_rel=0.1)
    flat = [m.update(_pose(float(i)), v) for i, v in enumerate([1.0, 0.9, 0.9, 0.85])]
    assert flat == [None, None, None, STOP_LOSS_PLATEAU]  # 0.875 > 0.9 * 0.95
    m = ConvergenceMonitor(window=2, translation_m=1e-9, rotation_deg=1e-9, loss_rel=None)
    assert [m.update(_pose(float(i)), 1.0) for i in range(6)] == [None] * 6
