"""``latitude-edge bench MODE``: how fast, how accurate, how close to the hardware.

Modes live in :data:`MODES` (name -> :class:`BenchMode`: its options from :data:`OPTIONS` and a
runner returning a JSON-ready result). With ``--report DIR`` a result is written as
``bench_<mode>.json``, ``bench_<mode>.md`` and, for some modes, ``bench_<mode>.png``
(:mod:`latitude_edge.benchmark.report`); the markdown is also printed. Timings on a shared
machine are noisy; the reports say how many runs a figure summarises.

- ``prior``: :class:`latitude_edge.prior.PosePrior` on a seeded random uint8 frame:
  ``predict`` (uint8 -> float, INTER_AREA resize, onnxruntime, pose assembly) and
  ``inference`` (the onnxruntime call alone on a prepared batch).
- ``refine-vs-track``: on the same consecutive frames of a test flight, TDLF refinement from a
  perturbed start vs tracking from the previous frame's pose, seconds and errors per pose,
  keyframe renders apart, the speed ratio and the paper preset's cost by FLOPs
  (:mod:`latitude_edge.benchmark.refinement_vs_tracking`).
- ``flops``: FLOPs per TDLF pose and per tracked frame against this machine's measured matmul
  rate, and the fraction of it achieved (:mod:`latitude_edge.benchmark.limits`).
- ``flight``: sustained VPE rate and capture-to-send latency percentiles of a
  ``latitude-edge demo`` report (:mod:`latitude_edge.benchmark.flight`).
- ``all``: every mode whose inputs were given, into one report (``bench_all.*`` plus each mode's files).

Heavy modules (torch) are imported by the modes that need them, so ``bench prior`` stays light.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..benchmark.timing import latency_stats, time_calls
from ..cli_common import UserError, size_argument

HELP = ("Measure onboard speed and accuracy: `bench prior|refine-vs-track|flops|flight|all` "
        "(latencies, refinement vs tracking, FLOPs against the measured matmul rate, demo VPE rate and latency).")

#: Every option of any mode: flag -> argparse keyword arguments (``required`` is set per mode).
OPTIONS: dict[str, dict[str, Any]] = {
    "--model": {"type": Path, "help": "regressor ONNX file (latitude-export onnx)"},
    "--frame-size": {"type": size_argument, "default": (640, 480), "metavar": "WxH", "help": "camera frame size fed to predict"},
    "--runs": {"type": int, "default": 100, "help": "timed prior calls"},
    "--warmup": {"type": int, "default": 5, "help": "untimed prior calls first"},
    "--map": {"type": Path, "help": "tile pack directory (manifest.json + cells/)"},
    "--data": {"type": Path, "metavar": "TESTFLIGHT", "help": "dataset directory of a test flight (consecutive frames)"},
    "--split": {"default": "test", "help": "split of --data (default test)"},
    "--frames": {"type": int, "default": 5, "help": "first N frames of the flight (default 5; >= 2)"},
    "--preset": {"default": "edge", "help": "refinement preset (default edge)"},
    "--steps": {"type": int, "help": "refinement steps per pose instead of the preset's"},
    "--start-translation-m": {"type": float, "default": 8.0, "help": "refinement start error, metres (default 8)"},
    "--start-rotation-deg": {"type": float, "default": 8.0, "help": "refinement start error, degrees (default 8)"},
    "--track-start": {"choices": ("truth", "refined"), "default": "truth",
                      "help": "tracker starts at the first frame's true pose (default) or its refined pose"},
    "--config": {"type": Path, "metavar": "DAEMON_TOML",
                 "help": "daemon config whose tracker options, mount and geo-reference the tracking runs with, fed a simulated "
                         "autopilot (ATTITUDE + LOCAL_POSITION_NED from the true poses, the demo emulator's errors) as the "
                         "daemon is; without it: the tracker's defaults, no autopilot"},
    "--track-levels": {"type": int, "help": "tracker pyramid levels (default: the tracker's, 4)"},
    "--track-patches": {"type": int, "help": "tracker keyframe patches (default: the tracker's, 32)"},
    "--frame-interval-ms": {"type": float, "default": 100.0, "help": "time between frames for the motion model (default 100)"},
    "--matmul-seconds": {"type": float, "default": 0.2, "help": "seconds per matmul measurement (default 0.2)"},
    "--refine-vs-track": {"type": Path, "metavar": "JSON", "help": "a bench_refine-vs-track.json to compare with the limit"},
    "--report-json": {"type": Path, "metavar": "DEMO_REPORT", "help": "report.json written by `latitude-edge demo`"},
    "--threads": {"type": int, "default": 1, "help": "threads of the measured work: onnxruntime (prior) or torch (default 1)"},
    "--seed": {"type": int, "default": 0, "help": "seed of the random frame / start poses and pixel sampling (default 0)"},
}


@dataclass(frozen=True)
class BenchMode:
    """One benchmark: its help line, options (keys of :data:`OPTIONS`), the required ones, and
    its runner (args -> JSON-ready result)."""

    help: str
    options: tuple[str, ...]
    required: tuple[str, ...]
    run: Callable[[argparse.Namespace], dict[str, Any]]


def _positive(args: argparse.Namespace, *names: str) -> None:
    for name in names:
        v = getattr(args, name)
        if v is not None and not v >= 1:
            raise UserError(f"--{name.replace('_', '-')}: expected a positive integer, got {v}")


def _prior(args: argparse.Namespace) -> dict[str, Any]:
    from ..prior import PosePrior, PriorContractError, prepare_image

    _positive(args, "runs", "threads")
    if args.warmup < 0:
        raise UserError(f"--warmup: expected an integer >= 0, got {args.warmup}")
    try:
        prior = PosePrior(args.model, threads=args.threads)
    except (PriorContractError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    c = prior.contract
    width, height = args.frame_size
    frame = np.random.default_rng(args.seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    batch = np.ascontiguousarray(prepare_image(frame, c.input_height, c.input_width).transpose(2, 0, 1)[None])
    return {
        "mode": "prior", "model": str(args.model), "source": c.source, "input_size": f"{c.input_width}x{c.input_height}",
        "frame_size": f"{width}x{height}", "threads": args.threads, "warmup": args.warmup,
        "timings": {
            "predict": latency_stats(time_calls(lambda: prior.predict(frame), args.runs, warmup=args.warmup)),
            "inference": latency_stats(time_calls(lambda: prior.run_batch(batch), args.runs, warmup=args.warmup)),
        },
    }


def _tracking(args: argparse.Namespace) -> dict[str, Any]:
    """The ``tracker`` and ``autopilot`` settings of refine-vs-track: a daemon config's (``--config``,
    renewals inline: the run times them apart), else the tracker's defaults without autopilot."""
    if args.config is None:
        return {"tracker": _tracker_config(args)}
    import dataclasses

    from ..benchmark.autopilot_feed import TrackAutopilot
    from ..config import ConfigError, load_config
    from ..pipeline.factory import config_dir
    from ..pipeline.options import parse_options

    if args.track_levels is not None or args.track_patches is not None:
        raise UserError("--track-levels / --track-patches: not with --config (its [localiser.options.tracker] decides)")
    try:
        cfg = load_config(args.config)
        options = parse_options(cfg.localiser.options, config_dir(cfg))
    except (ConfigError, ValueError) as e:
        raise UserError(f"--config {args.config}: {e}") from None
    autopilot = TrackAutopilot(cfg.geo_reference.to_geo_reference().r_ned_drb, np.asarray(cfg.mount.r_body_camera, dtype=np.float64))
    return {"tracker": dataclasses.replace(options.tracker, renew_inline=True), "autopilot": autopilot}


