"""One finished trial, as written to the report's JSON (enough to recompute every table).

Poses are metric DRB c2w (3, 4) ``[R | t]`` (camera x right, y up, z back) as nested lists;
errors are the Euclidean distance of camera centres (metres) and the geodesic rotation angle
(degrees) from :func:`latitude_edge.refine.pose_errors`; times are seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .plan import TrialSpec


@dataclass(frozen=True)
class ErrorCurve:
    """Per-step photometric loss (``losses[k]`` at step k, before its update) and the pose
    errors after ``pose_steps`` (step -1 = the initial pose): metres and degrees."""

    losses: list[float] = field(default_factory=list)
    pose_steps: list[int] = field(default_factory=list)
    translation_m: list[float] = field(default_factory=list)
    rotation_deg: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class TrialRecord:
    """A trial's spec and outcome.

    ``c2w_true`` / ``c2w_initial`` / ``c2w_final``: (3, 4) metric DRB as nested lists.
    ``initial_*`` / ``final_*``: errors from the truth (m, deg). ``seconds``: wall time of the
    refinement (of the prior's ``predict`` for the regressor row). ``steps``, ``stop_reason``,
    ``initial_residual`` / ``final_residual`` (photometric MSE) come from the refinement
    (0, ``"prior"`` and ``None`` for the regressor row). ``notes``: fallbacks and remarks.
    """

    spec: TrialSpec
    c2w_true: list[list[float]]
    c2w_initial: list[list[float]]
    c2w_final: list[list[float]]
    initial_translation_m: float
    initial_rotation_deg: float
    final_translation_m: float
    final_rotation_deg: float
    seconds: float
    steps: int
    stop_reason: str
    initial_residual: float | None
    final_residual: float | None
    notes: list[str] = field(default_factory=list)
    curve: ErrorCurve = field(default_factory=ErrorCurve)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: the spec's keys, then the outcome's (``curve`` as an object)."""
        out = self.spec.to_dict()
        for f in dataclasses.fields(self):
            if f.name != "spec":
                out[f.name] = getattr(self, f.name)
        out["curve"] = dataclasses.asdict(self.curve)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str) -> "TrialRecord":
        """Inverse of :meth:`to_dict`; errors name ``where`` (file and entry) and the key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        spec_keys = [f.name for f in dataclasses.fields(TrialSpec)]
        own_keys = [f.name for f in dataclasses.fields(cls) if f.name != "spec"]
        missing = [k for k in spec_keys + own_keys if k not in d]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        for key in ("c2w_true", "c2w_initial", "c2w_final"):
            a = np.asarray(d[key], dtype=object)
            if a.shape != (3, 4):
                raise ValueError(f"{where}.{key}: expected a 3x4 nested list, got shape {a.shape}")
        curve = d["curve"]
        curve_keys = [f.name for f in dataclasses.fields(ErrorCurve)]
        if not isinstance(curve, dict) or any(k not in curve for k in curve_keys):
            raise ValueError(f"{where}.curve: expected an object with keys {curve_keys}")
        try:
            spec = TrialSpec(**{k: d[k] for k in spec_keys})
            return cls(spec=spec, **{k: d[k] for k in own_keys if k != "curve"},
                       curve=ErrorCurve(**{k: list(curve[k]) for k in curve_keys}))
        except TypeError as e:
            raise ValueError(f"{where}: {e}") from None
