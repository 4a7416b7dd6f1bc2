"""Held-out evaluation of a trained map on val images (upstream protocol: right halves).

Val images are trained on their left halves only (upstream.md §2.4), so colour PSNR and depth
error are measured on the right halves, rendering deterministically through the blended cells.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from latitude_edge.dataset import Dataset, ImageRecord
from latitude_edge.nerf.renderer import MapRenderer

from .trainer import psnr


@dataclass
class ViewResult:
    """One val view: ``psnr_db`` on the right half, ``depth_median_err_m`` there (``None`` when
    the dataset has no depth) and the full-image render for plots."""

    name: str
    psnr_db: float
    depth_median_err_m: float | None
    rendered: np.ndarray
    rendered_depth_m: np.ndarray
    truth: np.ndarray


def evaluate_views(renderer: MapRenderer, dataset: Dataset, records: list[ImageRecord]) -> list[ViewResult]:
    """Render ``records`` at their poses with their own appearance rows and score the right halves."""
    results = []
    for i, record in enumerate(records):
        print(f"\rval render {i + 1}/{len(records)}", end="", file=sys.stderr, flush=True)
        rgb, depth = renderer.render_image(record.camera, record.c2w_metric, int(record.appearance_index))
        truth = dataset.load_rgb(record)
        half = record.camera.width // 2
        score = psnr(float(np.mean((rgb[:, half:] - truth[:, half:]) ** 2)))
        depth_err = None
        if record.depth_path is not None:
            true_depth = dataset.load_depth(record)[:, half:]
            finite = np.isfinite(true_depth)
            if finite.any():
                depth_err = float(np.median(np.abs(depth[:, half:][finite] - true_depth[finite])))
        results.append(ViewResult(record.name, score, depth_err, rgb, depth, truth))
    print(file=sys.stderr)
    return results
