"""Causal smoothing of the tracked camera positions with the autopilot's delta odometry.

Each tracked position is one frame aligned to a keyframe of a blurry map; its error changes
from keyframe to keyframe, over seconds, and frame to frame by a few centimetres. The
autopilot's increments over a second or two (its velocity, dominated by the flow sensor) are
better than that, so the sent position is a complementary filter of the two: the previous
smoothed position carried to the frame by the increments (:meth:`MotionModel.carry`), moved
towards the frame's position by ``1 - exp(-dt / time_constant_s)``. It adds no latency (the
frame's own time). On a demo flight's trace (s8-smooth2, re-smoothed offline) the fits' 0.216 m
mean error became 0.193 m at 1.0 s, 0.200 m at 1.5 s and 0.241 m at 3 s: the increments carry
2-4 cm of white noise a frame, so over longer spans their drift wins.

What it never does: smooth across a gap (``max_gap_s``, a failed frame or a relock), without the
increments (the frame's position is sent as it is), or pull a position further than
``max_innovation_m`` from the frame's (the filter restarts there: a realigned track, a
keyframe that moved the fit, anything the increments did not see). The rotation is always the
frame's. The tracker's own state (its prediction, gates and keyframes) stays on the frames'
positions: only what is sent is smoothed.

Frames and units: poses are metric DRB c2w (3, 4); times are microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: ``carry(t_from, c2w, t_to)``: a pose carried between two times by the autopilot's increments, or ``None``.
Carry = Callable[[int, np.ndarray, int], "np.ndarray | None"]


@dataclass(frozen=True)
class SmoothingConfig:
    """``time_constant_s``: the filter's time constant (0: off, every position sent as tracked);
    ``max_gap_s``: the longest time between two smoothed frames; ``max_innovation_m``: the
    largest distance between a frame's position and the carried smoothed one."""

    time_constant_s: float = 0.0
    max_gap_s: float = 0.5
    max_innovation_m: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.time_constant_s, (int, float)) and not isinstance(self.time_constant_s, bool)
                and math.isfinite(self.time_constant_s) and self.time_constant_s >= 0):
            raise ValueError(f"smoothing.time_constant_s: expected a non-negative number of seconds, got {self.time_constant_s!r}")
        for name in ("max_gap_s", "max_innovation_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"smoothing.{name}: expected a positive number, got {v!r}")

    @property
    def enabled(self) -> bool:
        return self.time_constant_s > 0


class PositionSmoother:
    """The filter of the module docstring; :meth:`reset` whenever the track restarts."""

    def __init__(self, config: SmoothingConfig = SmoothingConfig()) -> None:
        self.config = config
        self._last: tuple[int, np.ndarray] | None = None  # (t_us, smoothed c2w) of the last frame

    def reset(self) -> None:
        """Forget the filter's state: the next frame's position is sent as it is."""
        self._last = None

    def update(self, t_us: int, c2w: np.ndarray, carry: Carry) -> tuple[np.ndarray, bool]:
        """The pose to send for the frame tracked at ``c2w`` (3, 4) at ``t_us``, and whether it
        was smoothed (``False``: the frame's own pose, the filter restarted from it)."""
        pose = np.asarray(c2w, dtype=np.float64)
        out, smoothed = pose, False
        cfg = self.config
        if cfg.enabled and self._last is not None and 0 < t_us - self._last[0] <= cfg.max_gap_s * 1e6:
            t_last, last = self._last
            carried = carry(t_last, last, t_us)
            if carried is not None:
                innovation = pose[:, 3] - carried[:, 3]
                if np.linalg.norm(innovation) <= cfg.max_innovation_m:
                    gain = 1.0 - math.exp(-(t_us - t_last) * 1e-6 / cfg.time_constant_s)
                    out = pose.copy()
                    out[:, 3] = carried[:, 3] + gain * innovation
                    smoothed = True
        self._last = (int(t_us), out) if cfg.enabled else None
        return out, smoothed
