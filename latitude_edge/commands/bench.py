"""``latitude-edge bench MODE``: latency benchmarks of onboard stages.

Modes live in :data:`MODES` (name -> :class:`BenchMode`); each adds its options and returns a
JSON-ready result whose ``"timings"`` map names to :func:`latency_stats` dictionaries. With
``--report DIR`` the result is written as ``bench_<mode>.json`` and ``bench_<mode>.md``.
Timings on a shared machine are noisy; the report says how many runs they summarise.

- ``prior``: :class:`latitude_edge.prior.PosePrior` on a seeded random uint8 frame:
  ``predict`` (uint8 -> float, INTER_AREA resize, onnxruntime, pose assembly) and
  ``inference`` (the onnxruntime call alone on a prepared batch).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..cli_common import UserError, size_argument
from ..prior import PosePrior, PriorContractError, prepare_image

HELP = "Measure onboard latencies (mean and p99), e.g. `bench prior --model regressor.onnx`."


@dataclass(frozen=True)
class BenchMode:
    """One benchmark: its help line, option parser and runner (args -> JSON-ready result)."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], dict[str, Any]]


def latency_stats(seconds: list[float]) -> dict[str, float]:
    """Runs, mean, p50, p99, min and max (milliseconds) of per-call durations in seconds."""
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    return {"runs": int(ms.size), "mean_ms": float(ms.mean()), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "min_ms": float(ms.min()), "max_ms": float(ms.max())}


def _time_calls(fn: Callable[[], object], runs: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out



def _prior_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, type=Path, help="regressor ONNX file (latitude-export onnx)")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    parser.add_argument("--frame-size", type=size_argument, default=(640, 480), metavar="WxH", help="camera frame size fed to predict")
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)


def _prior_run(args: argparse.Namespace) -> dict[str, Any]:
    if args.runs < 1 or args.warmup < 0 or args.threads < 1:
        raise UserError("--runs and --threads must be >= 1 and --warmup >= 0")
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
            "predict": latency_stats(_time_calls(lambda: prior.predict(frame), args.runs, args.warmup)),
            "inference": latency_stats(_time_calls(lambda: prior.run_batch(batch), args.runs, args.warmup)),
        },
    }


MODES: dict[str, BenchMode] = {
    "prior": BenchMode("ONNX pose prior (resize + onnxruntime)", _prior_arguments, _prior_run),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-parser per mode, each with ``--report DIR``."""
    sub = parser.add_subparsers(dest="mode", metavar="MODE", required=True)
    for name, mode in MODES.items():
        p = sub.add_parser(name, help=mode.help, description=mode.help)
        mode.add_arguments(p)
        p.add_argument("--report", type=Path, metavar="DIR", help="write bench_<mode>.json and .md here")


def run(args: argparse.Namespace) -> int:
    """Run the mode, print a table, write the report if asked."""
    result = MODES[args.mode].run(args)
    table = _markdown(result)
    print(table, end="")
    if args.report is not None:
        args.report.mkdir(parents=True, exist_ok=True)
        (args.report / f"bench_{args.mode}.json").write_text(json.dumps(result, indent=2) + "\n")
        (args.report / f"bench_{args.mode}.md").write_text(table)
    return 0


def _markdown(result: dict[str, Any]) -> str:
    lines = [f"# bench {result['mode']}", ""]
    lines += [f"- {k}: {v}" for k, v in result.items() if k not in ("mode", "timings")]
    lines += ["", "| stage | runs | mean (ms) | p50 (ms) | p99 (ms) | min (ms) | max (ms) |", "|---|---|---|---|---|---|---|"]
    for name, s in result["timings"].items():
        lines.append(f"| {name} | {s['runs']} | {s['mean_ms']:.2f} | {s['p50_ms']:.2f} | {s['p99_ms']:.2f} | {s['min_ms']:.2f} | {s['max_ms']:.2f} |")
    lines += ["", "Timings on a shared CPU vary run to run; compare only runs on the same machine.", ""]
    return "\n".join(lines)
