"""Image/pose sets held in memory for regressor training (real photos or NeRF renders).

Images are stored as uint8 (N, H, W, 3) at the network input size (4x smaller than float32);
targets are metric DRB positions (N, 3) metres and unit quaternions (N, 4) ``(w, x, y, z)``,
``w >= 0``, of the camera-to-world rotation (camera x right, y up, z back).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from latitude_edge.geometry import matrix_to_quat


@dataclass(frozen=True)
class PoseImages:
    """``images`` uint8 (N, H, W, 3), ``positions`` float32 (N, 3) m, ``quaternions`` float32 (N, 4)."""

    images: torch.Tensor
    positions: torch.Tensor
    quaternions: torch.Tensor

    def __post_init__(self) -> None:
        n = self.images.shape[0]
        if self.images.dtype != torch.uint8 or self.images.ndim != 4 or self.images.shape[3] != 3:
            raise ValueError(f"images: expected uint8 (N, H, W, 3), got {self.images.dtype} {tuple(self.images.shape)}")
        if tuple(self.positions.shape) != (n, 3) or tuple(self.quaternions.shape) != (n, 4):
            raise ValueError(f"poses: expected ({n}, 3) positions and ({n}, 4) quaternions, "
                             f"got {tuple(self.positions.shape)} and {tuple(self.quaternions.shape)}")

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes held by the images."""
        return self.images.numel()

    def batch(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Rows ``index`` as ``(images float32 (B, 3, H, W) in [0, 1], positions, quaternions)``."""
        images = self.images[index].permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return images, self.positions[index], self.quaternions[index]


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """float RGB in [0, 1] (any shape) -> uint8 (rounded, clipped)."""
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def pose_targets(c2w_metric: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Metric c2w (N, 3, 4) -> float32 positions (N, 3) metres and quaternions (N, 4), ``w >= 0``."""
    c2w = torch.as_tensor(np.asarray(c2w_metric), dtype=torch.float64)
    return c2w[:, :, 3].to(torch.float32), matrix_to_quat(c2w[:, :, :3]).to(torch.float32)


def pose_images(images_u8: np.ndarray, c2w_metric: torch.Tensor | np.ndarray) -> PoseImages:
    """Build a :class:`PoseImages` from uint8 images (N, H, W, 3) and metric c2w (N, 3, 4)."""
    positions, quaternions = pose_targets(c2w_metric)
    return PoseImages(torch.from_numpy(np.ascontiguousarray(images_u8)), positions, quaternions)
