"""The synthetic scene of the tracking tests, rendered lazily once per test session.

The seed-0 ``small`` city seen obliquely (45 degrees down, looking north) from 60 m by a
192 x 96 camera with a 90 degree horizontal field of view (and the same view at the default
480 x 240). Frame ``k`` is at ``C2W_0 exp(k * TWIST)`` (camera-frame twist per frame: 0.9 m
and 1.3 degrees), stamped ``k * FRAME_US``. Depth is exact (ray cast), so keyframes made from
these renders are exact up to aliasing of the unfiltered geometric edges. ``KEYFRAME``,
``ALIGN`` and ``TRACKER`` are the small-frame settings: three levels, 128 patches of 4 x 4.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.geometry import se3_exp
from latitude_edge.sim.city import City
from latitude_edge.sim.city_renderer import look_at, render_rays, render_rgbd
from latitude_edge.sim.lighting import Lighting
from latitude_edge.tracking.aligner import AlignConfig
from latitude_edge.tracking.keyframe import Keyframe, KeyframeConfig, keyframe_from_samples, keyframe_pixels
from latitude_edge.tracking.pyramid import Pyramid
from latitude_edge.tracking.tracker import TrackerConfig

CAMERA = PinholeCamera(192, 96, 96.0, 96.0, 96.0, 48.0)
CAMERA_480 = PinholeCamera(480, 240, 240.0, 240.0, 240.0, 120.0)
KEYFRAME = KeyframeConfig(levels=3, patches=128)
ALIGN = AlignConfig(iterations=(6, 6, 8))
TRACKER = TrackerConfig(keyframe=KEYFRAME, align=ALIGN)
C2W_0 = look_at((-60.0, 0.0, 30.0), (0.0, 0.0, -30.0))
TWIST = np.array([0.7, -0.5, 0.3, *np.radians([0.8, -0.6, 0.9])])
FRAME_US = 100_000
LIGHTING = Lighting()


@lru_cache(maxsize=1)
def city() -> City:
    return City.generate(0, "small")


def pose(k: float) -> np.ndarray:
    """c2w (3, 4) of frame ``k`` (any real k)."""
    t = np.eye(4)
    t[:3] = C2W_0
    return (t @ se3_exp(torch.from_numpy(k * TWIST)).numpy())[:3]


@lru_cache(maxsize=None)
def frame(k: int, camera: PinholeCamera = CAMERA) -> tuple[np.ndarray, np.ndarray]:
    """``rgb`` (H, W, 3) float32 and ``depth`` (H, W) metres of frame ``k`` seen by ``camera``."""
    rgb, depth = render_rgbd(city(), camera, pose(k), LIGHTING)
    rgb.setflags(write=False)
    depth.setflags(write=False)
    return rgb, depth


def ray_source(config: KeyframeConfig = KEYFRAME):
    """A tracker keyframe source that ray-casts the city at the selected pixels only (the
    same samples a NeRF render would be asked for)."""

    def source(camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid) -> Keyframe:
        uv = keyframe_pixels(guide, config)
        origins, dirs = camera.rays(torch.as_tensor(c2w, dtype=torch.float64), torch.from_numpy(uv))
        rgb, depth = render_rays(city(), origins, dirs, LIGHTING, pixel_angle_rad=1.0 / camera.fx)
        return keyframe_from_samples(camera, c2w, uv, rgb.double().numpy(), depth.double().numpy(), config)

    return source
