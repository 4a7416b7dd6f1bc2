"""Grey-level box pyramids with image gradients, and bilinear lookups into them.

- Intensity: luma ``I = 0.299 R + 0.587 G + 0.114 B`` of RGB in [0, 1] (the weights of
  ``cv2.COLOR_RGB2GRAY``); uint8 images are divided by 255 first.
- Level ``l`` pixels are ``2^l x 2^l`` blocks of level-0 pixels: level-l pixel (column i, row j)
  is the *mean* of level-0 columns ``[i 2^l, (i + 1) 2^l)`` and rows ``[j 2^l, (j + 1) 2^l)``
  (a box pyramid). The image is cropped on the right and bottom to a multiple of
  ``2^(levels - 1)``. With pixel centres at ``+0.5`` (:class:`~latitude_edge.camera.PinholeCamera`)
  a level-0 coordinate ``u`` is the level-l coordinate ``u / 2^l``, exactly.
- Gradients ``dI/du``, ``dI/dv`` per level-l pixel (u = column, v = row, so v points *down* the
  image), central differences; zero on the one-pixel border, which :func:`sample` excludes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: RGB -> luma weights (as ``cv2.COLOR_RGB2GRAY``).
LUMA = np.array([0.299, 0.587, 0.114])


def luma(rgb: np.ndarray) -> np.ndarray:
    """Intensity (...) float64 of colours ``rgb`` (..., 3) in [0, 1]."""
    return np.asarray(rgb, dtype=np.float64) @ LUMA


def grey_image(image: np.ndarray, where: str = "image") -> np.ndarray:
    """(H, W) float32 intensity in [0, 1] of an RGB image (H, W, 3) uint8 or float in [0, 1],
    or of an already grey (H, W) one; errors name ``where``."""
    a = np.asarray(image)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3) or a.size == 0:
        raise ValueError(f"{where}: expected an (H, W, 3) RGB or (H, W) grey image, got shape {a.shape}")
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    elif np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float32, copy=False)
    else:
        raise ValueError(f"{where}: expected uint8 or float pixels, got dtype {a.dtype}")
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)
    if not np.isfinite(a).all():
        raise ValueError(f"{where}: pixels must be finite")
    return a


def box_halve(grey: np.ndarray) -> np.ndarray:
    """Means of 2 x 2 blocks of ``grey`` (H, W) -> (H // 2, W // 2) (odd last row/column dropped)."""
    h, w = grey.shape[0] // 2 * 2, grey.shape[1] // 2 * 2
    g = grey[:h, :w]
    return 0.25 * (g[0::2, 0::2] + g[0::2, 1::2] + g[1::2, 0::2] + g[1::2, 1::2])


@dataclass(frozen=True)
class PyramidLevel:
    """One level: ``table`` (H_l * W_l, 3) float32 rows ``[I, dI/du, dI/dv]`` (row-major pixels)."""

    width: int
    height: int
    table: np.ndarray

    @property
    def intensity(self) -> np.ndarray:
        """(H_l, W_l) intensities."""
        return self.table[:, 0].reshape(self.height, self.width)

    @property
    def gradient_energy(self) -> np.ndarray:
        """(H_l, W_l) squared gradient magnitude (intensity per level-l pixel, squared)."""
        return (self.table[:, 1] ** 2 + self.table[:, 2] ** 2).reshape(self.height, self.width)


@dataclass(frozen=True)
class Pyramid:
    """Box pyramid of an image, level 0 (full resolution) first."""

    levels: tuple[PyramidLevel, ...]

    @classmethod
    def build(cls, image: np.ndarray, levels: int, where: str = "image") -> "Pyramid":
        """Pyramid with ``levels`` levels of ``image`` (see :func:`grey_image` for what it takes).

        Raises ``ValueError`` naming ``where`` when the image is too small for that many levels
        (the coarsest level needs at least 4 x 4 pixels).
        """
        if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
            raise ValueError(f"pyramid levels: expected a positive integer, got {levels!r}")
        grey = grey_image(image, where)
        s = 1 << (levels - 1)
        h, w = grey.shape[0] // s * s, grey.shape[1] // s * s
        if h // s < 4 or w // s < 4:
            raise ValueError(f"{where}: {grey.shape[1]}x{grey.shape[0]} pixels is too small for {levels} pyramid levels")
        g = np.ascontiguousarray(grey[:h, :w])
        out = []
        for level in range(levels):
            if level:
                g = box_halve(g)
            out.append(_level(g))
        return cls(tuple(out))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of level 0 after cropping."""
        return self.levels[0].width, self.levels[0].height


def _level(grey: np.ndarray) -> PyramidLevel:
    h, w = grey.shape
    table = np.zeros((h, w, 3), np.float32)
    table[..., 0] = grey
    table[:, 1:-1, 1] = 0.5 * (grey[:, 2:] - grey[:, :-2])
    table[1:-1, :, 2] = 0.5 * (grey[2:, :] - grey[:-2, :])
    table[:, [0, -1], 1:] = 0.0
    table[[0, -1], :, 1:] = 0.0
    return PyramidLevel(w, h, table.reshape(h * w, 3))


def sample(level: PyramidLevel, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear ``[I, dI/du, dI/dv]`` (N, 3) float64 at level-l pixel coordinates ``uv`` (N, 2)
    (centres at +0.5), and the (N,) mask of points far enough inside (one pixel from the border)
    for the lookup and its gradient to be valid; rows outside the mask are zero."""
    x = uv[:, 0] - 0.5
    y = uv[:, 1] - 0.5
    ok = (x >= 1.0) & (x < level.width - 2.0) & (y >= 1.0) & (y < level.height - 2.0)
    x = np.where(ok, x, 1.0)
    y = np.where(ok, y, 1.0)
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    idx = y0.astype(np.intp) * level.width + x0.astype(np.intp)
    t = level.table
    top = t[idx] * (1.0 - fx) + t[idx + 1] * fx
    bottom = t[idx + level.width] * (1.0 - fx) + t[idx + level.width + 1] * fx
    out = top * (1.0 - fy) + bottom * fy
    out[~ok] = 0.0
    return out, ok
