"""Upstream per-image metadata and ``coordinates.pt``: parsing with checks, and building.

Metadata dict (upstream §2.3): ``H``, ``W`` ints (pixels); ``c2w`` float32 (3, 4) ``[R | t]`` in
*normalised* DRB with camera axes (right, up, back); ``intrinsics`` float32 (4) ``[fx, fy, cx,
cy]`` pixels at W x H; ``distortion`` float32 (4) OpenCV ``[k1, k2, p1, p2]`` (the images are
already undistorted; a missing ``distortion`` reads as zeros). ``coordinates.pt``:
``origin_drb`` float32 (3) metres, ``pose_scale_factor`` float (metres per normalised unit).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..camera import PinholeCamera
from ..frames import Normalisation
from .layout import DatasetError

#: Largest accepted ``|R^T R - I|`` entry of a stored rotation (float32 storage rounds at ~1e-7).
ORTHONORMAL_TOLERANCE = 1e-4


def finite_array(value: Any, where: str, key: str, error: type[Exception] = DatasetError) -> np.ndarray:
    """``value`` (tensor, array, list of numbers or 0-d tensors) as a finite float64 array.

    Raises ``error`` naming ``where`` (the file) and ``key`` when it is not numeric or not finite.
    """
    if isinstance(value, (list, tuple)):
        value = [v.item() if isinstance(v, torch.Tensor) and v.numel() == 1 else v for v in value]
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().double().numpy()
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{where}: key {key!r}: expected numbers, got {type(value).__name__}") from None
    if not np.all(np.isfinite(arr)):
        raise error(f"{where}: key {key!r}: expected finite numbers, got {arr.tolist()}")
    return arr


def _require(d: Any, keys: tuple[str, ...], where: str) -> None:
    if not isinstance(d, dict):
        raise DatasetError(f"{where}: expected a dict with keys {list(keys)}, got {type(d).__name__}")
    missing = [k for k in keys if k not in d]
    if missing:
        raise DatasetError(f"{where}: missing key(s) {missing} (expected {list(keys)})")


def _positive_int(value: Any, where: str, key: str) -> int:
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_floating_point():
        value = int(value.item())
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise DatasetError(f"{where}: key {key!r}: expected a positive integer, got {value!r}")
    return int(value)


def check_c2w(c2w: Any, where: str, key: str = "c2w") -> np.ndarray:
    """A finite (3, 4) ``[R | t]`` with orthonormal, right-handed ``R`` -> float64 copy."""
    arr = finite_array(c2w, where, key)
    if arr.shape != (3, 4):
        raise DatasetError(f"{where}: key {key!r}: expected shape (3, 4) [R | t], got {arr.shape}")
    r = arr[:, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > ORTHONORMAL_TOLERANCE or np.linalg.det(r) <= 0:
        raise DatasetError(
            f"{where}: key {key!r}: rotation part is not orthonormal with det +1 "
            f"(max |R^T R - I| = {err:.2e}, det = {np.linalg.det(r):.4f})"
        )
    return arr


def parse_metadata(d: Any, where: str) -> tuple[PinholeCamera, np.ndarray]:
    """Check an upstream metadata dict; return its camera and normalised c2w (3, 4) float64."""
    _require(d, ("H", "W", "c2w", "intrinsics"), where)
    height = _positive_int(d["H"], where, "H")
    width = _positive_int(d["W"], where, "W")
    c2w = check_c2w(d["c2w"], where)
    intrinsics = finite_array(d["intrinsics"], where, "intrinsics").reshape(-1)
    if intrinsics.shape != (4,) or np.any(intrinsics <= 0):
        raise DatasetError(f"{where}: key 'intrinsics': expected 4 positive numbers [fx, fy, cx, cy], got {intrinsics.tolist()}")
    distortion = np.zeros(4)
    if "distortion" in d:
        distortion = finite_array(d["distortion"], where, "distortion").reshape(-1)
        if distortion.shape != (4,):
            raise DatasetError(f"{where}: key 'distortion': expected 4 numbers [k1, k2, p1, p2], got {distortion.tolist()}")
    return PinholeCamera.from_intrinsics(width, height, intrinsics, distortion), c2w


def metadata_dict(camera: PinholeCamera, c2w_normalised: np.ndarray) -> dict[str, Any]:
    """Upstream metadata dict with upstream dtypes (ints, float32 tensors) for one image."""
    return {
        "H": camera.height,
        "W": camera.width,
        "c2w": torch.tensor(np.asarray(c2w_normalised), dtype=torch.float32),
        "intrinsics": torch.tensor(camera.intrinsics, dtype=torch.float32),
        "distortion": torch.tensor(camera.distortion, dtype=torch.float32),
    }


def parse_coordinates(d: Any, where: str) -> Normalisation:
    """Check an upstream ``coordinates.pt`` dict -> :class:`Normalisation`."""
    _require(d, ("origin_drb", "pose_scale_factor"), where)
    origin = finite_array(d["origin_drb"], where, "origin_drb").reshape(-1)
    if origin.shape != (3,):
        raise DatasetError(f"{where}: key 'origin_drb': expected 3 numbers (DRB metres), got {origin.tolist()}")
    scale = finite_array(d["pose_scale_factor"], where, "pose_scale_factor").reshape(-1)
    if scale.shape != (1,) or scale[0] <= 0:
        raise DatasetError(f"{where}: key 'pose_scale_factor': expected one positive number, got {scale.tolist()}")
    return Normalisation(origin, float(scale[0]))


def coordinates_dict(normalisation: Normalisation) -> dict[str, Any]:
    """Upstream ``coordinates.pt`` dict: ``origin_drb`` float32 (3), ``pose_scale_factor`` float."""
    return {
        "origin_drb": torch.tensor(normalisation.origin_drb, dtype=torch.float32),
        "pose_scale_factor": float(normalisation.pose_scale_factor),
    }
