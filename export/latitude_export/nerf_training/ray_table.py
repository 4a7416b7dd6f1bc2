"""Training rays of a dataset, in normalised DRB.

Upstream trains on every train image and on the *left half* of every val image; val metrics use
the right half (upstream.md §2.4). A :class:`RayTable` holds, per ray, its origin, unit
direction, target colour, metric depth (``+inf`` where unknown or sky) and appearance index.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from latitude_edge.dataset import Dataset, ImageRecord


@dataclass
class RayTable:
    """Rays (R of them): ``origins``/``dirs`` (R, 3) float32 normalised DRB (unit dirs),
    ``rgb`` (R, 3) float32 [0, 1], ``depth_m`` (R,) float32 metres along the ray (``inf``:
    unknown), ``appearance`` (R,) int64, ``image`` (R,) int32 index into ``names``."""

    origins: torch.Tensor
    dirs: torch.Tensor
    rgb: torch.Tensor
    depth_m: torch.Tensor
    appearance: torch.Tensor
    image: torch.Tensor
    names: list[str]

    def __len__(self) -> int:
        return int(self.origins.shape[0])

    def select(self, index: torch.Tensor) -> "RayTable":
        """The rays at ``index`` (a LongTensor or bool mask)."""
        return RayTable(self.origins[index], self.dirs[index], self.rgb[index], self.depth_m[index],
                        self.appearance[index], self.image[index], self.names)

    @property
    def has_depth(self) -> torch.Tensor:
        """(R,) bool: rays with a finite depth target."""
        return torch.isfinite(self.depth_m)


def pixel_region(record: ImageRecord, part: str) -> np.ndarray:
    """Flat pixel indices (row-major) of ``part`` = ``"all"``, ``"left"`` or ``"right"`` half."""
    w, h = record.camera.width, record.camera.height
    cols = np.arange(w)
    keep = {"all": np.ones(w, bool), "left": cols < w // 2, "right": cols >= w // 2}[part]
    return (np.arange(h)[:, None] * w + np.nonzero(keep)[0][None, :]).reshape(-1)


def build_ray_table(dataset: Dataset, records: Sequence[ImageRecord], parts: Sequence[str],
                    pixels_per_image: int | None, rng: np.random.Generator,
                    progress: Callable[[int, int], None] | None = None) -> RayTable:
    """Rays of ``records`` (one ``parts`` entry per record), optionally a random subset of
    ``pixels_per_image`` pixels each (drawn with ``rng``). Images without depth get ``inf``."""
    chunks: dict[str, list[torch.Tensor]] = {k: [] for k in ("o", "d", "rgb", "depth", "app", "img")}
    for i, (record, part) in enumerate(zip(records, parts)):
        pix = pixel_region(record, part)
        if pixels_per_image is not None and pixels_per_image < pix.size:
            pix = np.sort(rng.choice(pix, pixels_per_image, replace=False))
        w = record.camera.width
        uv = torch.from_numpy(np.stack([pix % w, pix // w], -1).astype(np.float64) + 0.5)
        c2w = torch.from_numpy(record.c2w_normalised)
        origins, dirs = record.camera.rays(c2w, uv)
        rgb = dataset.load_rgb(record).reshape(-1, 3)[pix]
        depth = dataset.load_depth(record).reshape(-1)[pix] if record.depth_path is not None else np.full(pix.size, np.inf, np.float32)
        chunks["o"].append(origins.float())
        chunks["d"].append(dirs.float())
        chunks["rgb"].append(torch.from_numpy(np.ascontiguousarray(rgb, dtype=np.float32)))
        chunks["depth"].append(torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)))
        chunks["app"].append(torch.full((pix.size,), int(record.appearance_index), dtype=torch.int64))
        chunks["img"].append(torch.full((pix.size,), i, dtype=torch.int32))
        if progress is not None:
            progress(i + 1, len(records))
    cat = {k: torch.cat(v) for k, v in chunks.items()}
    return RayTable(cat["o"], cat["d"], cat["rgb"], cat["depth"], cat["app"], cat["img"], [r.name for r in records])
