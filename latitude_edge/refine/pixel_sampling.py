"""Which pixels of the observed image each refinement step renders.

Pixels are addressed by ``(u, v)`` = (column, row) coordinates with centres at ``+0.5``, as
:class:`latitude_edge.camera.PinholeCamera` and training use. Two strategies:

- ``random``: ``n`` distinct pixels uniformly over the image, every step.
- ``interest_regions`` (iNeRF): keypoints (OpenCV SIFT, or the strongest image-gradient pixels)
  dilated into a mask; each step draws up to ``n`` distinct pixels from the mask and pads with
  pixels outside it. An image without keypoints falls back to ``random`` and says so in
  :attr:`PixelSampler.note` (upstream crashed there).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
import torch

log = logging.getLogger(__name__)


def keypoint_mask(image: np.ndarray, detector: str, max_keypoints: int, kernel: int, iterations: int) -> np.ndarray:
    """Boolean (H, W) mask of dilated keypoints of ``image`` (H, W, 3) float in [0, 1].

    ``detector``: ``"sift"`` (``cv2.SIFT_create(max_keypoints)``, keypoint centres rounded to the
    pixel containing them) or ``"gradient"`` (the ``max_keypoints`` pixels of largest Sobel
    gradient magnitude, ignoring flat pixels). Dilation: ``kernel`` x ``kernel`` square,
    ``iterations`` times (0: no dilation).
    """
    gray = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.float32), cv2.COLOR_RGB2GRAY)
    h, w = gray.shape
    mask = np.zeros((h, w), np.uint8)
    if detector == "sift":
        kps = cv2.SIFT_create(max_keypoints).detect((gray * 255).round().clip(0, 255).astype(np.uint8), None)
        for kp in kps:
            # OpenCV puts pixel centres at integer coordinates.
            mask[min(max(int(round(kp.pt[1])), 0), h - 1), min(max(int(round(kp.pt[0])), 0), w - 1)] = 1
    elif detector == "gradient":
        mag = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)).reshape(-1)
        top = np.argsort(-mag, kind="stable")[:max_keypoints]
        mask.reshape(-1)[top[mag[top] > 1e-3]] = 1
    else:
        raise ValueError(f"refine.keypoints: expected 'sift' or 'gradient', got {detector!r}")
    if iterations > 0 and mask.any():
        mask = cv2.dilate(mask, np.ones((kernel, kernel), np.uint8), iterations=iterations)
    return mask.astype(bool)


class PixelSampler:
    """Draws pixel batches from an observed image (H, W, 3) float32 in [0, 1].

    ``generator`` seeds every draw. :meth:`sample` returns ``uv`` (n, 2) float32 pixel
    coordinates (+0.5 centres) and the observed colours (n, 3) float32 at those pixels.
    """

    def __init__(self, image: np.ndarray, strategy: str, generator: torch.Generator, *, detector: str = "sift",
                 max_keypoints: int = 1024, kernel: int = 3, iterations: int = 1):
        self._h, self._w = image.shape[:2]
        self._rgb = torch.as_tensor(np.ascontiguousarray(image, dtype=np.float32)).reshape(-1, 3)
        self._gen = generator
        self.note: str | None = None
        self._inside: torch.Tensor | None = None
        self._outside: torch.Tensor | None = None
        if strategy == "interest_regions":
            mask = torch.as_tensor(keypoint_mask(image, detector, max_keypoints, kernel, iterations).reshape(-1))
            if mask.any():
                self._inside = torch.nonzero(mask)[:, 0]
                self._outside = torch.nonzero(~mask)[:, 0]
            else:
                self.note = f"no {detector} keypoints in the image: interest_regions fell back to random pixels"
                log.warning(self.note)
        elif strategy != "random":
            raise ValueError(f"refine.sampling: expected 'random' or 'interest_regions', got {strategy!r}")

    @property
    def pixel_count(self) -> int:
        """H * W."""
        return self._h * self._w

    def uniform(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``min(n, H W)`` distinct pixels uniformly over the image, whatever the strategy."""
        return self._gather(self._pick(torch.arange(self.pixel_count), n))

    def sample(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """One step's batch of ``min(n, H W)`` distinct pixels under the strategy."""
        if self._inside is None:
            return self.uniform(n)
        inside = self._pick(self._inside, n)
        outside = self._pick(self._outside, n - inside.numel())
        return self._gather(torch.cat([inside, outside]))

    def _pick(self, pool: torch.Tensor, n: int) -> torch.Tensor:
        if n <= 0 or pool.numel() == 0:
            return pool[:0]
        return pool[torch.randperm(pool.numel(), generator=self._gen)[:n]]

    def _gather(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rows, cols = flat // self._w, flat % self._w
        uv = torch.stack([cols, rows], -1).float() + 0.5
        return uv, self._rgb[flat]
