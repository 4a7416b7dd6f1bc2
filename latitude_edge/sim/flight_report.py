"""Summary, JSON, markdown and PNG of one simulated flight (:class:`~.world.FlightRecord`).

The numbers (all from the autopilot's side of the link when the emulator ran, else from the
daemon's pose messages on Zenoh):

- time to first fix: first published frame's capture -> first pose at the autopilot (s);
- VPE rate: poses / time between the first and the last one (Hz);
- capture-to-send latency: arrival - ``usec`` (ms; on the emulator's side of the UDP link, so it
  includes the loopback hop; on Zenoh with an external autopilot);
- position / heading errors of the pose stream against the truth of the reported point, and of
  the emulator filter's estimate against the vehicle (mean, p95, max; metres, degrees);
- rule violations of the consumer-side checker (rule number, reason, flight time).

Non-finite numbers are written as ``null``. Times in the JSON: flight seconds (``t_s``) and daemon-clock microseconds (``*_us``); positions
local NED metres; attitudes 3-2-1 Euler radians.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..links.zenoh_io import to_json_bytes
from .city import City
from .world import FlightRecord


def _stats(values: list[float]) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if not v.size:
        return {"mean": None, "p95": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": float(v.max()), "n": int(v.size)}


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(record: FlightRecord) -> dict:
    """The headline numbers of a flight (JSON-ready; ``None`` where there is no data)."""
    t0 = record.start_us
    first_capture = record.frames[0].capture_usec if record.frames else None
    emu = record.emulator
    if emu is not None:
        arrivals = [v.arrival_us for v in emu.vpe]
        latency = [(v.arrival_us - v.usec) / 1000.0 for v in emu.vpe]
        pos_err = [v.position_error_m for v in emu.vpe]
        yaw_err = [v.yaw_error_deg for v in emu.vpe]
    else:
        sent = [p for p in record.poses if p.doc.get("mavlink") in ("sent", "disabled")]
        arrivals = [p.arrival_us for p in sent]
        latency = [(p.arrival_us - int(p.doc["usec"])) / 1000.0 for p in sent]
        pos_err = [p.position_error_m for p in sent]
        yaw_err = [p.yaw_error_deg for p in sent]
    span_s = (arrivals[-1] - arrivals[0]) * 1e-6 if len(arrivals) > 1 else 0.0
    out = {
        "mission": record.mission, "duration_s": record.duration_s, "report_point": record.report_point,
        "autopilot": "internal" if emu is not None else "external",
        "frames_published": len(record.frames), "camera": record.camera,
        "poses": len(arrivals),
        "time_to_first_fix_s": None if not arrivals or first_capture is None else (arrivals[0] - first_capture) * 1e-6,
        "first_fix_t_s": None if not arrivals else (arrivals[0] - t0) * 1e-6,
        "vpe_rate_hz": (len(arrivals) - 1) / span_s if span_s > 0 else None,
        "latency_ms": {"p50": _pct(latency, 50), "p95": _pct(latency, 95), "max": max(latency, default=None)},
        "vpe_position_error_m": _stats(pos_err), "vpe_yaw_error_deg": _stats(yaw_err),
        "ekf_position_error_m": _stats([e.position_error_m for e in emu.estimates]) if emu else None,
        "ekf_yaw_error_deg": _stats([e.yaw_error_deg for e in emu.estimates]) if emu else None,
        "violations": None if emu is None else len(emu.violations),
        "violations_by_rule": None if emu is None else {str(r): n for r, n in sorted(_count_rules(record).items())},
        "unhealthy_periods": None if emu is None else sum(not h.healthy for h in emu.health),
        "fusion_outcomes": None if emu is None else emu.outcomes,
        "autopilot_boots": None if emu is None else emu.boots,
    }
    return out


def _count_rules(record: FlightRecord) -> dict[int, int]:
    counts: dict[int, int] = {}
    for _, v in record.emulator.violations:
        counts[v.rule] = counts.get(v.rule, 0) + 1
    return counts


def to_json(record: FlightRecord, summary: dict) -> dict:
    """The full report: summary, true trajectory, every pose sent, filter estimates, events."""
    t0 = record.start_us
    truth = {"t_s": (record.truth["t_us"] * 1e-6).tolist(), "t_us": (record.truth["t_us"] + t0).tolist(),
             "position_ned_m": record.truth["position_ned_m"].round(4).tolist(), "rpy_rad": record.truth["rpy_rad"].round(6).tolist()}
    doc = {"summary": summary, "faults": asdict(record.faults), "events": [{"t_s": t, "what": w} for t, w in record.events],
           "daemon_status": record.daemon_status, "truth": truth,
           "frames": [{"seq": f.seq, "capture_us": f.capture_usec, "publish_us": f.publish_usec, "render_ms": round(f.render_ms, 2)}
                      for f in record.frames],
           "daemon_poses": [{"arrival_us": p.arrival_us, "position_error_m": p.position_error_m, "yaw_error_deg": p.yaw_error_deg,
                             **p.doc} for p in record.poses]}
    emu = record.emulator
    if emu is not None:
        doc["autopilot"] = {
            "vpe": [{**asdict(v), "t_s": (v.arrival_us - t0) * 1e-6} for v in emu.vpe],
            "estimates": [{**asdict(e), "t_s": (e.t_us - t0) * 1e-6} for e in emu.estimates],
            "health": [{**asdict(h), "t_s": (h.t_us - t0) * 1e-6} for h in emu.health],
            "violations": [{"boot": b, "rule": v.rule, "message": v.message, "arrival_us": v.arrival_us,
                            "t_s": (v.arrival_us - t0) * 1e-6} for b, v in emu.violations],
            "origins": [{"boot": b, "latitude_e7": o[0], "longitude_e7": o[1], "altitude_mm": o[2]} for b, o in emu.origins],
            "checker": [r.summary() for r in emu.checker_reports],
        }
    return doc


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(summary: dict) -> str:
    """The end-of-flight table (plain text, also valid markdown)."""
    s = summary
    rows = [("time to first fix", f"{_fmt(s['time_to_first_fix_s'], 1)} s"),
            ("VPE rate", f"{_fmt(s['vpe_rate_hz'], 1)} Hz ({s['poses']} poses, {s['frames_published']} frames)"),
            ("capture-to-send latency p50 / p95", f"{_fmt(s['latency_ms']['p50'], 1)} / {_fmt(s['latency_ms']['p95'], 1)} ms")]
    for name, key, unit in (("VPE position error", "vpe_position_error_m", "m"), ("VPE yaw error", "vpe_yaw_error_deg", "deg"),
                            ("EKF position error", "ekf_position_error_m", "m"), ("EKF yaw error", "ekf_yaw_error_deg", "deg")):
        st = s.get(key)
        if st is not None:
            rows.append((f"{name} mean / p95 / max", f"{_fmt(st['mean'])} / {_fmt(st['p95'])} / {_fmt(st['max'])} {unit}"))
    if s["violations"] is not None:
        rows.append(("rule violations", f"{s['violations']}" + (f" (by rule {s['violations_by_rule']})" if s["violations"] else "")))
        rows.append(("unhealthy periods (VisOdom)", str(s["unhealthy_periods"])))
    width = max(len(k) for k, _ in rows)
    return "\n".join(["| " + "metric".ljust(width) + " | value |", "|" + "-" * (width + 2) + "|-------|"]
                     + [f"| {k.ljust(width)} | {v} |" for k, v in rows])


def plot_paths(record: FlightRecord, city: City, path: Path) -> Path:
    """PNG of the true path, the poses sent and the emulator's estimate over the city's top view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = city.extent_m
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.imshow(city.top_view(max(1.0, 2 * e / 600)), extent=(-e, e, -e, e))  # row 0 is north: (east, north) axes
    truth = record.truth["position_ned_m"]
    ax.plot(truth[:, 1], truth[:, 0], "-", color="white", lw=2.5, label="true path")
    ax.plot(truth[:, 1], truth[:, 0], "-", color="black", lw=1.0)
    if record.emulator is not None and record.emulator.vpe:
        vpe = np.array([v.position_ned_m for v in record.emulator.vpe])
        ax.plot(vpe[:, 1], vpe[:, 0], ".", color="red", ms=3, label="VISION_POSITION_ESTIMATE")
    elif record.poses:
        vpe = np.array([p.doc["position_ned_m"] for p in record.poses])
        ax.plot(vpe[:, 1], vpe[:, 0], ".", color="red", ms=3, label="daemon poses")
    if record.emulator is not None and record.emulator.estimates:
        est = np.array([x.position_ned_m for x in record.emulator.estimates])
        ax.plot(est[:, 1], est[:, 0], "-", color="cyan", lw=1.0, label="autopilot EKF")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_xlim(-e, e)
    ax.set_ylim(-e, e)
    ax.legend(loc="lower right")
    ax.set_title(f"mission {record.mission}: {record.duration_s:.0f} s over city seed {city.seed} ({city.preset})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_report(record: FlightRecord, city: City, out_dir: Path) -> dict:
    """Write ``report.json``, ``report.md`` and ``path.png`` to ``out_dir``; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(record)
    (out_dir / "report.json").write_bytes(to_json_bytes(to_json(record, summary)))
    lines = [f"# Simulated flight: mission {record.mission}", "", table(summary), ""]
    if record.emulator is not None and record.emulator.violations:
        lines += ["## Rule violations", ""] + [f"- rule {v.rule} (boot {b}, t = {(v.arrival_us - record.start_us) * 1e-6:.2f} s): {v.message}"
                                               for b, v in record.emulator.violations[:200]] + [""]
    lines += ["![paths](path.png)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    plot_paths(record, city, out_dir / "path.png")
    return summary

