"""Per-cell Mega-NeRF training on the CPU (upstream ``Runner.train`` semantics).

Each cell is trained independently as a single NeRF on the rays assigned to it
(:mod:`.cell_assignment`), with Adam and upstream's exponential learning-rate decay
(``lr * decay^(step / iterations)``), stratified jitter and sigma noise (training mode), the
appearance embedding of each ray's image, and optionally an L1 depth term (metres) when the
dataset has depth. Cells are trained one after the other in this process, or several at once in
worker processes (:mod:`.parallel`). Each cell's state (weights, Adam moments, record) is
checkpointed every ``checkpoint_every`` steps into its own files (:mod:`.resume`), and a killed
run resumes where it stopped with identical random draws; the map checkpoint is written when
every cell is done.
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
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.maps.files import load_cell, save_cell
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.band_schedules import hard_mask
from latitude_edge.nerf.config import CellLayout, FieldConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.renderer import render_rays

from .cell_assignment import assign_rays
from .depth_guided import render_depth_guided
from .init_map import init_cell
from .ray_table import RayTable, build_ray_table
from .resume import (STATE_FORMAT, cell_adam_path, cell_field_path, load_optimizer, read_cell_record, read_state,
                     save_optimizer, write_cell_record, write_state)


@dataclass(frozen=True)
class TrainSettings:
    """Knobs of :func:`train_cells` (per cell unless stated).

    ``depth_weight`` multiplies the mean absolute depth error in metres (0 disables it);
    ``pixels_per_image``: random pixels kept per image (``None``: all); ``assign_samples``:
    samples per ray for the cell assignment (upstream 1000); ``eval_rays``: held-out val rays
    (right halves) per cell for the PSNR curve; ``bf16``: CPU autocast (upstream trains with AMP);
    ``depth_guided``: ``(uniform, surface)`` samples per ray for :mod:`.depth_guided` training
    renders (``None``: the upstream coarse + fine sampler), surface spread
    ``depth_guided_sigma_m`` metres. ``band_truncation``: the share of training batches rendered
    through a random hard low-pass of both encodings (bands ``k <= f L`` kept, ``f`` in
    [``band_truncation_min``, 1]; :func:`band_truncation_weights`), so that the field renders a
    usable image under the truncated masks a TDLF pose optimisation starts with; 0: never (upstream).
    ``band_truncation_power``: ``f = min + (1 - min) u ** power`` for ``u`` uniform in [0, 1], so
    1 draws ``f`` uniformly and 2 draws the narrowest masks, where TDLF starts, more often.
    ``init_from``: a map (checkpoint or tile pack, :mod:`.init_map`) whose cells' weights the
    cells start from instead of a fresh initialisation (``None``).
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
    band_truncation: float = 0.0
    band_truncation_min: float = 0.4
    band_truncation_power: float = 1.0
    init_from: str | None = None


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


def status_line(msg: str) -> None:
    """Rewrite the current stderr line with ``msg`` (progress of long work)."""
    print(f"\r{msg}", end="", file=sys.stderr, flush=True)


def _single_cell(layout: CellLayout, c: int, field: MegaNeRFField) -> MegaNeRF:
    return MegaNeRF(CellLayout(layout.centroids[c:c + 1], (1, 1), layout.boundary_margin, layout.cluster_2d), [field])


