"""Dataset images as the refinement takes them: undistorted, with their ideal pinhole camera.

One helper for the evaluation (:class:`~.runner.TrialRunner`) and the bench
(:mod:`latitude_edge.benchmark.refinement_vs_tracking`), so both refine the same pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import PinholeCamera

#: The note a trial record carries when its image was undistorted.
UNDISTORT_NOTE = "image undistorted (cv2.remap, bilinear) before refinement"


def undistort_image(rgb: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, PinholeCamera]:
    """A float32 (H, W, 3) RGB image in [0, 1] seen by ``camera`` -> the undistorted image
    (bilinear ``cv2.remap`` with :meth:`PinholeCamera.undistort_maps`, clipped to [0, 1]) and
    its ideal camera (same size and intrinsics, no distortion). Without distortion both come
    back unchanged."""
    if not camera.has_distortion:
        return rgb, camera
    out = np.clip(cv2.remap(rgb, *camera.undistort_maps(), cv2.INTER_LINEAR), 0.0, 1.0)
    return out, PinholeCamera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
