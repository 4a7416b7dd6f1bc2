"""Bench results as files: ``bench_<mode>.json``, ``bench_<mode>.md`` and (some modes) ``bench_<mode>.png``.

A result is a JSON-ready dict with ``"mode"``. The markdown lists its top-level scalars, a
latency table for ``"timings"`` (name -> :func:`~.timing.latency_stats`), the mode's own tables
(:data:`TABLES`) and ``"notes"``; mode ``all`` holds ``"results"`` (mode -> result) and gets one
section per mode. PNGs are matplotlib (``Agg``) figures from the result alone (:data:`FIGURES`).
Every report says that timings on a shared machine are noisy.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

NOISE_NOTE = ("Timings on a shared CPU vary run to run (another process can cost 3-5x); compare only figures "
              "measured in the same run on the same machine.")

Table = tuple[str, list[str], list[list[Any]]]


def fmt(v: Any) -> str:
    """A table cell: ``-`` for None, 3 significant digits for floats."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _table(title: str, columns: list[str], rows: list[list[Any]]) -> list[str]:
    lines = [f"### {title}", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return lines + [""]


def _timings(timings: dict[str, dict[str, float]]) -> Table:
    rows = [[name, s["runs"], f"{s['mean_ms']:.2f}", f"{s['p50_ms']:.2f}", f"{s['p99_ms']:.2f}", f"{s['min_ms']:.2f}",
             f"{s['max_ms']:.2f}"] for name, s in timings.items()]
    return "Latency", ["stage", "runs", "mean (ms)", "p50 (ms)", "p99 (ms)", "min (ms)", "max (ms)"], rows


def _pair(stats: dict[str, Any], a: str = "median", b: str = "max") -> str:
    return f"{fmt(stats[a])} / {fmt(stats[b])}"


def refine_vs_track_tables(r: dict[str, Any]) -> list[Table]:
    """Summary (both rows and the keyframe renders), the presets' FLOP cost, and per frame."""
    a, b, s = r["refine"], r["track"], r["settings"]
    summary = [
        [f"TDLF refinement ({s['refine']['steps']} steps max, from {s['start_translation_m']:g} m / {s['start_rotation_deg']:g} deg)",
         a["poses"], a["poses"], a["seconds_mean"], a["seconds_median"], _pair(a["translation_m"]), _pair(a["rotation_deg"]),
         a["flops_per_pose"], a["flops_per_pose"] / a["seconds_mean"] * 1e-9],
        ["tracking from the previous frame's pose", b["frames"], b["accepted"], b["seconds_mean"], b["seconds_median"],
         _pair(b["translation_m"]), _pair(b["rotation_deg"]), b["flops_per_frame"],
         b["flops_per_frame"] / b["seconds_mean"] * 1e-9],
        [f"keyframe renders (start + {b['renewals']} renewals)", b["renewals"] + 1, "-", b["keyframe_seconds_mean"], "-", "-", "-",
         b["keyframe_flops_mean"], b["keyframe_flops_mean"] / b["keyframe_seconds_mean"] * 1e-9],
    ]
    cost = [[c["what"], c["steps"], c["rays_per_step"], c["samples_per_ray"], c["passes"], c["flops_per_step"],
             c["flops_per_pose"], c["seconds_at_achieved_rate"]] for c in r["paper_cost"]]
    frames = []
    for f in r["frames"]:
        x, t = f["refine"], f["track"]
        track = ["(start)", "-", "-"] if t is None else [
            "ok" if t["ok"] else "FAILED " + ",".join(t["failures"]), f"{t['translation_m']:.3f} / {t['rotation_deg']:.3f}",
            f"{1e3 * t['seconds']:.1f}" + (f" + {t['render_seconds']:.2f} s render" if t["renewed"] else "")]
        frames.append([f["name"], f"{x['initial_translation_m']:.2f} / {x['initial_rotation_deg']:.2f}",
                       f"{x['translation_m']:.3f} / {x['rotation_deg']:.3f}", x["seconds"], x["steps"], x["stop_reason"], *track])
    m, ratio = r["motion"], r["speed_ratio"]
    headline = [["TDLF seconds per pose / tracking seconds per frame", ratio["per_frame"]],
                ["the same, keyframe renewals amortised over the tracked frames", ratio["with_renewals"]],
                ["true motion between frames, median m / deg",
                 f"{fmt(m['translation_m']['median'])} / {fmt(m['rotation_deg']['median'])}"],
                ["tracker start / keyframe appearance", f"{s['track_start']} / {r['track_appearance']['mode']}"]]
    return [
        ("Speed ratio", ["quantity", "value"], headline),
        ("Refinement vs tracking on the same frames",
         ["method", "poses", "accepted", "s per pose (mean)", "s (median)", "error m (median / max)",
          "error deg (median / max)", "FLOPs per pose", "achieved GFLOP/s"], summary),
        ("What the presets cost by FLOPs (seconds at the TDLF run's achieved rate)",
         ["preset / field", "steps", "rays", "samples per ray", "passes", "FLOPs per step", "FLOPs per pose", "s per pose"], cost),
        ("Per frame", ["frame", "TDLF start m / deg", "TDLF final m / deg", "TDLF s", "steps", "stop", "track",
                       "track error m / deg", "track ms"], frames),
    ]


def flops_tables(r: dict[str, Any]) -> list[Table]:
    """Matmul rates, and the work against the limit."""
    rates = [[m["library"], m["threads"], f"{m['m']} x {m['n']} x {m['k']}", m["gflops"], m["best_gflops"], m["calls"]]
             for m in r["matmul"]]
    limit = r["limits"]["limit"]
    work = [[w["what"], w["flops"], w["seconds_at_limit"], w.get("seconds"), w.get("achieved_gflops"), w.get("fraction_of_limit")]
            for w in r["limits"]["rows"]]
    return [
        ("Measured fp32 matmul rate", ["library", "threads", "m x n x k", "GFLOP/s (median)", "GFLOP/s (best)", "calls"], rates),
        (f"FLOPs against the limit ({limit['library']}, {limit['threads']} thread(s), {limit['gflops']:.3g} GFLOP/s)",
         ["work", "FLOPs", "s at the limit", "s measured", "achieved GFLOP/s", "fraction of the limit"], work),
    ]


def flight_tables(r: dict[str, Any]) -> list[Table]:
    """The VPE stream and the two latencies."""
    v, w = r["vpe"], r["vpe"]["window_rate_hz"] or {}
    stream = [[r["source"], v["messages"], v["span_s"], v["rate_hz"], w.get("p5"), w.get("min"), w.get("p50"), v["longest_gap_ms"]]]
    lat = [[name, s["n"], s["mean"], s["p50"], s["p90"], s["p95"], s["p99"], s["max"]]
           for name, s in (("capture to send (daemon age_ms)", r["send_latency_ms"]),
                           ("capture to arrival at the autopilot", r["arrival_latency_ms"]))]
    return [
        ("VPE stream", ["source", "messages", "span (s)", "rate (Hz)", "1 s windows p5 (Hz)", "min (Hz)", "p50 (Hz)",
                        "longest gap (ms)"], stream),
        ("Latency (ms)", ["what", "n", "mean", "p50", "p90", "p95", "p99", "max"], lat),
    ]


#: mode -> its tables (beyond ``timings``).
TABLES: dict[str, Callable[[dict[str, Any]], list[Table]]] = {
    "refine-vs-track": refine_vs_track_tables, "flops": flops_tables, "flight": flight_tables,
}


def markdown(result: dict[str, Any], level: int = 1) -> str:
    """The markdown report of ``result`` (see the module docstring)."""
    mode = result["mode"]
    lines = [f"{'#' * level} bench {mode}", ""]
    lines += [f"- {k}: {fmt(v)}" for k, v in result.items() if k not in ("mode", "notes") and not isinstance(v, (dict, list))]
    lines.append("")
    tables = ([_timings(result["timings"])] if "timings" in result else []) + TABLES.get(mode, lambda _: [])(result)
    for table in tables:
        lines += _table(*table)
    lines += [f"- {n}" for n in result.get("notes", [])] + ([""] if result.get("notes") else [])
    if mode in FIGURES:
        lines += [f"![bench {mode}](bench_{mode}.png)", ""]
    for sub in result.get("results", {}).values():
        lines.append(markdown(sub, level + 1))
    if level == 1:
        lines += [NOISE_NOTE, ""]
    return "\n".join(lines)


def _figure_refine_vs_track(r: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [f["name"] for f in r["frames"]]
    k = range(len(names))
    tracked = [(i, f["track"]) for i, f in enumerate(r["frames"]) if f["track"] is not None]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.semilogy(k, [f["refine"]["seconds"] for f in r["frames"]], "o-", label="TDLF refinement")
    ax1.semilogy([i for i, _ in tracked], [max(t["seconds"], 1e-6) for _, t in tracked], "s-", label="tracking")
    ax1.set_ylabel("seconds per frame (keyframe renders apart)")
    ax2.semilogy(k, [max(f["refine"]["translation_m"], 1e-4) for f in r["frames"]], "o-", label="TDLF refinement")
    ax2.semilogy([i for i, _ in tracked], [max(t["translation_m"], 1e-4) for _, t in tracked], "s-", label="tracking")
    failed = [(i, t) for i, t in tracked if not t["ok"]]
    if failed:
        ax2.semilogy([i for i, _ in failed], [max(t["translation_m"], 1e-4) for _, t in failed], "rx", ms=10, label="track failed")
    ax2.set_ylabel("position error (m)")
    for ax in (ax1, ax2):
        ax.set_xlabel("frame")
        ax.set_xticks(list(k), names, rotation=45, fontsize=7)
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _figure_flops(r: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [w for w in r["limits"]["rows"] if w.get("achieved_gflops")]
    limit = r["limits"]["limit"]["gflops"]
    fig, ax = plt.subplots(figsize=(9, 0.5 * len(rows) + 1.5))
    ax.barh([w["what"] for w in rows], [w["achieved_gflops"] for w in rows], color="tab:blue")
    ax.axvline(limit, color="tab:red", label=f"matmul limit {limit:.3g} GFLOP/s")
    ax.set_xscale("log")
    ax.set_xlabel("achieved GFLOP/s")
    ax.invert_yaxis()
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _figure_flight(r: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.5))
    rates = r["vpe"]["window_rates_hz"]
    ax.step(range(len(rates)), rates, where="post", label="VPE messages per 1 s window")
    if r["vpe"]["rate_hz"] is not None:
        ax.axhline(r["vpe"]["rate_hz"], color="tab:red", ls="--", label=f"mean {r['vpe']['rate_hz']:.2f} Hz")
    ax.set_xlabel("seconds from the first VPE")
    ax.set_ylabel("Hz")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


#: mode -> ``figure(result, png_path)``.
FIGURES: dict[str, Callable[[dict[str, Any], Path], None]] = {
    "refine-vs-track": _figure_refine_vs_track, "flops": _figure_flops, "flight": _figure_flight,
}


def write_report(result: dict[str, Any], directory: Path) -> list[Path]:
    """Write ``bench_<mode>.json``, ``.md`` (and ``.png`` for modes in :data:`FIGURES`) into
    ``directory`` (created); mode ``all`` also writes each sub-result's files. Returns the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    mode = result["mode"]
    paths = [directory / f"bench_{mode}.json", directory / f"bench_{mode}.md"]
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    paths[1].write_text(markdown(result))
    if mode in FIGURES:
        FIGURES[mode](result, directory / f"bench_{mode}.png")
        paths.append(directory / f"bench_{mode}.png")
    for sub in result.get("results", {}).values():
        paths += write_report(sub, directory)
    return paths
