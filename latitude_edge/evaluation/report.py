"""The evaluation report: ``eval.json`` (every trial, so anyone can recompute the tables),
``eval.md`` (our tables with the paper's numbers beside them) and the PNG figures.

JSON layout (``format`` :data:`REPORT_FORMAT`, ``version`` :data:`REPORT_VERSION`)::

    {"format", "version",
     "info":   run settings and sizes (map, data, split, preset, refine config, seed, ...),
     "tables": compute_tables(trials) at write time ({"I": rows, "II": ..., ...}),
     "paper":  the published numbers (paper.as_json()),
     "trials": [TrialRecord.to_dict(), ...]}

Errors are metres (camera-centre distance) and degrees (geodesic angle); poses metric DRB.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..frames import GeoReference
from . import paper
from .figures import METHOD_LABELS, curves_figure, trajectory_figure
from .records import TrialRecord
from .tables import compute_tables

REPORT_FORMAT = "latitude-edge/eval"
REPORT_VERSION = 1
JSON_FILE = "eval.json"
MARKDOWN_FILE = "eval.md"
TRAJECTORY_FILE = "trajectory.png"


def curves_file(table: str) -> str:
    """File name of the loss / error curves of ``table``."""
    return f"curves_table_{table}.png"


def write_report(out_dir: Path, info: dict[str, Any], records: Sequence[TrialRecord],
                 geo: GeoReference | None = None) -> list[Path]:
    """Write the JSON, markdown and PNGs into ``out_dir``; returns the paths written.

    ``info``: JSON-ready run settings (shown in the markdown header); ``geo``: the map's
    geo-reference for the trajectory's north / east axes (map axes without one).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = compute_tables(records)
    doc = {"format": REPORT_FORMAT, "version": REPORT_VERSION, "info": info, "tables": tables,
           "paper": paper.as_json(), "trials": [r.to_dict() for r in records]}
    (out_dir / JSON_FILE).write_text(json.dumps(doc, indent=1) + "\n")
    figures = []
    if "I" in tables:
        trajectory_figure(records, out_dir / TRAJECTORY_FILE, geo)
        figures.append(TRAJECTORY_FILE)
    for table in tables:
        if curves_figure(records, table, out_dir / curves_file(table)):
            figures.append(curves_file(table))
    (out_dir / MARKDOWN_FILE).write_text(markdown(info, tables, figures))
    return [out_dir / JSON_FILE, out_dir / MARKDOWN_FILE] + [out_dir / f for f in figures]


