"""Writer of datasets in the upstream Mega-NeRF layout (``latitude_edge.dataset.layout``).

Metadata ``.pt`` files hold the upstream keys and dtypes (``H``, ``W`` ints; ``c2w`` float32
(3, 4) normalised DRB, camera axes (right, up, back); ``intrinsics`` / ``distortion`` float32
(4)); images are lossless 8-bit PNG; ``coordinates.pt``, ``mappings.txt`` and the side file
``latitude.json`` are written by :meth:`DatasetWriter.close`, so a dataset without
``coordinates.pt`` is an unfinished one. Depth maps (side data) are float32 (H, W) ``.npy``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset.image_files import write_png
from latitude_edge.dataset.layout import (
    APPEARANCE_SPLITS, COORDINATES_FILE, DEPTH_DIR, KNOWN_SPLITS, MAPPINGS_FILE, METADATA_DIR, RGBS_DIR, SIDE_FILE,
    SIZE_DIVISOR,
)
from latitude_edge.dataset.metadata import check_c2w, coordinates_dict, metadata_dict
from latitude_edge.dataset.side_file import SideInfo
from latitude_edge.frames import Normalisation

#: ``pose_scale_factor`` = this times the largest camera offset from the box centre, so that
#: every normalised c2w entry lies in [-1, 1] with some room (upstream's converter asserts it).
SCALE_MARGIN = 1.05
#: Upstream's default ray length without a background model (``far``, normalised units).
UPSTREAM_FAR = 2.0


def normalisation_for_poses(c2w_metric: np.ndarray, ray_reach_m: float = 0.0) -> Normalisation:
    """Upstream-style ``coordinates.pt`` for metric c2w (N, 3, 4): origin = centre of the camera
    positions' bounding box (rounded to float32, as stored); scale = ``SCALE_MARGIN`` x the
    largest of: the largest per-axis camera offset from it, ``ray_reach_m / UPSTREAM_FAR`` (so
    that rays reaching ``ray_reach_m`` metres fit in upstream's ``far``) and 1 m."""
    t = np.asarray(c2w_metric, dtype=np.float64)[..., :3, 3].reshape(-1, 3)
    if t.shape[0] == 0 or not np.all(np.isfinite(t)):
        raise ValueError("normalisation_for_poses: expected at least one finite (3, 4) pose")
    if not (np.isfinite(ray_reach_m) and ray_reach_m >= 0):
        raise ValueError(f"normalisation_for_poses: ray_reach_m must be finite and >= 0, got {ray_reach_m}")
    origin = ((t.min(0) + t.max(0)) / 2).astype(np.float32).astype(np.float64)
    offset = float(np.abs(t - origin).max())
    return Normalisation(origin, SCALE_MARGIN * max(offset, ray_reach_m / UPSTREAM_FAR, 1.0))


class DatasetWriter:
    """Writes one dataset directory image by image; call :meth:`close` at the end.

    ``side``: the side-file template (its ``lighting`` and ``capture_groups`` are filled from :meth:`add`), or ``None``
    for a plain upstream dataset; ``side.has_depth`` makes a depth map mandatory per image.
    The directory must be new or empty.
    """

    def __init__(self, root: Path, normalisation: Normalisation, side: SideInfo | None = None) -> None:
        root = Path(root)
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise FileExistsError(f"{root}: output directory exists and is not empty")
        root.mkdir(parents=True, exist_ok=True)
        self.root = root
        self.normalisation = normalisation
        self._side = side
        self._lighting: dict[str, dict[str, Any]] = {}
        self._groups: dict[str, str] = {}
        self._mappings: list[tuple[str, str]] = []
        self._splits: dict[str, int] = {}
        self._names: set[str] = set()

    @property
    def counts(self) -> dict[str, int]:
        """Images written so far per split."""
        return dict(self._splits)

    def add(self, name: str, split: str, camera: PinholeCamera, c2w_metric: np.ndarray, rgb: np.ndarray,
            depth: np.ndarray | None = None, lighting: dict[str, Any] | None = None, original_name: str | None = None,
            capture_group: str | None = None) -> None:
        """Write image ``name`` (file stem) of ``split``.

        ``c2w_metric`` (3, 4) metric DRB; ``rgb`` float (H, W, 3) in [0, 1] (undistorted);
        ``depth`` float (H, W) metres along the ray, +inf for sky; ``lighting`` a JSON-ready
        dict and ``capture_group`` (e.g. the flight line) a name, both stored in the side file;
        ``original_name`` goes to ``mappings.txt``.
        """
        where = f"{self.root}: image {name!r}"
        if split not in KNOWN_SPLITS:
            raise ValueError(f"{where}: split must be one of {list(KNOWN_SPLITS)}, got {split!r}")
        if not name or Path(name).name != name or name.startswith(".") or name in self._names:
            raise ValueError(f"{where}: expected a new, plain file stem")
        if camera.width % SIZE_DIVISOR or camera.height % SIZE_DIVISOR:
            raise ValueError(f"{where}: image size {camera.width}x{camera.height} must be divisible by {SIZE_DIVISOR} (upstream val_scale_factor)")
        c2w_norm = self.normalisation.pose_to_normalised(check_c2w(c2w_metric, where))
        if np.abs(c2w_norm).max() > 1.0:
            raise ValueError(f"{where}: normalised c2w has entries outside [-1, 1] (max {np.abs(c2w_norm).max():.3f}); "
                             "the camera lies outside the normalisation's box")
        rgb = np.asarray(rgb)
        if rgb.shape != (camera.height, camera.width, 3) or not np.all(np.isfinite(rgb)):
            raise ValueError(f"{where}: rgb must be finite with shape {(camera.height, camera.width, 3)}, got {rgb.shape}")
        with_depth = self._side is not None and self._side.has_depth
        if (depth is not None) != with_depth:
            raise ValueError(f"{where}: depth {'required' if with_depth else 'not expected'} (side file has_depth={with_depth})")
        if (lighting is not None or capture_group is not None) and self._side is None:
            raise ValueError(f"{where}: lighting and capture groups need a side file")
        if capture_group is not None and (not isinstance(capture_group, str) or not capture_group):
            raise ValueError(f"{where}: capture_group must be a non-empty string, got {capture_group!r}")
        split_dir = self.root / split
        for sub in (METADATA_DIR, RGBS_DIR) + ((DEPTH_DIR,) if with_depth else ()):
            (split_dir / sub).mkdir(parents=True, exist_ok=True)
        if depth is not None:
            np.save(split_dir / DEPTH_DIR / f"{name}.npy", _checked_depth(depth, camera, where), allow_pickle=False)
        write_png(split_dir / RGBS_DIR / f"{name}.png", rgb)
        torch.save(metadata_dict(camera, c2w_norm), split_dir / METADATA_DIR / f"{name}.pt")
        if lighting is not None:
            self._lighting[name] = lighting
        if capture_group is not None:
            self._groups[name] = capture_group
        self._mappings.append((original_name or f"{name}.png", f"{name}.pt"))
        self._names.add(name)
        self._splits[split] = self._splits.get(split, 0) + 1

    def close(self) -> Path:
        """Write ``coordinates.pt``, ``mappings.txt`` and the side file; return the root."""
        if any(s in self._splits for s in APPEARANCE_SPLITS) and not all(s in self._splits for s in APPEARANCE_SPLITS):
            raise ValueError(f"{self.root}: a dataset with train or val images needs both splits, got {sorted(self._splits)}")
        lines = sorted(self._mappings)
        (self.root / MAPPINGS_FILE).write_text("".join(f"{orig},{meta}\n" for orig, meta in lines))
        if self._side is not None:
            dataclasses.replace(self._side, lighting=dict(self._lighting), capture_groups=dict(self._groups)).write(self.root / SIDE_FILE)
        torch.save(coordinates_dict(self.normalisation), self.root / COORDINATES_FILE)
        return self.root


def _checked_depth(depth: np.ndarray, camera: PinholeCamera, where: str) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float32)
    if d.shape != (camera.height, camera.width) or np.isnan(d).any() or (d <= 0).any():
        raise ValueError(f"{where}: depth must be (H, W) = {(camera.height, camera.width)} with values > 0 or +inf, got shape {d.shape}")
    return d
