"""Training report: JSON + markdown + PNGs (val renders vs truth, per-cell curves)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .evaluation import ViewResult  # noqa: E402


def summarise_views(views: list[ViewResult]) -> dict[str, Any]:
    """Mean / worst PSNR and median depth error over the val views."""
    scores = [v.psnr_db for v in views]
    depth = [v.depth_median_err_m for v in views if v.depth_median_err_m is not None]
    return {
        "views": len(views),
        "psnr_mean_db": float(np.mean(scores)),
        "psnr_worst_db": float(np.min(scores)),
        "depth_median_err_m": float(np.median(depth)) if depth else None,
        "depth_median_err_worst_m": float(np.max(depth)) if depth else None,
        "per_view": [{"name": v.name, "psnr_db": v.psnr_db, "depth_median_err_m": v.depth_median_err_m} for v in views],
    }


def write_report(out_dir: Path, training: dict[str, Any], views: list[ViewResult], meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``report.json``, ``report.md``, ``val_views.png`` and ``curves.png`` into ``out_dir``."""
    summary = summarise_views(views) if views else None
    report = {"meta": meta, "val": summary, "training": {k: v for k, v in training.items() if k != "settings"},
              "settings": training.get("settings")}
    (out_dir / "report.json").write_text(json.dumps(report, indent=1))
    lines = ["# Map training report", "", f"- data: `{meta.get('data')}`", f"- profile: {meta.get('profile')}, grid {meta.get('grid')}" + (f", fine-tuned from `{meta['init_from']}`" if meta.get("init_from") else ""),
             f"- wall time: {meta.get('wall_time_s', 0) / 60:.1f} min", ""]
    if summary:
        depth = summary["depth_median_err_m"]
        lines += ["## Held-out val views (right halves, upstream protocol)", "",
                  f"- PSNR mean {summary['psnr_mean_db']:.2f} dB, worst {summary['psnr_worst_db']:.2f} dB over {summary['views']} views",
                  f"- median depth error {depth:.3f} m" if depth is not None else "- no depth in the dataset", "",
                  "| view | PSNR (dB) | median depth error (m) |", "|---|---|---|"]
        lines += [f"| {v['name']} | {v['psnr_db']:.2f} | {_fmt(v['depth_median_err_m'])} |" for v in summary["per_view"]]
    lines += ["", "## Cells", "", "| cell | rays | held-out PSNR first -> last (dB) |", "|---|---|---|"]
    for c, rec in sorted(training.get("cells", {}).items(), key=lambda kv: int(kv[0])):
        curve = [p for _, p in rec["val_psnr"] if p is not None]
        span = f"{curve[0]:.2f} -> {curve[-1]:.2f}" if curve else "n/a"
        lines.append(f"| {c} | {rec['rays']} | {span} |")
    timing = training.get("timing_s", {})
    if timing:
        total = sum(timing.values())
        workers = training.get("workers", 1)
        lines += ["", "## Where the time went", ""]
        if workers > 1:
            lines += [f"Seconds summed over the {workers} worker processes that trained cells at once.", ""]
        lines += ["| section | seconds | share |", "|---|---|---|"]
        lines += [f"| {k} | {v:.1f} | {100 * v / total:.0f} % |" for k, v in sorted(timing.items(), key=lambda kv: -kv[1])]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    if views:
        _plot_views(out_dir / "val_views.png", views[:6])
    _plot_curves(out_dir / "curves.png", training)
    return report


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.3f}"


def _plot_views(path: Path, views: list[ViewResult]) -> None:
    fig, axes = plt.subplots(len(views), 3, figsize=(12, 2.1 * len(views)), squeeze=False)
    for row, v in zip(axes, views):
        row[0].imshow(np.clip(v.truth, 0, 1))
        row[0].set_title(f"{v.name} truth", fontsize=8)
        row[1].imshow(np.clip(v.rendered, 0, 1))
        row[1].set_title(f"render, right half {v.psnr_db:.1f} dB", fontsize=8)
        row[2].imshow(v.rendered_depth_m, cmap="viridis")
        row[2].set_title("rendered depth (m)", fontsize=8)
        for a in row:
            a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_curves(path: Path, training: dict[str, Any]) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.5))
    for c, rec in sorted(training.get("cells", {}).items(), key=lambda kv: int(kv[0])):
        if rec["loss"]:
            steps, _, train_psnr = zip(*rec["loss"])
            a.plot(steps, train_psnr, lw=0.8, label=f"cell {c}")
        pts = [(s, p) for s, p in rec["val_psnr"] if p is not None]
        if pts:
            b.plot(*zip(*pts), marker="o", ms=2, lw=0.8, label=f"cell {c}")
    a.set(title="train batch PSNR", xlabel="step", ylabel="dB")
    b.set(title="held-out val PSNR (right halves)", xlabel="step", ylabel="dB")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    if training.get("cells"):
        b.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