def read_report(path: Path) -> tuple[dict[str, Any], list[TrialRecord], dict[str, Any]]:
    """``(info, trials, tables as stored)`` of an ``eval.json``; ``ValueError`` naming the file
    and key when it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != REPORT_FORMAT:
        raise ValueError(f"{path}: key 'format': expected {REPORT_FORMAT!r}")
    if doc.get("version") != REPORT_VERSION:
        raise ValueError(f"{path}: key 'version': expected {REPORT_VERSION}, got {doc.get('version')!r}")
    for key, kind in (("info", dict), ("trials", list), ("tables", dict)):
        if not isinstance(doc.get(key), kind):
            raise ValueError(f"{path}: key {key!r}: expected a JSON {'object' if kind is dict else 'array'}")
    records = [TrialRecord.from_dict(t, f"{path}: trials[{i}]") for i, t in enumerate(doc["trials"])]
    return doc["info"], records, doc["tables"]


def _num(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"


def _pub(v: float | None) -> str:
    """A published number as printed in the paper (two decimals)."""
    return "-" if v is None else f"{v:.2f}"


def _mark(flag: bool) -> str:
    return "yes" if flag else "no"


def _header(info: dict[str, Any]) -> list[str]:
    cfg = info.get("refine_config", {})
    lines = ["# latitude-edge eval", ""]
    if info.get("quick"):
        lines += ["**Quick run (smoke test): shortened refinement budget and one trial per cell; "
                  "the numbers are not results.**", ""]
    lines += [f"- map: `{info.get('map')}`; data: `{info.get('data')}` (split `{info.get('split')}`, "
              f"{info.get('images_in_split')} images); regressor: `{info.get('regressor')}`",
              f"- refinement preset `{info.get('preset')}`: {cfg.get('steps')} steps x {cfg.get('rays_per_step')} rays, "
              f"{cfg.get('coarse_samples')}+{cfg.get('fine_samples')} samples per ray, lr {cfg.get('lr')}, "
              f"early stop {cfg.get('convergence')}, appearance `{cfg.get('appearance')}` (full config in eval.json)",
              f"- sizes: {info.get('sizes')}; seed {info.get('seed')}; {info.get('trials_run', 0)} trials, "
              f"{_num(info.get('wall_seconds'))} s wall time with {info.get('torch_threads')} torch thread(s) "
              "(timings on a shared CPU are noisy)",
              f"- initial poses (Tables II-IV): exact error from the truth, translation along a random "
              f"`{info.get('direction')}` direction, rotation about a random axis through the camera centre; "
              "every method of a row group starts from the same poses",
              "- errors: translation = distance between camera centres (m), rotation = geodesic angle (deg); "
              "tables give means over the trials as the paper does, medians beside them",
              "- paper columns: LATITUDE (ICRA 2023) as published, **on other data** (UMAD, Mill 19) and with "
              "upstream's rotation metric (a sum of Euler-angle differences): context, not a comparison"]
    lines += [f"- note: {n}" for n in info.get("notes", [])]
    return lines + [""]


def _table_one(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["## Table I: global localisation on the test flight", "",
             "Translation error (m) after each method, rotation error (deg) beside it.", "",
             "| Method | Max | Mean | Min | RMSE | Std | Rot. mean | Rot. max | s/pose | n | paper mean UMAD | paper mean Mill 19 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t, rot = r["translation_m"], r["rotation_deg"]
        pu, pm = (paper.TABLE_ONE[s].get(r["method"]) for s in ("UMAD", "Mill 19"))
        lines.append(f"| {METHOD_LABELS[r['method']]} | " + " | ".join(_num(t[k]) for k in paper.TABLE_ONE_STATS)
                     + f" | {_num(rot['mean'])} | {_num(rot['max'])} | {_num(r['seconds_per_pose'])} | {r['n']} | "
                     f"{_pub(pu[1] if pu else None)} | {_pub(pm[1] if pm else None)} |")
    lines += ["", "The paper's Table I (translation error, m; other data):", "",
              "| Scene | Method | Max | Mean | Min | RMSE | Std |", "|---|---|---|---|---|---|---|"]
    for scene, methods in paper.TABLE_ONE.items():
        for method, values in methods.items():
            lines.append(f"| {scene} | {METHOD_LABELS[method]} | " + " | ".join(_pub(v) for v in values) + " |")
    return lines + [""]


def _ablation(table: str, rows: list[dict[str, Any]]) -> list[str]:
    unit = "m" if table == "II" else "deg"
    title = "initial translation error" if table == "II" else "initial rotation error"
    lines = [f"## Table {table}: ablation with different {title}", "",
             f"| Initial error ({unit}) | Manifold | TDLF | Trans. mean (m) | Rot. mean (deg) | Trans. median (m) | "
             "Rot. median (deg) | s/pose | n | paper trans. (m) | paper rot. (deg) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = paper.ABLATION[table].get(float(r["initial_error"]), {}).get(r["method"])
        lines.append(f"| {r['initial_error']:g} | {_mark(r['manifold'])} | {_mark(r['tdlf'])} | "
                     f"{_num(r['translation_m']['mean'])} | {_num(r['rotation_deg']['mean'])} | "
                     f"{_num(r['translation_m']['median'])} | {_num(r['rotation_deg']['median'])} | "
                     f"{_num(r['seconds_per_pose'])} | {r['n']} | {_pub(p[0] if p else None)} | {_pub(p[1] if p else None)} |")
    return lines + [""]


def _alpha(rows: list[dict[str, Any]]) -> list[str]:
    scenes = list(paper.ALPHA)
    lines = ["## Table IV: frequency threshold alpha0 (8 m / 8 deg)", "",
             "| alpha0 (% of L) | Trans. mean (m) | Rot. mean (deg) | Trans. median (m) | Rot. median (deg) | s/pose | n | "
             + " | ".join(f"paper {s} trans. / rot." for s in scenes) + " |",
             "|---|---|---|---|---|---|---|" + "---|" * len(scenes)]
    for r in rows:
        papers = [paper.ALPHA[s].get(float(r["alpha0"])) for s in scenes]
        lines.append(f"| {100 * r['alpha0']:g} | {_num(r['translation_m']['mean'])} | {_num(r['rotation_deg']['mean'])} | "
                     f"{_num(r['translation_m']['median'])} | {_num(r['rotation_deg']['median'])} | "
                     f"{_num(r['seconds_per_pose'])} | {r['n']} | "
                     + " | ".join(f"{_pub(p[0])} / {_pub(p[1])}" if p else "-" for p in papers) + " |")
    return lines + [""]


def markdown(info: dict[str, Any], tables: dict[str, list[dict[str, Any]]], figures: Sequence[str]) -> str:
    """The markdown report: header, each table present with the paper's numbers, the figures."""
    lines = _header(info)
    if "I" in tables:
        lines += _table_one(tables["I"])
    for t in ("II", "III"):
        if t in tables:
            lines += _ablation(t, tables[t])
    if "IV" in tables:
        lines += _alpha(tables["IV"])
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)
