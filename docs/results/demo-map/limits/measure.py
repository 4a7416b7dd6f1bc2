"""What limits the demo map's val PSNR: the measurements of README.md, rerunnable.

    python docs/results/demo-map/limits/measure.py DATASET [CHECKPOINT] > out.txt

With a dataset alone it prints the low-pass bound (val right halves against themselves, area
down-sampled by k and bilinearly up-sampled: the PSNR a map would score if it reproduced every
view exactly at 1/k of the resolution). With a grid checkpoint (`train-nerf --profile edge-grid`)
it also prints, on fixed random rays of the val right halves and of every twelfth training
image: PSNR under the eval sampler at two sample counts and under the training sampler around
the true depth, and how thick the rendered surface is (the standard deviation of the normalised
compositing weights along the ray, metres). Then how many of cell 0's hash-table rows each level
uses, PSNR with the finest hash levels zeroed, and training view 000012's error by image detail
(the picture: error_000012.png).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from latitude_edge.dataset import Dataset, load_dataset
from latitude_edge.maps.checkpoint import load_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.renderer import MapRenderer, render_rays
from latitude_export.nerf_training.depth_guided import render_depth_guided
from latitude_export.nerf_training.ray_table import RayTable, build_ray_table
from latitude_export.nerf_training.trainer import psnr


def lowpass_bound(dataset: Dataset, factors: tuple[int, ...] = (2, 3, 4, 6, 8)) -> None:
    """Mean / worst PSNR of the val right halves against their 1/k-resolution versions."""
    for k in factors:
        scores = []
        for record in dataset.split("val"):
            image = dataset.load_rgb(record).astype(np.float32)
            h, w = image.shape[:2]
            low = cv2.resize(image, (w // k, h // k), interpolation=cv2.INTER_AREA)
            up = cv2.resize(low, (w, h), interpolation=cv2.INTER_LINEAR)
            scores.append(psnr(float(np.mean((up[:, w // 2:] - image[:, w // 2:]) ** 2))))
        print(f"1/{k} resolution: {np.mean(scores):.2f} dB mean, {np.min(scores):.2f} dB worst")


def _score(model: MegaNeRF, rays: RayTable, description: MapDescription, coarse: int, fine: int) -> tuple[float, float]:
    """(PSNR dB, median surface thickness m) of ``rays`` under the eval sampler."""
    sampling = dataclasses.replace(description.sampling, coarse_samples=coarse, fine_samples=fine)
    with torch.no_grad():
        out = render_rays(model, rays.origins, rays.dirs, rays.appearance, sampling)
    w = out.weights / out.weights.sum(1, keepdim=True).clamp(min=1e-9)
    mean = (w * out.depths).sum(1, keepdim=True)
    thickness = ((w * (out.depths - mean) ** 2).sum(1)).sqrt() * description.normalisation.pose_scale_factor
    return psnr(float(torch.mean((out.rgb - rays.rgb) ** 2))), float(thickness.median())


def error_by_detail(description: MapDescription, model: MegaNeRF, dataset: Dataset, name: str, png: Path) -> None:
    """Render image ``name`` at its pose; print its PSNR over pixel groups ranked by the true
    image's gradient magnitude and write truth | render | 4 x |error| to ``png``."""
    record = next(r for r in dataset.records if r.name == name)
    renderer = MapRenderer(model, description.normalisation, description.sampling)
    rgb, _ = renderer.render_image(record.camera, record.c2w_metric, int(record.appearance_index))
    truth = dataset.load_rgb(record)
    squared = ((rgb - truth) ** 2).sum(-1)
    gy, gx = np.gradient(truth.mean(-1))
    detail = np.hypot(gx, gy)
    q50, q90 = np.quantile(detail, [0.5, 0.9])
    print(f"{name}: {psnr(float(squared.mean() / 3)):.2f} dB")
    for label, mask in (("smoother half", detail < q50), ("50-90 %", (detail >= q50) & (detail < q90)),
                        ("top 10 % gradient", detail >= q90)):
        print(f"{name} {label}: {squared[mask].sum() / squared.sum():.0%} of the squared error, {psnr(float(squared[mask].mean() / 3)):.2f} dB")
    strip = np.concatenate([truth, rgb, np.clip(4 * np.abs(rgb - truth), 0, 1)], 1)
    cv2.imwrite(str(png), cv2.cvtColor((strip * 255).round().astype(np.uint8), cv2.COLOR_RGB2BGR))


