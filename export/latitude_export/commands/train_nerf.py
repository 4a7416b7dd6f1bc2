"""``latitude-export train-nerf``: train the Mega-NeRF cells of a dataset on the CPU."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from latitude_edge.cli_common import UserError
from latitude_edge.dataset import Dataset, DatasetError, load_dataset
from latitude_edge.dataset.layout import SIDE_FILE
from latitude_edge.dataset.side_file import SideInfo, capture_groups
from latitude_edge.maps.checkpoint import load_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.nerf.config import FieldConfig, SamplingConfig
from latitude_edge.nerf.precision import AUTO, PRECISIONS, require_native
from latitude_edge.nerf.renderer import MapRenderer

from ..nerf_training.evaluation import evaluate_views
from ..nerf_training.grid import cell_boxes, grid_layout
from ..nerf_training.init_map import check_map_fits, load_init_map
from ..nerf_training.report import write_report
from ..nerf_training.trainer import TrainSettings, train_cells

HELP = "Train Mega-NeRF cells on a dataset in the upstream layout (resumable; writes a report)."

#: Samples per ray (coarse, fine) of each profile; the paper's are upstream's defaults.
PROFILE_SAMPLES = {"paper": (256, 512), "edge": (64, 64), "edge-grid": (64, 64)}
#: Choices of --appearance.
APPEARANCE_ROWS = ("image", "capture-group")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="dataset root (upstream Mega-NeRF layout)")
    p.add_argument("--grid", type=int, nargs=2, metavar=("GX", "GY"), help="cell grid (upstream --grid_dim; required unless --init-from)")
    p.add_argument("--init-from", type=Path, metavar="MAP",
                   help="start from this map's weights (a map checkpoint or a tile pack built on the same dataset) and keep "
                        "its layout, fields and sampling (e.g. a fine-tune with --band-truncation); excludes --grid, "
                        "--profile, --samples, --altitude-range, --boundary-margin, --appearance and --capture-groups")
    p.add_argument("--profile", choices=sorted(PROFILE_SAMPLES), default=None, help="architecture and sampling profile (default: edge; edge-grid adds a hash grid per cell, not upstream)")
    p.add_argument("--appearance", choices=APPEARANCE_ROWS, default=None,
                   help="appearance-embedding rows: one per image (default, upstream) or one per capture group, the "
                        "images taken under one lighting (a survey line; from --capture-groups, else the dataset's "
                        f"{SIDE_FILE}), so that each row is fitted to many views")
    p.add_argument("--capture-groups", type=Path, default=None, metavar="FILE.json",
                   help="with --appearance capture-group: a JSON object {image stem: group name} naming the group of "
                        "every train and val image (for datasets without our side file)")
    p.add_argument("--out", type=Path, required=True, help="output map checkpoint directory (resumes if it holds a run)")
    p.add_argument("--iterations", type=int, default=TrainSettings.iterations, help="training steps per cell")
    p.add_argument("--batch-rays", type=int, default=TrainSettings.batch_rays, help="rays per step")
    p.add_argument("--lr", type=float, default=TrainSettings.lr, help="Adam learning rate (decays by 10x over the run)")
    p.add_argument("--depth-weight", type=float, default=None,
                   help="weight of the L1 depth term in metres (default: 0.01 when the dataset has depth, else 0)")
    p.add_argument("--pixels-per-image", type=int, default=None, help="random pixels kept per image (default: all)")
    p.add_argument("--samples", type=int, nargs=2, metavar=("COARSE", "FINE"), default=None,
                   help="samples per ray (default: the profile's)")
    p.add_argument("--altitude-range", type=float, nargs=2, metavar=("TOP", "GROUND"), default=None,
                   help="metric DRB down-coordinates of the geometry slab (default: from the dataset side file)")
    p.add_argument("--assign-samples", type=int, default=TrainSettings.assign_samples,
                   help="samples per ray for the cell assignment (upstream 1000)")
    p.add_argument("--boundary-margin", type=float, default=None, help="cell overlap (default: upstream's 1.15)")
    p.add_argument("--eval-every", type=int, default=TrainSettings.eval_every, help="steps between held-out PSNR checks")
    p.add_argument("--checkpoint-every", type=int, default=TrainSettings.checkpoint_every, help="steps between checkpoints")
    p.add_argument("--precision", choices=(*PRECISIONS, AUTO), default="float32",
                   help="the field's matrix products: bfloat16 is CPU autocast (upstream trains with AMP), 2-3x faster "
                        "with native bfloat16 instructions and refused without them (emulated there: 5-12x slower); "
                        "auto: bfloat16 where native, else float32")
    p.add_argument("--depth-guided", type=int, nargs=2, metavar=("UNIFORM", "SURFACE"), default=None,
                   help="train with UNIFORM free-space + SURFACE samples around the known depth per ray "
                        "instead of coarse + fine (needs depth; rendering keeps the upstream sampler)")
    p.add_argument("--depth-guided-sigma", type=float, default=TrainSettings.depth_guided_sigma_m,
                   help="spread of the surface samples, metres")
    p.add_argument("--band-truncation", type=float, default=TrainSettings.band_truncation, metavar="SHARE",
                   help="share of training batches rendered through a random hard low-pass of the encodings "
                        "(bands k <= f L, f in [--band-truncation-min, 1]), so that TDLF's truncated "
                        "masks render a usable image; 0: never (upstream)")
    p.add_argument("--band-truncation-min", type=float, default=TrainSettings.band_truncation_min, metavar="F",
                   help="lowest kept fraction of the bands for --band-truncation (TDLF's alpha0: 0.4)")
    p.add_argument("--band-truncation-power", type=float, default=TrainSettings.band_truncation_power, metavar="P",
                   help="f = min + (1 - min) u^P for u uniform in [0, 1]: 1 draws f uniformly, 2 draws the "
                        "narrow masks that TDLF starts with more often")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: torch's; 1 is faster when other work shares the cores)")
    p.add_argument("--workers", type=int, default=1,
                   help="cells trained at once, each in its own process with THREADS / WORKERS torch threads "
                        "(2 on two cores: about 1.5x the steps per second of one process with two threads)")
    p.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.workers < 1:
        raise UserError(f"--workers: expected a positive count of worker processes, got {args.workers}")
    if not 0 <= args.band_truncation <= 1 or not 0 <= args.band_truncation_min <= 1:
        raise UserError(f"--band-truncation / --band-truncation-min: expected shares in [0, 1], "
                        f"got {args.band_truncation} and {args.band_truncation_min}")
    if args.band_truncation_power <= 0:
        raise UserError(f"--band-truncation-power: expected a positive exponent, got {args.band_truncation_power}")
    try:
        precision = require_native(args.precision, "--precision")
    except ValueError as e:
        raise UserError(str(e)) from None
    print(f"field precision: {precision}", file=sys.stderr)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.init_from is not None:
        description = _init_description(args)
        dataset = _load(args.data, description.appearance_groups)
        try:
            check_map_fits(description, dataset, args.init_from)
        except ValueError as e:
            raise UserError(str(e)) from None
    else:
        dataset = _load(args.data, _appearance_groups(args))
        description = _describe(args, dataset)
    has_depth = any(r.depth_path is not None for r in dataset.records)
    depth_weight = args.depth_weight if args.depth_weight is not None else (0.01 if has_depth else 0.0)
    settings = TrainSettings(iterations=args.iterations, batch_rays=args.batch_rays, lr=args.lr, depth_weight=depth_weight,
                             eval_every=args.eval_every, checkpoint_every=args.checkpoint_every,
                             pixels_per_image=args.pixels_per_image, assign_samples=args.assign_samples, seed=args.seed, bf16=precision == "bfloat16",
                             depth_guided=tuple(args.depth_guided) if args.depth_guided else None,
                             depth_guided_sigma_m=args.depth_guided_sigma, band_truncation=args.band_truncation,
                             band_truncation_min=args.band_truncation_min,
                             band_truncation_power=args.band_truncation_power,
                             init_from=None if args.init_from is None else str(args.init_from))
    try:
        training = train_cells(dataset, description, args.out, settings, workers=args.workers)
    except ValueError as e:
        raise UserError(str(e)) from None
    description, model = load_map_checkpoint(args.out)
    renderer = MapRenderer(model.eval(), description.normalisation, description.sampling)
    views = evaluate_views(renderer, dataset, list(dataset.split("val")))
    meta = {"data": str(args.data), "profile": args.profile or ("edge" if args.init_from is None else "of the initial map"), "grid": list(description.layout.grid_dim),
            "init_from": None if args.init_from is None else str(args.init_from), "wall_time_s": time.perf_counter() - t0}
    report = write_report(args.out, training, views, meta)
    val = report["val"]
    print(f"wrote {args.out} (map checkpoint, report.md, report.json, val_views.png, curves.png)")
    if val:
        print(f"val PSNR mean {val['psnr_mean_db']:.2f} dB, worst {val['psnr_worst_db']:.2f} dB; "
              f"median depth error {val['depth_median_err_m']} m; {meta['wall_time_s'] / 60:.1f} min")
    return 0


def _load(root: Path, groups: dict[str, str] | None) -> Dataset:
    try:
        return load_dataset(root, appearance_groups=groups)
    except DatasetError as e:
        raise UserError(str(e)) from None


def _appearance_groups(args: argparse.Namespace) -> dict[str, str] | None:
    """Image stem -> capture group for ``--appearance capture-group``, ``None`` for one row per image."""
    if args.appearance != "capture-group":
        if args.capture_groups is not None:
            raise UserError("--capture-groups: only used with --appearance capture-group")
        return None
    if args.capture_groups is None:
        side = args.data / SIDE_FILE
        try:
            groups = SideInfo.read(side).capture_groups if side.is_file() else {}
        except DatasetError as e:
            raise UserError(str(e)) from None
        if not groups:
            raise UserError(f"{side}: no capture_groups to take the appearance rows from; pass --capture-groups FILE.json")
        return groups
    try:
        groups = capture_groups(json.loads(args.capture_groups.read_text()), str(args.capture_groups))
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{args.capture_groups}: expected a readable JSON file ({e})") from None
    except ValueError as e:
        raise UserError(str(e)) from None
    if not groups:
        raise UserError(f"{args.capture_groups}: names no capture group (expected {{image stem: group name}} for every train and val image)")
    return groups


def _init_description(args: argparse.Namespace) -> MapDescription:
    """The description of the ``--init-from`` map, checked against the options."""
    given = [flag for flag, value in (("--grid", args.grid), ("--profile", args.profile), ("--samples", args.samples),
                                      ("--altitude-range", args.altitude_range), ("--boundary-margin", args.boundary_margin),
                                      ("--appearance", args.appearance), ("--capture-groups", args.capture_groups))
             if value is not None]
    if given:
        raise UserError(f"--init-from keeps the map's layout, fields, sampling and appearance rows: drop {', '.join(given)}")
    try:
        description, _ = load_init_map(args.init_from)
    except ValueError as e:  # MapFileError / TilePackError name the file
        raise UserError(str(e)) from None
    return description


def _describe(args: argparse.Namespace, dataset: Dataset) -> MapDescription:
    if args.grid is None:
        raise UserError("--grid GX GY is required (unless --init-from MAP)")
    return describe_map(dataset, tuple(args.grid), args.profile or "edge", args.samples, args.altitude_range,
                        args.boundary_margin)


def describe_map(dataset: Dataset, grid: tuple[int, int], profile: str = "edge", samples: Sequence[int] | None = None,
                 altitude_range: Sequence[float] | None = None, boundary_margin: float | None = None) -> MapDescription:
    """A fresh map's description for ``dataset`` (cells on a ``grid`` GX x GY, profile ``paper``,
    ``edge`` or ``edge-grid``): ``samples`` (coarse, fine) per ray (``None``: the profile's),
    ``altitude_range`` (top, ground) metric DRB down (``None``: the dataset's side file),
    ``boundary_margin`` of the cell routing (``None``: upstream's 1.15). The appearance rows are
    the dataset's (per image, or per capture group when it was loaded with ``appearance_groups``)."""
    norm = dataset.normalisation
    altitude = altitude_range if altitude_range is not None else dataset.ray_altitude_range_m
    if altitude is None:
        raise UserError(f"{dataset.root}: no ray_altitude_range in the dataset side file; pass --altitude-range TOP GROUND (metres, DRB down)")
    coarse, fine = samples if samples is not None else PROFILE_SAMPLES[profile]
    sampling = SamplingConfig(coarse, fine, near=1.0 / norm.pose_scale_factor, far=2.0,
                              altitude_range=(norm.altitude_to_normalised(altitude[0]), norm.altitude_to_normalised(altitude[1])))
    positions = np.stack([r.c2w_normalised[:, 3] for r in dataset.records])
    layout = grid_layout(positions, tuple(grid), 1.15 if boundary_margin is None else boundary_margin)
    if profile == "edge-grid":  # each cell's hash grid covers its own box
        fields = [FieldConfig.edge_grid(dataset.appearance_count, lo, hi)
                  for lo, hi in cell_boxes(positions, tuple(grid), sampling.altitude_range)]
    else:
        make = FieldConfig.paper if profile == "paper" else FieldConfig.edge
        fields = [make(dataset.appearance_count)] * layout.cell_count
    return MapDescription(norm, dataset.geo_reference, sampling, layout, fields, list(dataset.appearance_names),
                          dict(dataset.appearance_groups))
