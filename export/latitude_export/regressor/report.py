"""Training report: ``report.json``, ``report.md`` and ``loss.png`` (matplotlib, Agg backend)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .train import TrainResult  # noqa: E402


def write_training_report(out_dir: Path, result: TrainResult, settings: dict[str, Any]) -> dict[str, Path]:
    """Write the three files into ``out_dir``; ``settings`` (JSON-ready) describes the run."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "report.json", "markdown": out_dir / "report.md", "plot": out_dir / "loss.png"}
    doc = {"settings": settings, "wall_s": result.wall_s, "render_s": result.render_s,
           "best_epoch": result.best_epoch, "best_val": result.best_val, "history": result.history}
    paths["json"].write_text(json.dumps(doc, indent=2) + "\n")
    paths["markdown"].write_text(_markdown(result, settings))
    _plot(result, paths["plot"])
    return paths


def _markdown(result: TrainResult, settings: dict[str, Any]) -> str:
    lines = ["# Pose regressor training", ""]
    lines += [f"- {k}: {json.dumps(v) if isinstance(v, (dict, list)) else v}" for k, v in settings.items()]
    lines += [f"- wall time: {result.wall_s:.1f} s (rendering {result.render_s:.1f} s)", ""]
    if result.best_val is not None:
        v = result.best_val
        lines += [f"Best validation epoch {result.best_epoch + 1}:", "",
                  "| metric | mean | median | p90 |", "|---|---|---|---|",
                  f"| position error (m) | {v['position_m_mean']:.3f} | {v['position_m_median']:.3f} | {v['position_m_p90']:.3f} |",
                  f"| rotation error (deg) | {v['rotation_deg_mean']:.3f} | {v['rotation_deg_median']:.3f} | {v['rotation_deg_p90']:.3f} |", ""]
    lines += ["| epoch | loss | real | syn | val position median (m) | val rotation median (deg) |", "|---|---|---|---|---|---|"]
    for row in result.history:
        v = row.get("val")
        val = f"{v['position_m_median']:.3f} | {v['rotation_deg_median']:.3f}" if v else "- | -"
        lines.append(f"| {row['epoch'] + 1} | {row['loss']:.4f} | {row['loss_real']:.4f} | {row['loss_syn']:.4f} | {val} |")
    return "\n".join(lines) + "\n"


def _plot(result: TrainResult, path: Path) -> None:
    epochs = [row["epoch"] + 1 for row in result.history]
    fig, ax = plt.subplots(figsize=(7, 4))
    if any(row["loss_syn"] for row in result.history):
        ax.plot(epochs, [row["loss"] for row in result.history], label="train total (real + beta syn)")
        ax.plot(epochs, [row["loss_real"] for row in result.history], label="train real")
        ax.plot(epochs, [row["loss_syn"] for row in result.history], label="train synthetic")
    else:
        ax.plot(epochs, [row["loss"] for row in result.history], label="train (real only)")
    val = [(row["epoch"] + 1, row["val"]["loss"]) for row in result.history if "val" in row]
    if val:
        ax.plot(*zip(*val), "o-", label="val (real)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (m + gamma x quaternion distance)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
