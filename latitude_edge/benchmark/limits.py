"""FLOPs per TDLF pose and per tracked frame against this machine's measured matmul rate.

The *limit* is the best measured fp32 matmul rate (:mod:`.matmul`, any library) at the thread
count the work ran with: a practical ceiling (the vendor peak is higher still). For each piece
of work: its FLOPs, the seconds it would take at that rate (a lower bound), and, where it was
measured, the achieved GFLOP/s and their fraction of the limit. Nominal work (no map needed):

- a TDLF pose under the ``edge`` and ``paper`` presets through cells of ``field`` (the field
  frozen), and the paper preset as published (upstream 8 x 256 field, weights not frozen);
- one keyframe render: the tracker's most rays (patches x 4^(levels - 1)) at the map's
  samples per ray, forward only;
- one tracked frame at the tracker's iteration caps and full keyframe (an upper bound;
  :func:`latitude_edge.tracking.flops.flops_per_frame`).

Measured work: the field MLP alone (:mod:`.field_rate`) and, when given, the refinement,
tracking and keyframe renders of a :mod:`.refinement_vs_tracking` result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..nerf.config import FieldConfig, SamplingConfig
from ..refine import preset
from ..tracking import TrackerConfig
from ..tracking.flops import flops_per_frame
from .field_rate import FieldRate
from .flops import PASSES_AUTOGRAD, field_flops_per_sample, refinement_cost
from .matmul import MatmulRate, peak


def nominal_work(field: FieldConfig, sampling: SamplingConfig, tracker: TrackerConfig = TrackerConfig(),
                 image_size: tuple[int, int] = (480, 240)) -> list[dict[str, Any]]:
    """``{"what", "flops"}`` of the nominal work listed in the module docstring."""
    kf = tracker.keyframe
    points = [kf.patches * 4 ** (kf.levels - 1 - level) for level in range(kf.levels)]
    samples = sampling.coarse_samples + sampling.fine_samples
    return [
        {"what": "TDLF pose, edge preset (budget)", "flops": refinement_cost(field, preset("edge"), sampling).flops_per_pose},
        {"what": "TDLF pose, paper preset", "flops": refinement_cost(field, preset("paper"), sampling).flops_per_pose},
        {"what": "TDLF pose, paper preset, upstream 8x256 field as published",
         "flops": refinement_cost(FieldConfig.paper(1), preset("paper"), SamplingConfig(), passes=PASSES_AUTOGRAD,
                                  as_upstream=True).flops_per_pose},
        {"what": f"keyframe render ({points[0]} rays x {samples} samples)",
         "flops": float(points[0] * samples * field_flops_per_sample(field))},
        {"what": f"tracked frame {image_size[0]}x{image_size[1]} (iteration caps)",
         "flops": flops_per_frame(points, tracker.align.iterations, image_size)},
    ]


def measured_work(field_rates: Sequence[FieldRate], refine_vs_track: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """``{"what", "flops", "seconds"}`` of the measured work (per call / pose / frame / render)."""
    rows = [{"what": f"field MLP {r.mode.replace('_', ' + ')} ({r.points} points)", "flops": r.flops, "seconds": r.median_s}
            for r in field_rates]
    if refine_vs_track is not None:
        a, b = refine_vs_track["refine"], refine_vs_track["track"]
        rows += [{"what": "TDLF pose (measured, mean)", "flops": a["flops_per_pose"], "seconds": a["seconds_mean"]},
                 {"what": "keyframe render (measured, mean)", "flops": b["keyframe_flops_mean"], "seconds": b["keyframe_seconds_mean"]},
                 {"what": "tracked frame (measured, mean)", "flops": b["flops_per_frame"], "seconds": b["seconds_mean"]}]
    return rows


def against_limit(rows: Sequence[dict[str, Any]], rates: Sequence[MatmulRate], threads: int) -> dict[str, Any]:
    """``rows`` with ``seconds_at_limit`` and, where measured, ``achieved_gflops`` and
    ``fraction_of_limit``; plus the ``limit`` (the best matmul at ``threads`` threads)."""
    best = peak(rates, threads)
    out = []
    for r in rows:
        row = {**r, "seconds_at_limit": r["flops"] / (best.gflops * 1e9)}
        if r.get("seconds"):
            row["achieved_gflops"] = r["flops"] / r["seconds"] * 1e-9
            row["fraction_of_limit"] = row["achieved_gflops"] / best.gflops
        out.append(row)
    return {"limit": best.to_dict(), "rows": out}
