"""``latitude-edge eval``: the paper's Tables I-IV on a tile-pack map and a test flight.

Writes ``eval.json`` (every trial), ``eval.md`` (tables, the paper's numbers beside them),
``trajectory.png`` and ``curves_table_<T>.png`` into ``--out``, plus the resumable trial log
``trials.jsonl`` (rerunning the same command continues where it stopped).

Default sizes, chosen so that a full run with the edge map and preset takes about an hour on
the 2-core development machine (10-25 s per refinement measured there under load): Table I on
:data:`DEFAULT_IMAGES` images spread along the flight (all of a shorter one), Tables II-IV on
:data:`DEFAULT_TRIALS` images per initial error / alpha0, i.e. 2 x 24 + 30 x 6 = 228
refinements. ``--quick``: :data:`QUICK_TRIALS` image per cell, :data:`QUICK_IMAGES` Table I
images and at most :data:`QUICK_STEPS` refinement steps (a few minutes). ``--prior-only``: Table
I's regressor row alone (the prior's accuracy, no refinement) on every image of the split
unless ``--max-images``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from ..cli_common import UserError
from ..dataset import load_dataset
from ..dataset.layout import KNOWN_SPLITS
from ..evaluation.journal import TrialJournal
from ..evaluation.perturbation import DIRECTIONS
from ..evaluation.plan import ABLATION_LEVELS, ALPHA0S, TABLE_ONE_METHODS, TABLES, evenly_spaced, plan_trials
from ..evaluation.report import MARKDOWN_FILE, write_report
from ..evaluation.runner import TrialRunner
from ..maps.tile_pack import load_map
from ..prior import PosePrior, PriorContractError
from ..refine import PRESETS, RefineConfig, preset

HELP = ("Evaluate localisation on a map and a test flight: the paper's Table I (regressor / iNeRF / ours), "
        "Tables II-III (ablation over initial error) and Table IV (TDLF alpha0); JSON + markdown + PNG report.")

DEFAULT_TRIALS = 6
DEFAULT_IMAGES = 24
QUICK_TRIALS = 1
QUICK_IMAGES = 3
QUICK_STEPS = 40


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: --map --data --out [--split] [--regressor] [--prior-only] [--quick] [--preset] [--tables]
    [--trials] [--max-images] [--steps] [--seed] [--direction] [--threads]."""
    parser.add_argument("--map", required=True, type=Path, help="tile pack directory (manifest.json + cells/)")
    parser.add_argument("--data", required=True, type=Path,
                        help="dataset directory: a test flight (latitude-export synth --kind test-flight) or any dataset")
    parser.add_argument("--split", choices=KNOWN_SPLITS, default="test", help="split of --data to evaluate on (default test)")
    parser.add_argument("--out", required=True, type=Path, metavar="REPORT_DIR", help="report directory (created; reused to resume)")
    parser.add_argument("--regressor", type=Path, metavar="ONNX", help="pose regressor for Table I (skipped without it)")
    parser.add_argument("--prior-only", action="store_true",
                        help="Table I's regressor row alone (the prior's accuracy, no refinement) on every image of the "
                             "split unless --max-images; implies --tables I and needs --regressor")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke run: {QUICK_TRIALS} image per cell, {QUICK_IMAGES} Table I images, "
                             f"at most {QUICK_STEPS} steps")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="edge",
                        help="refinement budget: edge (default; 300 steps x 256 rays), thorough (edge stretched over "
                             "900 steps x 512 rays, the mean pose of the last 90; about 6x edge's time), polished (thorough, "
                             "then up to 16 Levenberg-Marquardt iterations on 8192 fixed pixels; about 2x thorough's "
                             "time), robust (polished on Cauchy's cost), searched (robust after a search over the start's pitch "
                             "and yaw) or paper (500 steps x 2048 rays x 256+512 samples)")
    parser.add_argument("--tables", default=",".join(TABLES), metavar="I,II,III,IV", help="tables to run (default all)")
    parser.add_argument("--trials", type=int, metavar="N",
                        help=f"images per initial error / alpha0 in Tables II-IV (default {DEFAULT_TRIALS}; quick {QUICK_TRIALS})")
    parser.add_argument("--max-images", type=int, metavar="N",
                        help=f"Table I uses at most N images spread along the flight (default {DEFAULT_IMAGES}; quick {QUICK_IMAGES})")
    parser.add_argument("--steps", type=int, metavar="N",
                        help=f"refinement steps per pose instead of the preset's (quick: at most {QUICK_STEPS})")
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial poses and pixel sampling (default 0)")
    parser.add_argument("--direction", choices=DIRECTIONS, default="horizontal",
                        help="direction of the initial translation error: horizontal (map y-z plane, default) or 3d")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1; the machine is shared)")


