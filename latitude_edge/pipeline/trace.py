"""The per-frame trace: one JSON line per tracked, caught-up or failed frame.

The daemon's event log says what happened (a failure, a relock); the trace says why, frame by
frame: the prediction and where it came from, what the aligner found, the gate's verdict, the
keyframe in use and how old it is, and what was sent. It is what a flight's odd second is
diagnosed from after landing (a slide, a renewal that misled, a turn the keyframes fell
behind in). Off unless ``[localiser.options.trace]`` names a ``path``; the file is appended to
and writing stops (with a warning event) once it reaches ``max_mb``.

Each line is an object: ``t_us`` (capture time), ``kind`` (``track`` or ``catch_up``), ``ok``,
``failures`` / ``realign_failures`` / ``first_failures`` (gate names; the last: what the fit from
the prediction failed before any recovery), ``realigned``, ``keyframe_rejected``, ``bounded``,
``sent`` / ``candidate`` / ``prediction`` / ``keyframe`` poses (metric DRB c2w as
``{"p": [x, y, z] metres, "q": [qw, qx, qy, qz]}``; ``sent`` is the pose handed to the daemon,
which may still refuse it, ``null`` for a failed frame; ``candidate`` the aligner's),
``sources`` (the prediction's translation and rotation sources), ``keyframe_rays`` and
``keyframe_age_ms`` (capture time since the frame that asked for the keyframe in use),
``rms``, ``inliers``, ``valid``, ``gain``, ``bias``, ``sigma_m`` / ``sigma_deg`` (largest
standard deviation of position / rotation), ``iterations`` (per level, finest first),
``timings_ms``, ``second_view`` (``null`` when none was tried, else the alignment to the
previous keyframe: its ``candidate`` pose, ``rms``, ``inliers`` and whether it was ``used``) and
``second_view_skipped`` (not tried: the frame's deadline was too near).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from ..daemon.eventlog import EventLog
from ..geometry.rotations import matrix_to_quat
from ..tracking import Keyframe
from ..tracking.covariance import standard_deviations
from ..tracking.tracker import TrackResult

_MIB = 1024 * 1024


def pose_json(c2w: np.ndarray | None) -> dict[str, list[float]] | None:
    """``{"p": [x, y, z], "q": [qw, qx, qy, qz]}`` of a metric DRB c2w (3, 4), rounded (0.1 mm, 1e-6)."""
    if c2w is None:
        return None
    c2w = np.asarray(c2w, dtype=np.float64)
    q = matrix_to_quat(torch.from_numpy(c2w[:, :3])).numpy()
    return {"p": [round(float(v), 4) for v in c2w[:, 3]], "q": [round(float(v), 6) for v in q]}


class FrameTrace:
    """Appends trace lines to ``path`` (``None``: off) until it holds ``max_mb`` MiB."""

    def __init__(self, path: Path | None, max_mb: float, events: EventLog) -> None:
        self._events = events
        self._max_bytes = int(max_mb * _MIB)
        self._file: TextIO | None = None
        self._bytes = 0
        if path is not None:
            # Line-buffered: the lines before a crash or a kill are the ones a trace is read for.
            self._file = path.open("a", encoding="utf-8", buffering=1)
            self._bytes = path.stat().st_size

    @property
    def enabled(self) -> bool:
        return self._file is not None

    def frame(self, kind: str, out: TrackResult, sent: np.ndarray | None, keyframe: Keyframe,
              keyframe_age_us: int) -> None:
        """One line for the frame ``out`` (see the module docstring)."""
        if self._file is None:
            return
        a = out.alignment
        sigma_m, sigma_deg = _sigmas(out.covariance_camera)
        record: dict[str, Any] = {
            "t_us": int(out.t_us), "kind": kind, "ok": out.ok, "failures": list(out.failures),
            "realign_failures": list(out.realign_failures), "first_failures": list(out.first_failures), "realigned": out.realigned,
            "keyframe_rejected": out.keyframe_rejected, "bounded": out.bounded, "sent": pose_json(sent), "candidate": pose_json(out.candidate_c2w),
            "prediction": pose_json(out.prediction.c2w), "sources": [out.prediction.translation, out.prediction.rotation],
            "keyframe": pose_json(keyframe.c2w), "keyframe_rays": int(keyframe.rays),
            "keyframe_age_ms": round(keyframe_age_us * 1e-3, 1),
            "rms": round(float(a.rms), 5), "inliers": round(float(a.inlier_fraction), 4),
            "valid": round(float(a.valid_fraction), 4), "gain": round(float(a.exposure[0]), 4),
            "bias": round(float(a.exposure[1]), 4), "sigma_m": sigma_m, "sigma_deg": sigma_deg,
            "iterations": list(a.iterations), "timings_ms": {k: round(v * 1e3, 2) for k, v in out.timings_s.items()},
            "second_view": None if out.second_view is None else {
                "candidate": pose_json(out.second_view.c2w), "rms": round(float(out.second_view.rms), 5),
                "inliers": round(float(out.second_view.inlier_fraction), 4), "used": out.second_view_used},
            "second_view_skipped": out.second_view_skipped,
        }
        line = json.dumps(record, separators=(",", ":")) + "\n"
        if self._bytes + len(line) > self._max_bytes:
            self._events.event(logging.WARNING, "trace_full", bytes=self._bytes, max_mb=self._max_bytes / _MIB)
            self.close()
            return
        self._file.write(line)
        self._bytes += len(line)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _sigmas(covariance_camera: np.ndarray) -> tuple[float | None, float | None]:
    """Largest position (m) and rotation (deg) standard deviations, ``None`` when not finite."""
    if not np.all(np.isfinite(covariance_camera)):
        return None, None
    m, r = standard_deviations(covariance_camera)
    return round(m, 4), round(float(np.degrees(r)), 4)
