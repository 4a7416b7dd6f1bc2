"""Exact heading augmentation of real photos: rotate the camera about its optical axis.

A camera rolled by ``phi`` about its own z axis (camera axes x right, y up, z back) sees the
same rays as before, only re-labelled: its c2w rotation is ``R' = R @ Rz(phi)`` and a ray with
direction ``d'`` in the new camera is ``d = Rz(phi) d'`` in the old one. So the rolled image is
the old image resampled at ``project(Rz(phi) d'(u', v'))``: no map, no depth, the label is exact.
For the nadir survey views this is a change of heading, so every place is seen at every heading
(the survey itself flies one random heading per place). Pixels that fall outside the original
image are black. The camera is the undistorted pinhole camera of the images at network input
size (:func:`~.augmentation.camera_at_size`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from latitude_edge.camera import PinholeCamera
from latitude_edge.geometry import euler321_to_matrix, matrix_to_quat, quat_to_matrix


def roll_matrix(phi: torch.Tensor) -> torch.Tensor:
    """``Rz(phi)`` (..., 3, 3) for angles ``phi`` (...) radians about the camera's z (back) axis."""
    zeros = torch.zeros_like(phi)
    return euler321_to_matrix(torch.stack([zeros, zeros, phi], -1))


def roll_images(images: torch.Tensor, camera: PinholeCamera, phi: torch.Tensor) -> torch.Tensor:
    """Images (B, 3, H, W) seen by ``camera`` (H x W) -> the views of the same camera rolled by
    ``phi`` (B,) radians about its optical axis (bilinear, black outside the original)."""
    b, _, h, w = images.shape
    if (h, w) != (camera.height, camera.width) or phi.shape != (b,):
        raise ValueError(f"roll_images: expected ({b},) angles and {w}x{h} images (the camera's size), "
                         f"got {tuple(phi.shape)} angles and a {camera.width}x{camera.height} camera")
    uv_new = camera.pixel_grid(torch.float64)                                   # (H*W, 2)
    d_new = camera.directions_camera(uv_new)                                    # (H*W, 3)
    d_old = torch.einsum("bij,nj->bni", roll_matrix(phi.to(torch.float64)), d_new)
    uv_old, _ = camera.project(d_old.reshape(-1, 3))
    scale = torch.tensor([2.0 / w, 2.0 / h], dtype=torch.float64)
    grid = (uv_old * scale - 1.0).reshape(b, h, w, 2)                           # align_corners=False
    return F.grid_sample(images, grid.to(images.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)


def roll_quaternions(q: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """c2w quaternions (B, 4) ``(w, x, y, z)`` of the rolled cameras: ``R @ Rz(phi)``, ``w >= 0``."""
    r = quat_to_matrix(q.to(torch.float64)) @ roll_matrix(phi.to(torch.float64))
    return matrix_to_quat(r).to(q.dtype)


@dataclass(frozen=True)
class RollAugmentation:
    """Roll every training image by ``U(-max_deg, max_deg)`` degrees (180: the full circle) about
    the optical axis of ``camera`` (the images' pinhole camera at network input size)."""

    camera: PinholeCamera
    max_deg: float = 180.0

    def __post_init__(self) -> None:
        if not 0 < self.max_deg <= 180:
            raise ValueError(f"roll augmentation: expected 0 < max_deg <= 180, got {self.max_deg}")

    def __call__(self, images: torch.Tensor, quaternions: torch.Tensor,
                 generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """A batch (B, 3, H, W) with its (B, 4) quaternions -> the rolled batch and labels."""
        phi = (torch.rand(images.shape[0], generator=generator, dtype=torch.float64) * 2 - 1) * math.radians(self.max_deg)
        return roll_images(images, self.camera, phi), roll_quaternions(quaternions, phi)