def _tracker_config(args: argparse.Namespace):
    from ..tracking import AlignConfig, KeyframeConfig, TrackerConfig

    base = TrackerConfig()
    levels = base.keyframe.levels if args.track_levels is None else args.track_levels
    patches = base.keyframe.patches if args.track_patches is None else args.track_patches
    its = base.align.iterations
    iterations = tuple(its[min(level, len(its) - 1)] for level in range(levels))
    return TrackerConfig(keyframe=KeyframeConfig(levels=levels, patches=patches), align=AlignConfig(iterations=iterations))


def _refine_config(args: argparse.Namespace):
    from ..refine import PRESETS, preset

    if args.preset not in PRESETS:
        raise UserError(f"--preset: expected one of {sorted(PRESETS)}, got {args.preset!r}")
    base = preset(args.preset)
    return base if args.steps is None else base.with_steps(args.steps)


def _refine_vs_track(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from ..benchmark.refinement_vs_tracking import RefineVsTrackSettings, run_refine_vs_track
    from ..dataset import load_dataset
    from ..maps.tile_pack import load_map

    _positive(args, "frames", "steps", "threads", "track_levels", "track_patches")
    torch.set_num_threads(args.threads)
    try:
        _, renderer = load_map(args.map)
        dataset = load_dataset(args.data, (args.split,))
        settings = RefineVsTrackSettings(frames=args.frames, refine=_refine_config(args),
                                         start_translation_m=args.start_translation_m, start_rotation_deg=args.start_rotation_deg,
                                         seed=args.seed, track_start=args.track_start,
                                         frame_interval_us=round(args.frame_interval_ms * 1000), **_tracking(args))
        result = run_refine_vs_track(dataset, renderer, args.split, settings)
    except ValueError as e:
        raise UserError(str(e)) from None
    return {"mode": "refine-vs-track", "map": str(args.map), "data": str(args.data), "split": args.split,
            "preset": args.preset, "torch_threads": args.threads, **result}


def _flops(args: argparse.Namespace, refine_vs_track: dict[str, Any] | None = None) -> dict[str, Any]:
    import torch

    from ..benchmark.field_rate import measure_field_rate
    from ..benchmark.limits import against_limit, measured_work, nominal_work
    from ..benchmark.matmul import SIZES, measure_rates
    from ..maps.manifest import read_manifest
    from ..nerf.config import FieldConfig, SamplingConfig

    _positive(args, "threads")
    if not args.matmul_seconds > 0:
        raise UserError(f"--matmul-seconds: expected a positive number, got {args.matmul_seconds}")
    if refine_vs_track is None and args.refine_vs_track is not None:
        refine_vs_track = _read_json(args.refine_vs_track, "refine-vs-track")
    if args.map is not None:
        try:
            description = read_manifest(args.map).description
        except ValueError as e:
            raise UserError(str(e)) from None
        field, sampling, field_source = description.fields[0], description.sampling, f"map {args.map}"
    else:
        field, sampling, field_source = FieldConfig.edge(1), SamplingConfig(32, 32), "edge profile (FieldConfig.edge), 32+32 samples"
    print("bench flops: measuring matmul and field rates", file=sys.stderr, flush=True)
    threads = sorted({1, 2, args.threads})
    rates = measure_rates(tuple(SIZES.values()), threads, min_seconds=args.matmul_seconds)
    torch.set_num_threads(args.threads)
    field_rates = measure_field_rate(field, threads=args.threads, seed=args.seed)
    rows = nominal_work(field, sampling) + measured_work(field_rates, refine_vs_track)
    return {"mode": "flops", "field": field_source, "torch_threads": args.threads,
            "matmul": [r.to_dict() for r in rates], "field_rates": [r.to_dict() for r in field_rates],
            "limits": against_limit(rows, rates, args.threads),
            "notes": ["the limit is the best measured fp32 matmul rate at the same thread count, not the vendor peak",
                      "nominal tracked-frame FLOPs assume every LM iteration cap is used (an upper bound)"]}


def _read_json(path: Path, mode: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read as JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("mode") != mode:
        raise UserError(f"{path}: key 'mode': expected {mode!r} (a bench_{mode}.json), got {doc.get('mode') if isinstance(doc, dict) else doc!r}")
    return doc


def _flight(args: argparse.Namespace) -> dict[str, Any]:
    from ..benchmark.flight import flight_stats, read_demo_report

    try:
        return {"mode": "flight", "report_json": str(args.report_json),
                **flight_stats(read_demo_report(args.report_json), str(args.report_json))}
    except ValueError as e:
        raise UserError(str(e)) from None


def _all(args: argparse.Namespace) -> dict[str, Any]:
    results: dict[str, dict[str, Any]] = {}
    notes = []
    if args.model is not None:
        results["prior"] = _prior(args)
    else:
        notes.append("prior skipped: it needs --model ONNX")
    rvt = None
    if args.map is not None and args.data is not None:
        rvt = results["refine-vs-track"] = _refine_vs_track(args)
    else:
        notes.append("refine-vs-track skipped: it needs --map and --data")
    results["flops"] = _flops(args, rvt)
    if args.report_json is not None:
        results["flight"] = _flight(args)
    else:
        notes.append("flight skipped: it needs --report-json DEMO_REPORT")
    return {"mode": "all", "modes_run": ", ".join(results), "results": results, "notes": notes}


_PRIOR_OPTIONS = ("--model", "--threads", "--frame-size", "--runs", "--warmup", "--seed")
_RVT_OPTIONS = ("--map", "--data", "--split", "--frames", "--preset", "--steps", "--start-translation-m",
                "--start-rotation-deg", "--track-start", "--config", "--track-levels", "--track-patches", "--frame-interval-ms",
                "--threads", "--seed")
_FLOPS_OPTIONS = ("--map", "--refine-vs-track", "--matmul-seconds", "--threads", "--seed")

MODES: dict[str, BenchMode] = {
    "prior": BenchMode("ONNX pose prior (resize + onnxruntime)", _PRIOR_OPTIONS, ("--model",), _prior),
    "refine-vs-track": BenchMode("TDLF refinement vs tracking on the same test-flight frames", _RVT_OPTIONS,
                                 ("--map", "--data"), _refine_vs_track),
    "flops": BenchMode("FLOPs per TDLF pose and tracked frame against the measured matmul rate", _FLOPS_OPTIONS, (), _flops),
    "flight": BenchMode("VPE rate and capture-to-send latency of a demo report", ("--report-json",), ("--report-json",), _flight),
    "all": BenchMode("every mode whose inputs are given, into one report",
                     tuple(dict.fromkeys(_PRIOR_OPTIONS + _RVT_OPTIONS + _FLOPS_OPTIONS + ("--report-json",))), (), _all),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-parser per mode, each with ``--report DIR``."""
    sub = parser.add_subparsers(dest="mode", metavar="MODE", required=True)
    for name, mode in MODES.items():
        p = sub.add_parser(name, help=mode.help, description=mode.help)
        for flag in mode.options:
            p.add_argument(flag, required=flag in mode.required, **OPTIONS[flag])
        p.add_argument("--report", type=Path, metavar="DIR", help=f"write bench_{name}.json and .md (and .png) here")


def run(args: argparse.Namespace) -> int:
    """Run the mode, print its markdown, write the report if asked."""
    from ..benchmark.report import markdown, write_report

    result = MODES[args.mode].run(args)
    print(markdown(result), end="")
    if args.report is not None:
        write_report(result, args.report)
    return 0