def _ray_loss(model: MegaNeRF, rays: RayTable, description: MapDescription, settings: TrainSettings,
              training: bool, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """(total loss, colour MSE) of ``rays`` rendered through ``model``."""
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if settings.bf16 else nullcontext()
    scale = description.normalisation.pose_scale_factor
    bands = band_truncation_weights(model.cells[0].config, settings, generator) if training else (None, None)
    with autocast:
        if training and settings.depth_guided is not None:
            rgb, depth = render_depth_guided(model, rays.origins, rays.dirs, rays.appearance, rays.depth_m / scale,
                                             description.sampling, *settings.depth_guided,
                                             settings.depth_guided_sigma_m / scale, generator, *bands)
        else:
            out = render_rays(model, rays.origins, rays.dirs, rays.appearance, description.sampling, *bands,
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


def band_truncation_weights(config: FieldConfig, settings: TrainSettings, generator: torch.Generator | None
                            ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """``(xyz, dir)`` band weights of one training batch: ``(None, None)`` (full bandwidth)
    except for a ``settings.band_truncation`` share of batches, which get :func:`hard_mask` at
    one fraction ``f`` in [``band_truncation_min``, 1] (``min + (1 - min) u ** band_truncation_power``,
    ``u`` uniform) for both encodings, drawn from ``generator`` so that resumes repeat them."""
    if settings.band_truncation <= 0:
        return None, None
    u = torch.rand(2, generator=generator, dtype=torch.float64)
    if float(u[0]) >= settings.band_truncation:
        return None, None
    f = settings.band_truncation_min + (1.0 - settings.band_truncation_min) * float(u[1]) ** settings.band_truncation_power
    return hard_mask(config.xyz_bands, f), hard_mask(config.dir_bands, f)


def _eval_psnr(model: MegaNeRF, rays: RayTable, description: MapDescription, settings: TrainSettings) -> float | None:
    if len(rays) == 0:
        return None
    with torch.no_grad():
        _, mse = _ray_loss(model, rays, description, settings, training=False, generator=None)
    return psnr(float(mse))


@dataclass
class CellRays:
    """The rays every cell trains and is scored on: ``table`` (training rays of the train
    images and the val images' left halves) and ``val_table`` (the val right halves), with their
    ``(R, cells)`` bool cell assignments (upstream's, :mod:`.cell_assignment`)."""

    table: RayTable
    assignment: torch.Tensor
    val_table: RayTable
    val_assignment: torch.Tensor


def build_cell_rays(dataset: Dataset, description: MapDescription, settings: TrainSettings, timer: SectionTimer,
                    log: Callable[[str], None], show: bool = True) -> CellRays:
    """Ray tables and cell assignments; deterministic in ``settings.seed``, so every worker
    process that builds them gets the same rays. ``show``: a progress line on stderr."""
    rng = np.random.default_rng(settings.seed)
    train_records = list(dataset.split("train")) + list(dataset.split("val"))
    parts = ["all"] * len(dataset.split("train")) + ["left"] * len(dataset.split("val"))
    with timer("ray_table"):
        log(f"building rays from {len(train_records)} images")
        table = build_ray_table(dataset, train_records, parts, settings.pixels_per_image, rng,
                                (lambda i, n: status_line(f"rays: image {i}/{n}")) if show else None)
        val_table = build_ray_table(dataset, dataset.split("val"), ["right"] * len(dataset.split("val")),
                                    settings.pixels_per_image, rng)
        if show:
            print(file=sys.stderr)
    layout = description.layout
    with timer("cell_assignment"):
        log(f"assigning {len(table)} rays to {layout.cell_count} cells ({settings.assign_samples} samples per ray)")
        assignment = assign_rays(table.origins, table.dirs, description.sampling, layout, settings.assign_samples)
        val_assignment = assign_rays(val_table.origins, val_table.dirs, description.sampling, layout, settings.assign_samples)
    return CellRays(table, assignment, val_table, val_assignment)


def initial_field(description: MapDescription, settings: TrainSettings, c: int) -> MegaNeRFField:
    """Cell ``c``'s starting field: the ``settings.init_from`` map's cell, else a fresh one (all
    cells are built in layout order from ``settings.seed``, so a cell starts the same whichever
    process trains it)."""
    if settings.init_from is not None:
        return init_cell(Path(settings.init_from), description, c)
    torch.manual_seed(settings.seed)
    return [MegaNeRFField(f) for f in description.fields][c]


#: Progress of one cell: ``(cell, steps done, loss, train PSNR dB)``.
Progress = Callable[[int, int, float, float], None]


def print_progress(description: MapDescription, settings: TrainSettings) -> Progress:
    """A :data:`Progress` that rewrites one stderr line with the step rate and ETA of the cell."""
    t0: dict[int, tuple[float, int]] = {}

    def show(c: int, done: int, loss: float, train_psnr: float) -> None:
        start_time, start_step = t0.setdefault(c, (time.perf_counter(), done))
        rate = (done - start_step) / max(time.perf_counter() - start_time, 1e-9)
        eta = (settings.iterations - done) / max(rate, 1e-9)
        status_line(f"cell {c + 1}/{description.cell_count} step {done}/{settings.iterations} "
                  f"loss {loss:.4f} train PSNR {train_psnr:.2f} dB  {rate:.1f} it/s  ETA {eta / 60:.1f} min")
    return show


def train_cell(c: int, rays: CellRays, description: MapDescription, settings: TrainSettings, out_dir: Path,
               progress: Progress, log: Callable[[str], None]) -> dict[str, Any]:
    """Train cell ``c`` to ``settings.iterations`` steps, resuming from its files in ``out_dir``.

    Every ``checkpoint_every`` steps (and at the end) the cell's field weights, Adam moments and
    record (:mod:`.resume`) are written; a killed run resumes with identical random draws (the
    sampling generator and torch's global one, which the sigma noise uses, are reseeded at every
    checkpoint boundary from (seed, cell, step)). Returns the record: ``step``, ``rays``,
    ``loss`` ``[step, loss, train PSNR]``, ``val_psnr`` ``[step, dB]`` on up to ``eval_rays``
    held-out rays, ``field_sha256``, ``timing_s`` per section (summed over resumes).
    """
    config = description.fields[c]
    record = read_cell_record(out_dir, c)
    field = initial_field(description, settings, c)
    if record is None:
        record = {"step": 0, "loss": [], "val_psnr": [], "rays": int(rays.assignment[:, c].sum()), "timing_s": {}}
    elif record["step"] > 0:
        field.load_state_dict(load_cell(cell_field_path(out_dir, c), config, record["field_sha256"]).state_dict())
    if record["step"] >= settings.iterations:
        return record
    timer = SectionTimer()
    rays_idx = torch.nonzero(rays.assignment[:, c]).flatten()
    if rays_idx.numel() == 0:
        log(f"cell {c}: no training rays; left at its initialisation")
        record["step"] = settings.iterations
        _save_cell_state(out_dir, c, field, None, [], record, timer)
        return record
    val_idx = torch.nonzero(rays.val_assignment[:, c]).flatten()
    if val_idx.numel() > settings.eval_rays:
        pick = np.random.default_rng([settings.seed, c]).choice(val_idx.numel(), settings.eval_rays, replace=False)
        val_idx = val_idx[torch.from_numpy(np.sort(pick))]
    val_rays = rays.val_table.select(val_idx)
    field.train()
    cell_model = _single_cell(description.layout, c, field)
    names = [n for n, _ in field.named_parameters()]
    optimizer = torch.optim.Adam(field.parameters(), lr=settings.lr)
    if record["step"] > 0:
        load_optimizer(cell_adam_path(out_dir, c), optimizer, names, record["optimizer"])
    gamma = settings.lr_decay_factor ** (1 / settings.iterations)
    generator = torch.Generator()
    first_step = record["step"]
    for step in range(first_step, settings.iterations):
        if step % settings.checkpoint_every == 0 or step == first_step:
            block_seed = settings.seed * 1_000_003 + c * 7919 + step
            generator.manual_seed(block_seed)
            torch.manual_seed(block_seed)  # the field's sigma noise draws from the global generator
        if step % settings.eval_every == 0:
            with timer("eval"):
                field.eval()
                record["val_psnr"].append([step, _eval_psnr(cell_model, val_rays, description, settings)])
                field.train()
        with timer("batch"):
            pick = rays_idx[torch.randint(rays_idx.numel(), (settings.batch_rays,), generator=generator)]
            batch = rays.table.select(pick)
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
            progress(c, step + 1, loss_value, psnr(mse_value))
        done = step + 1
        if done == settings.iterations:
            field.eval()
            record["val_psnr"].append([settings.iterations, _eval_psnr(cell_model, val_rays, description, settings)])
        if done % settings.checkpoint_every == 0 or done == settings.iterations:
            record["step"] = done
            _save_cell_state(out_dir, c, field, optimizer, names, record, timer)
    log(f"cell {c}: {record['rays']} rays, held-out PSNR {record['val_psnr'][0][1]} -> {record['val_psnr'][-1][1]}")
    return record


def _save_cell_state(out_dir: Path, c: int, field: MegaNeRFField, optimizer: torch.optim.Adam | None, names: list[str],
                     record: dict[str, Any], timer: SectionTimer) -> None:
    """Field, Adam and record of cell ``c``; the record last, so it names complete files."""
    with timer("checkpoint"):
        record["field_sha256"] = save_cell(cell_field_path(out_dir, c), field)
        if optimizer is not None:
            record["optimizer"] = save_optimizer(cell_adam_path(out_dir, c), optimizer, names)
    timing = record["timing_s"]
    for name, seconds in timer.seconds.items():
        timing[name] = timing.get(name, 0.0) + seconds
    timer.seconds.clear()
    write_cell_record(out_dir, c, record)


def train_cells(dataset: Dataset, description: MapDescription, out_dir: Path, settings: TrainSettings,
                log: Callable[[str], None] = lambda m: print(m, file=sys.stderr), workers: int = 1) -> dict[str, Any]:
    """Train every cell of ``description`` on ``dataset``; write the map checkpoint into ``out_dir``.

    ``workers`` > 1 trains that many cells at once, each in its own process (:mod:`.parallel`)
    with ``torch.get_num_threads() // workers`` threads (at least 1); the cells' results do not
    depend on which process trained them. Resumes from ``out_dir`` when it holds a training state
    of the same settings (whatever ``workers`` was). Returns the training record: settings,
    per-cell records (:func:`train_cell`), wall time per section summed over the processes, and
    ``workers``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    state = read_state(out_dir)
    if state is None:
        state = {"format": STATE_FORMAT, "settings": _settings_json(settings)}
        write_state(out_dir, state)
    elif state.get("format") != STATE_FORMAT:
        raise ValueError(f"{out_dir}: holds a training state of an older trainer (no per-cell records); use a new --out")
    elif state.get("settings") != _settings_json(settings):
        raise ValueError(f"{out_dir}: holds a run with other settings; use a new --out or the same settings to resume")
    cells = range(description.cell_count)
    records = {c: r for c in cells if (r := read_cell_record(out_dir, c)) is not None and r["step"] >= settings.iterations}
    todo = [c for c in cells if c not in records]
    if records:
        log(f"resuming: cells {sorted(records)} done")
    build_s: dict[str, float] = {}
    if todo and workers > 1:
        from .parallel import train_in_workers  # spawns processes: only when asked for
        trained, build_s = train_in_workers(dataset, description, out_dir, settings, todo, workers, log)
        records.update(trained)
    elif todo:  # the rays are built only when a cell still trains
        timer = SectionTimer()
        rays = build_cell_rays(dataset, description, settings, timer, log)
        show = print_progress(description, settings)

        def cell_log(message: str) -> None:
            print(file=sys.stderr)  # ends the progress line
            log(message)
        records.update({c: train_cell(c, rays, description, settings, out_dir, show, cell_log) for c in todo})
        build_s = dict(timer.seconds)
    timing: dict[str, float] = defaultdict(float)
    for seconds in [build_s] + [r["timing_s"] for r in records.values()]:
        for name, s in seconds.items():
            timing[name] += s
    fields = [load_cell(cell_field_path(out_dir, c), description.fields[c], records[c]["field_sha256"]) for c in cells]
    save_map_checkpoint(out_dir, description, MegaNeRF(description.layout, fields))
    state.update(cells={str(c): records[c] for c in cells}, timing_s=dict(timing), workers=workers)
    write_state(out_dir, state)
    return state


def _settings_json(settings: TrainSettings) -> dict[str, Any]:
    return json.loads(json.dumps(asdict(settings)))