def ray_tables(dataset: Dataset) -> dict[str, RayTable]:
    """Fixed random rays (seed 5, 300 per image): the val right halves and every twelfth training image."""
    rng = np.random.default_rng(5)
    val = list(dataset.split("val"))
    train = list(dataset.split("train"))[::12]
    return {"val right halves": build_ray_table(dataset, val, ["right"] * len(val), 300, rng),
            "train images": build_ray_table(dataset, train, ["all"] * len(train), 300, rng)}


def sampler_check(description: MapDescription, model: MegaNeRF, tables: dict[str, RayTable]) -> None:
    """PSNR and surface thickness under the eval sampler at two sample counts, and PSNR under the
    training sampler (8 uniform + 8 samples around the true depth, sigma 1 m)."""
    scale = description.normalisation.pose_scale_factor
    generator = torch.Generator().manual_seed(0)
    for name, rays in tables.items():
        for coarse, fine in ((64, 64), (128, 256)):
            db, thick = _score(model, rays, description, coarse, fine)
            print(f"{name}: eval sampler {coarse}+{fine}: {db:.2f} dB, surface thickness median {thick:.2f} m")
        with torch.no_grad():
            rgb, _ = render_depth_guided(model, rays.origins, rays.dirs, rays.appearance, rays.depth_m / scale,
                                         description.sampling, 8, 8, 1.0 / scale, generator)
        print(f"{name}: training sampler 8+8 around the true depth: {psnr(float(torch.mean((rgb - rays.rgb) ** 2))):.2f} dB")


def level_ablation(description: MapDescription, model: MegaNeRF, tables: dict[str, RayTable]) -> None:
    """Cell 0's hash-table use per level, then PSNR with the finest levels' rows zeroed in every
    cell (the tables are restored afterwards)."""
    grid = model.cells[0].grid
    rows = grid.table.detach().view(grid.levels, grid.rows_per_level, -1)
    for level, resolution in enumerate(grid.resolutions):
        used = float((rows[level].abs().sum(1) > 1e-3).float().mean())
        print(f"cell 0 hash level {level} (resolution {resolution}): {used:.0%} of rows in use, rms {float(rows[level].pow(2).mean().sqrt()):.3f}")
    saved = [cell.grid.table.detach().clone() for cell in model.cells]
    for keep in range(grid.levels, 4, -2):
        for cell, table in zip(model.cells, saved):
            cell.grid.table.data.copy_(table)
            cell.grid.table.data[keep * cell.grid.rows_per_level:] = 0
        scores = ", ".join(f"{name} {_score(model, rays, description, 64, 64)[0]:.2f} dB" for name, rays in tables.items())
        print(f"hash levels kept {keep} (finest resolution {grid.resolutions[keep - 1]}): {scores}")
    for cell, table in zip(model.cells, saved):
        cell.grid.table.data.copy_(table)


if __name__ == "__main__":
    torch.set_num_threads(2)
    data = load_dataset(Path(sys.argv[1]))
    lowpass_bound(data)
    if len(sys.argv) > 2:
        desc, mega = load_map_checkpoint(Path(sys.argv[2]))
        rays = ray_tables(data)
        sampler_check(desc, mega.eval(), rays)
        level_ablation(desc, mega, rays)
        error_by_detail(desc, mega, data, "000012", Path(__file__).with_name("error_000012.png"))
