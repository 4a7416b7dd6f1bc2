"""Per-cell Mega-NeRF training on the CPU (upstream ``Runner.train`` semantics).

Each cell is trained independently as a single NeRF on the rays assigned to it
(:mod:`.cell_assignment`), with Adam and upstream's exponential learning-rate decay
(``lr * decay^(step / iterations)``), stratified jitter and sigma noise (training mode), the
appearance embedding of each ray's image, and optionally an L1 depth term (metres) when the
dataset has depth. Training state is checkpointed every ``checkpoint_every`` steps and a killed
run resumes where it stopped with identical random draws (the generator is reseeded at every
checkpoint boundary from (seed, cell, step)).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from latitude_edge.dataset import Dataset
from latitude_edge.maps.checkpoint import load_map_checkpoint, save_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.config import CellLayout
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.renderer import render_rays

from .cell_assignment import assign_rays
from .depth_guided import render_depth_guided
from .ray_table import RayTable, build_ray_table
from .resume import load_optimizer, read_state, save_optimizer, write_state


@dataclass(frozen=True)
class TrainSettings:
    """Knobs of :func:`train_cells` (per cell unless stated).

    ``depth_weight`` multiplies the mean absolute depth error in metres (0 disables it);
    ``pixels_per_image``: random pixels kept per image (``None``: all); ``assign_samples``:
    samples per ray for the cell assignment (upstream 1000); ``eval_rays``: held-out val rays
    (right halves) per cell for the PSNR curve; ``bf16``: CPU autocast (upstream trains with AMP);
    ``depth_guided``: ``(uniform, surface)`` samples per ray for :mod:`.depth_guided` training
    renders (``None``: the upstream coarse + fine sampler), surface spread
    ``depth_guided_sigma_m`` metres.
    """

    iterations: int = 2000
    batch_rays: int = 1024
    lr: float = 5e-4
    lr_decay_factor: float = 0.1
    depth_weight: float = 0.0
    eval_every: int = 250
    checkpoint_every: int = 1000
    pixels_per_image: int | None = None
    assign_samples: int = 256
    eval_rays: int = 2048
    seed: int = 0
    bf16: bool = False
    depth_guided: tuple[int, int] | None = None
    depth_guided_sigma_m: float = 1.0


class SectionTimer:
    """Wall time per named section, to say where training time goes."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - t0


def psnr(mse: float) -> float:
    """PSNR in dB of a mean squared error on [0, 1] colours."""
    return float(-10 * math.log10(max(mse, 1e-12)))


def _progress(msg: str) -> None:
    print(f"\r{msg}", end="", file=sys.stderr, flush=True)


def _single_cell(layout: CellLayout, c: int, field: MegaNeRFField) -> MegaNeRF:
    return MegaNeRF(CellLayout(layout.centroids[c:c + 1], (1, 1), layout.boundary_margin, layout.cluster_2d), [field])


