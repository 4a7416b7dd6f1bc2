"""NeRF-rendered view synthesis for regressor training (paper section IV-B, "Data Augmentation").

For every training pose (metric DRB, c2w with camera axes x right, y up, z back):

- **position**: uniform in a horizontal ``height_m x width_m`` rectangle centred on the
  training position; "horizontal" is the DRB y/z plane: ``y += U(-W/2, W/2)`` (right),
  ``z += U(-H/2, H/2)`` (back); the altitude ``-x`` is kept exactly;
- **orientation**: the training rotation, left-multiplied (world frame) by
  ``Rz(c) Ry(b) Rx(a)`` with ``a, b, c ~ U(-theta, theta)``: a about DRB x (down, i.e. a
  heading change), b about y (right), c about z (back); :func:`perturbation_angles` recovers
  ``(a, b, c)`` (3-2-1 Euler angles of ``R_syn R_train^T``);
- **appearance**: ``(1 - w) * E[i] + w * E[j]`` for two random training appearance rows i, j and
  ``w ~ U(0, 1)`` (the renderer accepts float appearance vectors).

Images are rendered only at the epochs where :meth:`AugmentationConfig.refresh_due` holds and
kept as uint8 at the network input size; the number of views is capped by a memory budget.
Upstream LATITUDE does something else (+-0.05 normalised units on all three axes, +-5 degrees,
each image's own appearance; ``docs/upstream.md`` §5); the paper's scheme is implemented here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.geometry import euler321_to_matrix, matrix_to_euler321

from .pose_images import PoseImages, pose_images, to_uint8


@dataclass(frozen=True)
class AugmentationConfig:
    """Sampling extents (metres, degrees), views per training pose, refresh schedule (epochs),
    image memory budget (bytes) and the render resolution as a fraction of the input size."""

    height_m: float = 20.0
    width_m: float = 20.0
    theta_deg: float = 5.0
    views_per_pose: int = 1
    refresh_every: int = 50
    memory_budget_bytes: int = 256 * 2**20
    render_scale: float = 0.5

    def __post_init__(self) -> None:
        if not (self.height_m >= 0 and self.width_m >= 0 and 0 <= self.theta_deg < 90):
            raise ValueError(f"augmentation: expected height_m, width_m >= 0 and 0 <= theta_deg < 90, "
                             f"got {self.height_m}, {self.width_m}, {self.theta_deg}")
        if self.views_per_pose < 1 or self.refresh_every < 1 or self.memory_budget_bytes < 1:
            raise ValueError("augmentation: views_per_pose, refresh_every and memory_budget_bytes must be positive")
        if not 0 < self.render_scale <= 1:
            raise ValueError(f"augmentation.render_scale: expected a value in (0, 1], got {self.render_scale}")

    def refresh_due(self, epoch: int) -> bool:
        """Whether views are (re)rendered at the start of ``epoch`` (0, k, 2k, ...)."""
        return epoch % self.refresh_every == 0

    def max_views(self, height: int, width: int) -> int:
        """How many uint8 ``height x width`` RGB views fit the memory budget."""
        return self.memory_budget_bytes // (height * width * 3)


@dataclass(frozen=True)
class SyntheticPoses:
    """``c2w_metric`` float64 (M, 3, 4); ``source`` (M,) training-pose index; ``appearance_rows``
    (M, 2) and ``appearance_weight`` (M,): the view's appearance is
    ``(1 - w) * E[rows[:, 0]] + w * E[rows[:, 1]]``."""

    c2w_metric: torch.Tensor
    source: torch.Tensor
    appearance_rows: torch.Tensor
    appearance_weight: torch.Tensor

    def __len__(self) -> int:
        return int(self.source.shape[0])


def sample_poses(
    train_c2w_metric: torch.Tensor,
    appearance_rows: Sequence[int],
    config: AugmentationConfig,
    generator: torch.Generator,
    max_views: int | None = None,
) -> SyntheticPoses:
    """``views_per_pose`` synthetic poses around each (N, 3, 4) metric training pose; when more
    than ``max_views``, a random subset of that size (so refreshes cover different poses)."""
    c2w = torch.as_tensor(train_c2w_metric, dtype=torch.float64)
    rows = torch.as_tensor(list(appearance_rows), dtype=torch.long)
    if c2w.ndim != 3 or c2w.shape[1:] != (3, 4) or c2w.shape[0] == 0 or rows.numel() == 0:
        raise ValueError(f"augmentation: expected (N, 3, 4) training poses and appearance rows, got {tuple(c2w.shape)}, {rows.numel()} rows")
    source = torch.arange(c2w.shape[0]).repeat_interleave(config.views_per_pose)
    if max_views is not None and source.numel() > max_views:
        source = source[torch.randperm(source.numel(), generator=generator)[:max_views]]
    m = source.numel()
    u = torch.rand(m, 2, generator=generator, dtype=torch.float64) - 0.5
    offset = torch.stack([torch.zeros(m, dtype=torch.float64), u[:, 0] * config.width_m, u[:, 1] * config.height_m], -1)
    theta = math.radians(config.theta_deg)
    angles = (torch.rand(m, 3, generator=generator, dtype=torch.float64) * 2 - 1) * theta
    rotation = euler321_to_matrix(angles) @ c2w[source, :, :3]
    out = torch.cat([rotation, (c2w[source, :, 3] + offset)[..., None]], -1)
    pair = rows[torch.randint(rows.numel(), (m, 2), generator=generator)]
    weight = torch.rand(m, generator=generator, dtype=torch.float64)
    return SyntheticPoses(out, source, pair, weight)


def perturbation_angles(c2w_syn: torch.Tensor, c2w_train: torch.Tensor) -> torch.Tensor:
    """World-frame perturbation (..., 3) ``(a, b, c)`` radians (about DRB x, y, z) between poses."""
    return matrix_to_euler321(c2w_syn[..., :3, :3] @ c2w_train[..., :3, :3].transpose(-1, -2))


def mix_appearance(table: torch.Tensor, rows: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Interpolated appearance vectors (M, A) from an embedding table (R, A), (M, 2) rows and (M,) weights."""
    w = weight.to(table.dtype)[:, None]
    return (1 - w) * table[rows[:, 0]] + w * table[rows[:, 1]]


