"""PNG figures of an evaluation (matplotlib ``Figure`` objects, no pyplot state, Agg canvas).

- :func:`trajectory_figure`: the paper's figure 5: a top view of the camera positions along the
  test flight (Table I): ground truth, the regressor's prior and every refining method's result.
  Axes are local north / east metres when the map has a geo-reference, else map DRB right and
  forward (= -back) metres.
- :func:`curves_figure`: photometric loss and pose errors over the iterations, the median over a
  table's trials (a trial that stopped early keeps its last value), one column per initial
  error (Tables II, III) or a single column (Tables I, IV), one line per method (per alpha0 in
  Table IV).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..frames import GeoReference
from .records import TrialRecord

#: Display names of the methods.
METHOD_LABELS = {"regressor": "Regressor", "inerf": "iNeRF", "manifold": "Manifold only", "latitude": "Ours (LATITUDE)"}
#: Floor of the log-scaled axes (an error of exactly zero would vanish).
_LOG_FLOOR = 1e-4


def _top_view(points_drb: np.ndarray, geo: GeoReference | None) -> tuple[np.ndarray, np.ndarray, str, str]:
    """Horizontal coordinates (x, y) of metric DRB points (N, 3) and the axis labels."""
    if geo is not None:
        ned = geo.points_drb_to_ned(points_drb)
        return ned[:, 1], ned[:, 0], "east (m)", "north (m)"
    return points_drb[:, 1], -points_drb[:, 2], "map right (m)", "map forward = -back (m)"


def trajectory_figure(records: Sequence[TrialRecord], path: Path, geo: GeoReference | None = None) -> None:
    """Write the top view of Table I's records (in flight order) to ``path``."""
    table = [r for r in records if r.spec.table == "I"]
    images = list(dict.fromkeys(r.spec.image for r in table))
    by_key = {(r.spec.image, r.spec.method): r for r in table}
    truth = np.array([np.asarray(next(r for r in table if r.spec.image == i).c2w_true)[:, 3] for i in images])
    fig = Figure(figsize=(7.0, 6.0))
    ax = fig.subplots()
    x, y, xlabel, ylabel = _top_view(truth, geo)
    ax.plot(x, y, "k-", marker="o", markersize=3, linewidth=1.5, label="ground truth")
    styles = {"regressor": dict(marker="x", linestyle=":", color="tab:orange"),
              "inerf": dict(marker="^", linestyle="none", color="tab:red", markersize=4),
              "latitude": dict(marker=".", linestyle="--", color="tab:blue")}
    for method, style in styles.items():
        got = [by_key[(i, method)] for i in images if (i, method) in by_key]
        if got:
            p = np.array([np.asarray(r.c2w_final)[:, 3] for r in got])
            px, py, _, _ = _top_view(p, geo)
            ax.plot(px, py, label=METHOD_LABELS[method], **style)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Trajectory comparison, top view ({len(images)} test images)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _carried(xs: Sequence[int], ys: Sequence[float], grid: np.ndarray) -> np.ndarray:
    """``ys`` sampled at ``grid`` holding the last value at or before each point (NaN before the first)."""
    idx = np.searchsorted(np.asarray(xs), grid, side="right") - 1
    out = np.asarray(ys, dtype=np.float64)[np.clip(idx, 0, None)]
    return np.where(idx >= 0, out, np.nan)


def _median_curve(curves: list[tuple[Sequence[int], Sequence[float]]]) -> tuple[np.ndarray, np.ndarray]:
    """Grid (union of the steps) and the median of the carried-forward curves on it."""
    grid = np.unique(np.concatenate([np.asarray(xs) for xs, _ in curves]))
    values = np.stack([_carried(xs, ys, grid) for xs, ys in curves])
    return grid, np.nanmedian(values, axis=0)


def curves_figure(records: Sequence[TrialRecord], table: str, path: Path) -> bool:
    """Write the loss / error curves of ``table``'s refined trials to ``path``; ``False`` (and
    nothing written) when the table has no refined trial."""
    mine = [r for r in records if r.spec.table == table and r.curve.losses]
    if not mine:
        return False
    panels = list(dict.fromkeys(r.spec.condition for r in mine)) if table in ("II", "III") else [None]
    fig = Figure(figsize=(3.4 * len(panels) + 0.6, 8.0))
    axes = fig.subplots(3, len(panels), squeeze=False, sharex="col")
    for col, panel in enumerate(panels):
        group = [r for r in mine if panel is None or r.spec.condition == panel]
        series = dict.fromkeys(r.spec.condition if table == "IV" else r.spec.method for r in group)
        for name in series:
            rs = [r for r in group if (r.spec.condition if table == "IV" else r.spec.method) == name]
            label = name if table == "IV" else METHOD_LABELS.get(name, name)
            rows = [[(np.arange(len(r.curve.losses)), r.curve.losses) for r in rs],
                    [(r.curve.pose_steps, r.curve.translation_m) for r in rs],
                    [(r.curve.pose_steps, r.curve.rotation_deg) for r in rs]]
            for row, curves in enumerate(rows):
                grid, med = _median_curve(curves)
                axes[row][col].plot(grid, np.maximum(med, _LOG_FLOOR), label=f"{label} (n={len(rs)})")
        axes[0][col].set_title(panel or {"I": "from the regressor's prior", "IV": "8 m / 8 deg"}.get(table, table))
        for row, ylabel in enumerate(("photometric MSE", "translation error (m)", "rotation error (deg)")):
            ax = axes[row][col]
            ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(ylabel)
        axes[2][col].set_xlabel("iteration")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Table {table}: median over trials")
    # Fixed margins: tight_layout measures every tick label and cost about half the figure's time.
    fig.subplots_adjust(left=1.0 / fig.get_figwidth(), right=0.98, bottom=0.07, top=0.91, wspace=0.3, hspace=0.12)
    fig.savefig(path, dpi=100)
    return True