def _ray_loss(model: MegaNeRF, rays: RayTable, description: MapDescription, settings: TrainSettings,
              training: bool, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """(total loss, colour MSE) of ``rays`` rendered through ``model``."""
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if settings.bf16 else nullcontext()
    scale = description.normalisation.pose_scale_factor
    with autocast:
        if training and settings.depth_guided is not None:
            rgb, depth = render_depth_guided(model, rays.origins, rays.dirs, rays.appearance, rays.depth_m / scale,
                                             description.sampling, *settings.depth_guided,
                                             settings.depth_guided_sigma_m / scale, generator)
        else:
            out = render_rays(model, rays.origins, rays.dirs, rays.appearance, description.sampling,
                              training=training, generator=generator)
            rgb, depth = out.rgb, out.depth
    mse = torch.mean((rgb.float() - rays.rgb) ** 2)
    loss = mse
    if settings.depth_weight > 0:
        valid = rays.has_depth
        if bool(valid.any()):
            depth_m = depth.float()[valid] * scale
            loss = loss + settings.depth_weight * torch.mean(torch.abs(depth_m - rays.depth_m[valid]))
    return loss, mse


def _eval_psnr(model: MegaNeRF, rays: RayTable, description: MapDescription, settings: TrainSettings) -> float | None:
    if len(rays) == 0:
        return None
    with torch.no_grad():
        _, mse = _ray_loss(model, rays, description, settings, training=False, generator=None)
    return psnr(float(mse))


def train_cells(dataset: Dataset, description: MapDescription, out_dir: Path, settings: TrainSettings,
                log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)) -> dict[str, Any]:
    """Train every cell of ``description`` on ``dataset``; write checkpoints into ``out_dir``.

    Resumes from ``out_dir`` when it holds a training state. Returns the per-cell training
    record (loss and held-out PSNR curves, ray counts, wall time per section).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    timer = SectionTimer()
    rng = np.random.default_rng(settings.seed)
    train_records = list(dataset.split("train")) + list(dataset.split("val"))
    parts = ["all"] * len(dataset.split("train")) + ["left"] * len(dataset.split("val"))
    with timer("ray_table"):
        log(f"building rays from {len(train_records)} images")
        table = build_ray_table(dataset, train_records, parts, settings.pixels_per_image, rng,
                                lambda i, n: _progress(f"rays: image {i}/{n}"))
        val_table = build_ray_table(dataset, dataset.split("val"), ["right"] * len(dataset.split("val")),
                                    settings.pixels_per_image, rng)
        print(file=sys.stderr)
    layout = description.layout
    with timer("cell_assignment"):
        log(f"assigning {len(table)} rays to {layout.cell_count} cells ({settings.assign_samples} samples per ray)")
        assignment = assign_rays(table.origins, table.dirs, description.sampling, layout, settings.assign_samples)
        val_assignment = assign_rays(val_table.origins, val_table.dirs, description.sampling, layout, settings.assign_samples)

    state = read_state(out_dir)
    if state is not None:
        if state.get("settings") != _settings_json(settings):
            raise ValueError(f"{out_dir}: holds a run with other settings; use a new --out or the same settings to resume")
        _, model = load_map_checkpoint(out_dir)
        log(f"resuming: {state['cells']}")
    else:
        torch.manual_seed(settings.seed)
        model = MegaNeRF(layout, [MegaNeRFField(f) for f in description.fields])
        state = {"settings": _settings_json(settings), "cells": {}}
    for c in range(layout.cell_count):
        _train_cell(c, model, table, assignment[:, c], val_table, val_assignment[:, c], description, settings,
                    out_dir, state, timer, rng, log)
    state["timing_s"] = dict(timer.seconds)
    save_map_checkpoint(out_dir, description, model)
    write_state(out_dir, state)
    return state


def _settings_json(settings: TrainSettings) -> dict[str, Any]:
    return json.loads(json.dumps(asdict(settings)))


def _train_cell(c: int, model: MegaNeRF, table: RayTable, mask: torch.Tensor, val_table: RayTable, val_mask: torch.Tensor,
                description: MapDescription, settings: TrainSettings, out_dir: Path, state: dict[str, Any],
                timer: SectionTimer, rng: np.random.Generator, log: Callable[[str], None]) -> None:
    record = state["cells"].setdefault(str(c), {"step": 0, "loss": [], "val_psnr": [], "rays": int(mask.sum())})
    if record["step"] >= settings.iterations:
        return
    rays_idx = torch.nonzero(mask).flatten()
    if rays_idx.numel() == 0:
        log(f"cell {c}: no training rays; left at its initialisation")
        record["step"] = settings.iterations
        return
    val_idx = torch.nonzero(val_mask).flatten()
    if val_idx.numel() > settings.eval_rays:
        val_idx = val_idx[torch.from_numpy(np.sort(rng.choice(val_idx.numel(), settings.eval_rays, replace=False)))]
    val_rays = val_table.select(val_idx)
    field = model.cells[c]
    field.train()
    cell_model = _single_cell(description.layout, c, field)
    names = [n for n, _ in field.named_parameters()]
    optimizer = torch.optim.Adam(field.parameters(), lr=settings.lr)
    resume_file = out_dir / "resume" / f"cell_{c}_adam.safetensors"
    if record["step"] > 0:
        load_optimizer(resume_file, optimizer, names, record["optimizer"])
    gamma = settings.lr_decay_factor ** (1 / settings.iterations)
    generator = torch.Generator()
    first_step, t0 = record["step"], time.perf_counter()  # the rate counts from here, not from the last checkpoint
    for step in range(first_step, settings.iterations):
        if step % settings.checkpoint_every == 0 or step == first_step:
            generator.manual_seed(settings.seed * 1_000_003 + c * 7919 + step)
        if step % settings.eval_every == 0:
            with timer("eval"):
                field.eval()
                record["val_psnr"].append([step, _eval_psnr(cell_model, val_rays, description, settings)])
                field.train()
        with timer("batch"):
            pick = rays_idx[torch.randint(rays_idx.numel(), (settings.batch_rays,), generator=generator)]
            batch = table.select(pick)
        with timer("forward"):
            loss, mse = _ray_loss(cell_model, batch, description, settings, training=True, generator=generator)
        with timer("backward"):
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with timer("optimizer"):
            optimizer.step()
            for group in optimizer.param_groups:
                group["lr"] = settings.lr * gamma ** (step + 1)
        if step % 50 == 0:
            loss_value, mse_value = loss.detach().item(), mse.detach().item()
            record["loss"].append([step, loss_value, psnr(mse_value)])
            rate = (step + 1 - first_step) / max(time.perf_counter() - t0, 1e-9)
            eta = (settings.iterations - step - 1) / max(rate, 1e-9)
            _progress(f"cell {c + 1}/{description.cell_count} step {step + 1}/{settings.iterations} "
                      f"loss {loss_value:.4f} train PSNR {psnr(mse_value):.2f} dB  {rate:.1f} it/s  ETA {eta / 60:.1f} min")
        done = step + 1
        if done % settings.checkpoint_every == 0 or done == settings.iterations:
            with timer("checkpoint"):
                record["step"] = done
                record["optimizer"] = save_optimizer(resume_file, optimizer, names)
                save_map_checkpoint(out_dir, description, model)
                write_state(out_dir, state)
    field.eval()
    record["val_psnr"].append([settings.iterations, _eval_psnr(cell_model, val_rays, description, settings)])
    print(file=sys.stderr)
    log(f"cell {c}: {record['rays']} rays, held-out PSNR {record['val_psnr'][0][1]} -> {record['val_psnr'][-1][1]}")
