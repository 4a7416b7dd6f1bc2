"""The simulated camera's image of the city: rendered at a fraction of its resolution, then fitted.

Rendering at ``render_scale`` uses ``camera.scaled(render_scale)`` (intrinsics scaled, pixel
centres at +0.5); the bilinear resize back to the camera's size is centre-aligned too, so both
sizes see the same geometry and only sharpness is traded for render time.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import PinholeCamera
from .city import City
from .city_renderer import render_rgbd
from .lighting import Lighting


def render_native(city: City, camera: PinholeCamera, c2w: np.ndarray, lighting: Lighting, render_scale: float = 1.0) -> np.ndarray:
    """(h, w, 3) uint8 RGB of ``camera`` at ``c2w`` at ``camera.scaled(render_scale)``'s size."""
    cam = camera if render_scale == 1.0 else camera.scaled(render_scale)
    rgb, _ = render_rgbd(city, cam, c2w, lighting)
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def fit_to_camera(image: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """``image`` (h, w, 3) uint8 resized (bilinear, pixel centres aligned) to ``camera``'s size."""
    if image.shape[:2] == (camera.height, camera.width):
        return image
    return cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_LINEAR)


def render_view(city: City, camera: PinholeCamera, c2w: np.ndarray, lighting: Lighting, render_scale: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB of ``camera`` at ``c2w``, rendered at ``render_scale`` x the size."""
    return fit_to_camera(render_native(city, camera, c2w, lighting, render_scale), camera)