def _tables(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in names if t not in TABLES]
    if not names or bad or len(set(names)) != len(names):
        raise UserError(f"--tables: expected distinct names from {','.join(TABLES)}, got {text!r}")
    return [t for t in TABLES if t in names]


def _base_config(name: str, quick: bool, steps: int | None) -> RefineConfig:
    """The preset, its step budget replaced by ``steps`` (or capped at :data:`QUICK_STEPS` when quick)."""
    base = preset(name)
    if steps is None:
        steps = min(base.steps, QUICK_STEPS) if quick else base.steps
    return base.with_steps(steps)


def run(args: argparse.Namespace) -> int:
    """Load the map, data and regressor, run (or resume) the trials and write the report."""
    tables = ["I"] if args.prior_only else _tables(args.tables)
    if args.prior_only and args.regressor is None:
        raise UserError("--prior-only measures the regressor: it needs --regressor ONNX")
    trials = args.trials if args.trials is not None else (QUICK_TRIALS if args.quick else DEFAULT_TRIALS)
    max_images = args.max_images if args.max_images is not None else (
        None if args.prior_only else QUICK_IMAGES if args.quick else DEFAULT_IMAGES)
    table_one_methods = ("regressor",) if args.prior_only else TABLE_ONE_METHODS
    for option, value in (("--trials", trials), ("--max-images", max_images), ("--steps", args.steps),
                          ("--threads", args.threads)):
        if value is not None and value < 1:
            raise UserError(f"{option}: expected a positive integer, got {value}")
    torch.set_num_threads(args.threads)
    try:
        description, renderer = load_map(args.map)
    except ValueError as e:
        raise UserError(str(e)) from None
    try:
        dataset = load_dataset(args.data, (args.split,))
    except ValueError as e:
        raise UserError(str(e)) from None
    names = [r.name for r in dataset.split(args.split)]
    if not names:
        raise UserError(f"{args.data}: split {args.split!r} has no images")
    notes = ["prior only: Table I's regressor row, no refinement"] if args.prior_only else []
    prior = None
    if "I" in tables and args.regressor is None:
        tables.remove("I")
        notes.append("Table I skipped: it needs --regressor ONNX (the prior it starts from)")
    elif "I" in tables:
        try:
            prior = PosePrior(args.regressor, threads=1)
        except (PriorContractError, FileNotFoundError) as e:
            raise UserError(str(e)) from None
    if not tables:
        raise UserError("nothing to run: " + "; ".join(notes))
    base = _base_config(args.preset, args.quick, args.steps)
    table_one_images = evenly_spaced(names, max_images)
    ablation_images = evenly_spaced(names, trials)
    specs = plan_trials(tables, table_one_images, ablation_images, args.seed, args.direction, table_one_methods)
    plan = {"map": str(args.map.resolve()), "data": str(args.data.resolve()), "split": args.split,
            "regressor": None if prior is None else str(args.regressor.resolve()), "preset": args.preset,
            "refine_config": base.to_dict(), "quick": args.quick, "seed": args.seed, "direction": args.direction,
            "tables": tables, "table_one_images": table_one_images, "ablation_images": ablation_images}
    try:
        journal = TrialJournal(args.out, plan)
    except ValueError as e:
        raise UserError(str(e)) from None
    sizes = _sizes(tables, len(table_one_images), len(table_one_methods), len(ablation_images))
    print(f"eval: {len(specs)} trials ({sizes}) on {args.split} of {args.data}, preset {args.preset}"
          f"{' (quick)' if args.quick else ''} -> {args.out}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    records = TrialRunner(dataset, renderer, base, prior).run(specs, journal.done, journal.append)
    info = {**plan, "images_in_split": len(names), "sizes": sizes, "notes": notes, "trials_run": len(records),
            "wall_seconds": time.perf_counter() - t0, "trial_seconds_total": sum(r.seconds for r in records),
            "torch_threads": args.threads}
    write_report(args.out, info, records, description.geo)
    print(f"eval: report {args.out / MARKDOWN_FILE}")
    return 0


def _sizes(tables: list[str], table_one: int, table_one_rows: int, ablation: int) -> str:
    """A one-line description of the trial counts per table."""
    parts = {"I": f"I: {table_one} images x {table_one_rows} row{'s' if table_one_rows > 1 else ''}",
             "II": f"II: {ablation} images x {len(ABLATION_LEVELS)} errors x 3 rows",
             "III": f"III: {ablation} images x {len(ABLATION_LEVELS)} errors x 3 rows",
             "IV": f"IV: {ablation} images x {len(ALPHA0S)} alpha0"}
    return "; ".join(parts[t] for t in tables)
