"""Pinhole camera with OpenCV ``k1 k2 p1 p2`` distortion, and rays exactly as upstream Mega-NeRF.

Conventions:

- Intrinsics ``(fx, fy, cx, cy)`` in pixels at ``width x height``; pixel ``(u, v)`` = (column,
  row), with pixel centres at ``+0.5`` (upstream ``center_pixels``).
- Camera axes in ``c2w``: x right, y up, z back; the camera looks along ``-z``. The ray through
  pixel centre ``(i + 0.5, j + 0.5)`` has camera direction
  ``normalise(((i + 0.5 - cx) / fx, -(j + 0.5 - cy) / fy, -1))``, rotated by ``R`` of c2w and
  normalised again; its origin is ``t`` of c2w.
- Distortion applies to *observed* images; rays and projections are for the undistorted
  (ideal pinhole) image, which ``cv2.remap`` with :meth:`PinholeCamera.undistort_maps` produces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class PinholeCamera:
    """An image size, pinhole intrinsics (pixels) and OpenCV ``(k1, k2, p1, p2)`` distortion."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = _number(self, name, "a positive integer number of pixels", lambda x: x > 0 and x.is_integer())
            object.__setattr__(self, name, int(v))
        for name in ("fx", "fy"):
            object.__setattr__(self, name, _number(self, name, "a finite positive number of pixels", lambda x: x > 0))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, _number(self, name, "a finite number of pixels", lambda x: True))
        try:
            dist = tuple(float(x) for x in self.distortion)
        except (TypeError, ValueError):
            dist = ()
        if len(dist) != 4 or not np.all(np.isfinite(dist)):
            raise ValueError(f"camera distortion: expected 4 finite numbers [k1, k2, p1, p2], got {self.distortion!r}")
        object.__setattr__(self, "distortion", dist)

    @classmethod
    def from_intrinsics(cls, width: int, height: int, intrinsics, distortion=(0.0, 0.0, 0.0, 0.0)) -> "PinholeCamera":
        """Build from upstream metadata ``intrinsics = [fx, fy, cx, cy]`` and ``distortion``."""
        values = np.asarray(intrinsics, dtype=np.float64).reshape(-1)
        if values.shape != (4,):
            raise ValueError(f"camera intrinsics: expected 4 numbers [fx, fy, cx, cy], got {values.tolist()}")
        fx, fy, cx, cy = (float(x) for x in values)
        return cls(width, height, fx, fy, cx, cy, tuple(np.asarray(distortion, dtype=np.float64).reshape(-1)))

    @property
    def intrinsics(self) -> np.ndarray:
        """``[fx, fy, cx, cy]`` float64."""
        return np.array([self.fx, self.fy, self.cx, self.cy])

    @property
    def k_matrix(self) -> np.ndarray:
        """3x3 camera matrix (image y down, optical z forward) in *our* pixel convention.

        OpenCV's pixel centres are at integers: functions that only map points through K (e.g.
        ``cv2.undistortPoints`` with ``P = K``) agree with ours, but anything sampling a pixel grid
        needs ``cx - 0.5, cy - 0.5`` (see :meth:`undistort_maps`).
        """
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, factor: float) -> "PinholeCamera":
        """The same camera at ``factor`` times the resolution (intrinsics scaled accordingly)."""
        w, h = round(self.width * factor), round(self.height * factor)
        sx, sy = w / self.width, h / self.height
        return PinholeCamera(w, h, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.distortion)

    def pixel_grid(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Pixel centres ``(u, v)`` of the whole image, (H*W, 2), row-major (v outer)."""
        j, i = torch.meshgrid(torch.arange(self.height, dtype=dtype), torch.arange(self.width, dtype=dtype), indexing="ij")
        return torch.stack([i.reshape(-1), j.reshape(-1)], -1) + 0.5

    def directions_camera(self, uv: torch.Tensor) -> torch.Tensor:
        """Unit camera-frame directions (N, 3) (x right, y up, z back) for pixel coords ``uv`` (N, 2)."""
        d = torch.stack([(uv[:, 0] - self.cx) / self.fx, -(uv[:, 1] - self.cy) / self.fy, -torch.ones_like(uv[:, 0])], -1)
        return d / d.norm(dim=-1, keepdim=True)

    def rays(self, c2w: torch.Tensor, uv: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """World rays for pixel coordinates ``uv`` (N, 2) (default: every pixel centre).

        ``c2w`` (3, 4) in any consistent world frame (metric or normalised DRB). Returns
        ``origins`` (N, 3) and unit ``directions`` (N, 3) in that frame, as upstream.
        """
        if uv is None:
            uv = self.pixel_grid(c2w.dtype)
        d_cam = self.directions_camera(uv.to(c2w.dtype))
        d = d_cam @ c2w[:3, :3].T
        d = d / d.norm(dim=-1, keepdim=True)
        return c2w[:3, 3].expand(d.shape), d

    def project(self, p_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project camera-frame points (N, 3) (x right, y up, z back) to pixel coordinates.

        Returns ``uv`` (N, 2) in the undistorted image (pixel-centre convention, so the centre of
        pixel (0, 0) is (0.5, 0.5)) and the positive depth along the optical axis ``-z`` (N,).
        """
        depth = -p_cam[:, 2]
        u = self.cx + self.fx * p_cam[:, 0] / depth
        v = self.cy - self.fy * p_cam[:, 1] / depth
        return torch.stack([u, v], -1), depth

    def distort_points(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted pixel coordinates (N, 2) -> where OpenCV's model puts them in the raw image."""
        k1, k2, p1, p2 = self.distortion
        x = (uv[:, 0] - self.cx) / self.fx
        y = (uv[:, 1] - self.cy) / self.fy
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd * self.fx + self.cx, yd * self.fy + self.cy], -1)

    def undistort_points(self, uv_raw: np.ndarray) -> np.ndarray:
        """Raw (distorted) pixel coordinates (N, 2) -> undistorted ones (OpenCV, iterative)."""
        pts = cv2.undistortPoints(
            np.asarray(uv_raw, np.float64).reshape(-1, 1, 2), self.k_matrix, np.array(self.distortion), P=self.k_matrix,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        )
        return pts.reshape(-1, 2)

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Precomputed ``cv2.remap`` maps from the raw image to the undistorted one (same K)."""
        # OpenCV puts pixel centres at integers; ours are at +0.5, hence the half-pixel shift.
        k = self.k_matrix - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
        return cv2.initUndistortRectifyMap(k, np.array(self.distortion), None, k, (self.width, self.height), cv2.CV_32FC1)

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(abs(x) > 0 for x in self.distortion)


def _number(cam: PinholeCamera, name: str, expected: str, ok: Callable[[float], bool]) -> float:
    """``cam.<name>`` as a finite float satisfying ``ok``, else a ValueError naming the field."""
    v = getattr(cam, name)
    try:
        x = float(v)
        good = not isinstance(v, (bool, str, bytes)) and np.isfinite(x) and ok(x)
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ValueError(f"camera {name}: expected {expected}, got {v!r}")
    return x