def camera_at_size(camera: PinholeCamera, width: int, height: int) -> PinholeCamera:
    """The undistorted pinhole camera of ``camera``'s image resized (no crop) to ``width x height``."""
    sx, sy = width / camera.width, height / camera.height
    return PinholeCamera(width, height, camera.fx * sx, camera.fy * sy, camera.cx * sx, camera.cy * sy)


class ViewRenderer(Protocol):
    """Renders one view: undistorted ``camera``, metric c2w (3, 4), appearance rows ``(i, j)`` and
    weight ``w`` -> float32 (H, W, 3) RGB in [0, 1] at the camera's size."""

    def __call__(self, camera: PinholeCamera, c2w_metric: np.ndarray, rows: tuple[int, int], weight: float) -> np.ndarray: ...


def render_views(
    poses: SyntheticPoses,
    cameras: Sequence[PinholeCamera],
    renderer: ViewRenderer,
    height: int,
    width: int,
    render_scale: float = 1.0,
    progress: Callable[[int, int], None] | None = None,
) -> PoseImages:
    """Render every pose with the camera of its source image, resized to ``width x height``.

    Rendering happens at ``render_scale`` times that size and is upsampled bilinearly (upstream
    renders at a quarter of the pixels and upsamples). Returns uint8 images with their targets.
    """
    out = np.empty((len(poses), height, width, 3), dtype=np.uint8)
    rw, rh = max(1, round(width * render_scale)), max(1, round(height * render_scale))
    for k in range(len(poses)):
        camera = camera_at_size(cameras[int(poses.source[k])], rw, rh)
        rows = (int(poses.appearance_rows[k, 0]), int(poses.appearance_rows[k, 1]))
        rgb = np.asarray(renderer(camera, poses.c2w_metric[k].numpy(), rows, float(poses.appearance_weight[k])), dtype=np.float32)
        if rgb.shape != (rh, rw, 3):
            raise ValueError(f"renderer: expected a ({rh}, {rw}, 3) image, got {rgb.shape}")
        if (rh, rw) != (height, width):
            rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_LINEAR)
        out[k] = to_uint8(rgb)
        if progress is not None:
            progress(k + 1, len(poses))
    return pose_images(out, poses.c2w_metric)


class Synthesiser:
    """The synthetic half of the training set, re-rendered on the refresh epochs.

    ``train_c2w_metric`` (N, 3, 4), ``cameras`` (N) and ``appearance_rows`` (N) describe the
    training images; ``height x width`` is the network input size.
    """

    def __init__(self, config: AugmentationConfig, renderer: ViewRenderer, train_c2w_metric: torch.Tensor,
                 cameras: Sequence[PinholeCamera], appearance_rows: Sequence[int], height: int, width: int, seed: int) -> None:
        self.config, self.renderer, self.cameras = config, renderer, list(cameras)
        self.train_c2w = torch.as_tensor(train_c2w_metric, dtype=torch.float64)
        self.rows, self.height, self.width = list(appearance_rows), height, width
        self.max_views = config.max_views(height, width)
        if self.max_views < 1:
            raise ValueError(f"augmentation.memory_budget_bytes: {config.memory_budget_bytes} bytes hold no {width}x{height} view")
        self.generator = torch.Generator().manual_seed(seed)
        self.views: PoseImages | None = None

    def refresh(self, epoch: int, progress: Callable[[int, int], None] | None = None) -> bool:
        """Re-sample and re-render if ``epoch`` is a refresh epoch; returns whether it did."""
        if not self.config.refresh_due(epoch):
            return False
        poses = sample_poses(self.train_c2w, self.rows, self.config, self.generator, self.max_views)
        self.views = None  # release the previous set before rendering the next one
        self.views = render_views(poses, self.cameras, self.renderer, self.height, self.width, self.config.render_scale, progress)
        return True
