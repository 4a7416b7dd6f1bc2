"""Sustained VPE rate and capture-to-send latency from a ``latitude-edge demo`` report (a reader only).

The demo writes ``report.json`` (:func:`latitude_edge.sim.flight_report.to_json`): ``summary``,
``frames`` (``capture_us`` per published camera frame), ``daemon_poses`` (every pose document the
daemon published: ``arrival_us`` on Zenoh plus the document, with ``usec`` the frame's capture
time, ``age_ms`` capture-to-send measured by the daemon just before sending, ``mavlink`` the send
outcome and ``kind`` global / track) and, when the emulated autopilot ran, ``autopilot.vpe``
(every VISION_POSITION_ESTIMATE it received: ``usec``, ``arrival_us``). Times are daemon-clock
microseconds.

Computed here (percentiles: numpy's linear interpolation between order statistics):

- VPE stream: the autopilot's received messages when present, else the daemon's poses with
  ``mavlink`` ``sent`` / ``disabled``; ``rate_hz`` = (n - 1) / (last - first arrival);
  ``window_rates_hz``: messages per complete 1 s window from the first arrival, summarised in
  ``window_rate_hz`` (p5 = the rate sustained 95 % of the time, min, p50); ``longest_gap_ms``
  between consecutive arrivals.
- ``send_latency_ms``: the daemon's ``age_ms`` of the poses it sent (capture to send);
  ``arrival_latency_ms``: ``arrival_us - usec`` of the VPE stream (capture to arrival at the
  autopilot, including the link hop); mean, p50, p90, p95, p99, max.
- ``camera_rate_hz`` from the frames' capture times and ``poses_per_frame``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

#: Daemon pose outcomes that count as a pose handed to the autopilot link.
SENT_OUTCOMES = ("sent", "disabled")
WINDOW_US = 1_000_000
PERCENTILES = (50, 90, 95, 99)


class DemoReportError(ValueError):
    """A demo report that is missing or malformed (the message names the file and key)."""


def read_demo_report(path: Path) -> dict[str, Any]:
    """The parsed ``report.json`` at ``path``, its ``frames`` and ``daemon_poses`` lists checked."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DemoReportError(f"{path}: demo report not found (written by `latitude-edge demo --report DIR` as DIR/report.json)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise DemoReportError(f"{path}: cannot read as JSON ({e})") from None
    if not isinstance(doc, dict):
        raise DemoReportError(f"{path}: expected a JSON object (a demo report.json), got {type(doc).__name__}")
    for key in ("frames", "daemon_poses"):
        if not isinstance(doc.get(key), list):
            raise DemoReportError(f"{path}: key {key!r}: expected a list (a demo report.json), got {type(doc.get(key)).__name__}")
    return doc


def _ints(entries: list, key: str, where: str) -> np.ndarray:
    try:
        values = np.array([int(e[key]) for e in entries], dtype=np.int64)
    except (KeyError, TypeError, ValueError):
        raise DemoReportError(f"{where}: expected an integer {key!r} in every entry") from None
    return values


def _latency(ms: np.ndarray) -> dict[str, float | int | None]:
    if ms.size == 0:
        return {"n": 0, "mean": None, "max": None, **{f"p{q}": None for q in PERCENTILES}}
    return {"n": int(ms.size), "mean": float(ms.mean()), "max": float(ms.max()),
            **{f"p{q}": float(np.percentile(ms, q)) for q in PERCENTILES}}


def _rate(arrivals_us: np.ndarray) -> dict[str, Any]:
    t = np.sort(arrivals_us)
    span_us = int(t[-1] - t[0]) if t.size > 1 else 0
    windows = span_us // WINDOW_US
    counts = np.bincount((t - t[0]) // WINDOW_US, minlength=windows + 1)[:windows] if windows else np.zeros(0)
    per_window = counts.astype(np.float64) * (1e6 / WINDOW_US)
    return {"messages": int(t.size), "span_s": span_us * 1e-6,
            "rate_hz": (t.size - 1) / (span_us * 1e-6) if span_us > 0 else None,
            "window_rate_hz": None if not windows else {"windows": int(windows), "min": float(per_window.min()),
                                                        "p5": float(np.percentile(per_window, 5)),
                                                        "p50": float(np.percentile(per_window, 50))},
            "window_rates_hz": per_window.tolist(),
            "longest_gap_ms": float(np.diff(t).max()) / 1000.0 if t.size > 1 else None}


def flight_stats(doc: dict[str, Any], where: str = "demo report") -> dict[str, Any]:
    """The rates and latencies of a demo report (see the module docstring); JSON-ready."""
    poses = doc["daemon_poses"]
    sent = [p for p in poses if isinstance(p, dict) and p.get("mavlink") in SENT_OUTCOMES]
    vpe = (doc.get("autopilot") or {}).get("vpe")
    if vpe is not None and not isinstance(vpe, list):
        raise DemoReportError(f"{where}: key 'autopilot.vpe': expected a list, got {type(vpe).__name__}")
    stream, source = (vpe, "autopilot.vpe") if vpe is not None else (sent, "daemon_poses (sent)")
    if not stream:
        raise DemoReportError(f"{where}: no VPE messages in {source}: the daemon sent no pose during the flight")
    arrivals = _ints(stream, "arrival_us", f"{where}: {source}")
    usec = _ints(stream, "usec", f"{where}: {source}")
    try:
        age_ms = np.array([float(p["age_ms"]) for p in sent], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise DemoReportError(f"{where}: daemon_poses: expected a number 'age_ms' in every sent pose") from None
    captures = _ints(doc["frames"], "capture_us", f"{where}: frames")
    frame_span_s = (captures.max() - captures.min()) * 1e-6 if captures.size > 1 else 0.0
    kinds: dict[str, int] = {}
    for p in sent:
        kinds[str(p.get("kind"))] = kinds.get(str(p.get("kind")), 0) + 1
    summary = doc.get("summary") if isinstance(doc.get("summary"), dict) else {}
    return {"source": source, "vpe": _rate(arrivals), "send_latency_ms": _latency(age_ms),
            "arrival_latency_ms": _latency((arrivals - usec) / 1000.0), "poses_sent": len(sent), "poses_by_kind": kinds,
            "frames": int(captures.size), "camera_rate_hz": (captures.size - 1) / frame_span_s if frame_span_s > 0 else None,
            "poses_per_frame": len(sent) / captures.size if captures.size else None,
            "mission": summary.get("mission"), "demo_vpe_rate_hz": summary.get("vpe_rate_hz")}
