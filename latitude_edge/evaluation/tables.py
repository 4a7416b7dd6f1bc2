"""The paper's Tables I-IV computed from trial records (the same code reads them back from JSON).

Every row summarises a group of trials with :func:`summarise`: final translation error
(metres, camera-centre distance) and final rotation error (degrees, geodesic) as max, mean,
min, median, RMSE and std (population, so ``rmse^2 = mean^2 + std^2`` as the paper's Table I
numbers satisfy), mean seconds per pose and mean steps.

- Table I rows: one per method of :data:`~.plan.TABLE_ONE_METHODS` (regressor, iNeRF, ours).
- Tables II / III rows: one per (initial error, method of :data:`~.plan.ABLATION_METHODS`),
  with the paper's ``manifold`` / ``tdlf`` flags.
- Table IV rows: one per alpha0.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .plan import ABLATION_METHODS, TABLE_ONE_METHODS, TABLES
from .records import TrialRecord


def error_stats(values: Iterable[float]) -> dict[str, float]:
    """max, mean, min, median, rmse, std (population) of errors; NaN for no values."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return {k: float("nan") for k in ("max", "mean", "min", "median", "rmse", "std")}
    return {"max": float(v.max()), "mean": float(v.mean()), "min": float(v.min()), "median": float(np.median(v)),
            "rmse": float(np.sqrt(np.mean(v * v))), "std": float(v.std())}


def summarise(records: Sequence[TrialRecord]) -> dict[str, Any]:
    """``{"n", "translation_m": stats, "rotation_deg": stats, "seconds_per_pose", "steps_mean"}``."""
    return {
        "n": len(records),
        "translation_m": error_stats(r.final_translation_m for r in records),
        "rotation_deg": error_stats(r.final_rotation_deg for r in records),
        "seconds_per_pose": float(np.mean([r.seconds for r in records])) if records else float("nan"),
        "steps_mean": float(np.mean([r.steps for r in records])) if records else float("nan"),
    }


def table_one(records: Sequence[TrialRecord]) -> list[dict[str, Any]]:
    """Table I rows (methods present among ``records`` of table I), each ``{"method", **summary}``."""
    rows = []
    for method in TABLE_ONE_METHODS:
        group = [r for r in records if r.spec.table == "I" and r.spec.method == method]
        if group:
            rows.append({"method": method, **summarise(group)})
    return rows


def ablation_table(records: Sequence[TrialRecord], table: str) -> list[dict[str, Any]]:
    """Table II or III rows: ``{"condition", "initial_error", "method", "manifold", "tdlf",
    **summary}`` (``initial_error``: metres for II, degrees for III) in the order the conditions
    first appear, methods in the paper's row order."""
    if table not in ("II", "III"):
        raise ValueError(f"table: expected 'II' or 'III', got {table!r}")
    mine = [r for r in records if r.spec.table == table]
    rows = []
    for condition in dict.fromkeys(r.spec.condition for r in mine):
        for method, (manifold, tdlf) in ABLATION_METHODS.items():
            group = [r for r in mine if r.spec.condition == condition and r.spec.method == method]
            if group:
                spec = group[0].spec
                level = spec.translation_m if table == "II" else spec.rotation_deg
                rows.append({"condition": condition, "initial_error": level, "method": method, "manifold": manifold, "tdlf": tdlf,
                             **summarise(group)})
    return rows


def alpha_table(records: Sequence[TrialRecord]) -> list[dict[str, Any]]:
    """Table IV rows, ``{"condition", "alpha0", **summary}``, by increasing alpha0."""
    mine = [r for r in records if r.spec.table == "IV"]
    rows = []
    for alpha in sorted({r.spec.alpha0 for r in mine}):
        group = [r for r in mine if r.spec.alpha0 == alpha]
        rows.append({"condition": group[0].spec.condition, "alpha0": alpha, **summarise(group)})
    return rows


def compute_tables(records: Sequence[TrialRecord]) -> dict[str, list[dict[str, Any]]]:
    """Every table that has records: ``{"I": rows, "II": rows, "III": rows, "IV": rows}``."""
    present = {r.spec.table for r in records}
    builders = {"I": table_one, "II": lambda rs: ablation_table(rs, "II"), "III": lambda rs: ablation_table(rs, "III"),
                "IV": alpha_table}
    return {t: builders[t](records) for t in TABLES if t in present}
