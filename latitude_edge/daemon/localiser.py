"""The contract between the daemon and a localisation pipeline.

The daemon hands each accepted camera frame to a :class:`Localiser` and turns what comes back
into autopilot messages. The real pipeline (ONNX prior + tile/cell selection + TDLF refinement)
implements this protocol; ``[localiser] factory`` in the config names the function that builds
it: ``factory(config: DaemonConfig) -> Localiser``.

Frames: the map is metric DRB (x down, y right, z back); ``c2w`` is 3x4 ``[R | t]`` with camera
axes x right, y up, z back (:mod:`latitude_edge.camera`). Time in microseconds.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..camera import PinholeCamera


@dataclass(frozen=True)
class Frame:
    """A decoded, validated, undistorted camera frame.

    ``image`` (H, W, 3) uint8 RGB, undistorted; ``camera`` the ideal pinhole camera of that
    image (no distortion); ``capture_usec`` the exposure time on the daemon clock; ``seq`` the
    publisher's counter (or -1 when the source has none); ``source`` the Zenoh key.
    """

    image: np.ndarray
    camera: PinholeCamera
    capture_usec: int
    seq: int
    source: str


class FixKind(enum.Enum):
    """How a result was obtained: a global fix from the prior, or a track from the last pose."""

    GLOBAL = "global"
    TRACK = "track"


@dataclass(frozen=True)
class LocalisationResult:
    """A pose estimate for one :class:`Frame`.

    ``c2w`` (3, 4) metric DRB. ``covariance`` (6, 6) of ``(dp, dw)``: the camera position error
    in DRB metres and the rotation error as a DRB-axis rotation vector in radians
    (``R_true = exp(dw) @ R``); ``None`` if unknown. ``residual``: the final photometric residual
    (mean squared error of [0, 1] RGB over the sampled pixels). ``prior_c2w``: the regressor
    prior (3, 4) the refinement started from, for the agreement check, or ``None``.
    ``timing_ms``: stage name -> milliseconds.
    """

    c2w: np.ndarray
    covariance: np.ndarray | None
    residual: float
    kind: FixKind
    prior_c2w: np.ndarray | None = None
    timing_ms: Mapping[str, float] = field(default_factory=dict)


class Watchdog:
    """Progress marker for the pipeline: :meth:`kick` when work advances, :meth:`alive` to ask."""

    def __init__(self, timeout_s: float) -> None:
        self._timeout_s = timeout_s
        self._last = time.monotonic()

    def kick(self) -> None:
        """Record progress now."""
        self._last = time.monotonic()

    def alive(self) -> bool:
        """Whether there was progress within the timeout."""
        return time.monotonic() - self._last <= self._timeout_s


@dataclass(frozen=True)
class ProcessControl:
    """Handed to :meth:`Localiser.process`: long work polls ``cancelled`` and calls
    ``progress()`` between steps (at least every 100 ms), so shutdown is quick and the autopilot
    heartbeat keeps going only while the pipeline really advances. ``now_us`` (the daemon clock,
    microseconds) and ``max_pose_age_ms`` (a pose older than that at send time is dropped) tell
    it how long a frame's result may still take (:meth:`time_left_s`); without them, no limit."""

    stop: threading.Event
    watchdog: Watchdog
    now_us: Callable[[], int] | None = None
    max_pose_age_ms: float | None = None

    def time_left_s(self, capture_usec: int) -> float | None:
        """Seconds until a pose of the frame captured at ``capture_usec`` would be too old to
        send (negative: already is); ``None`` when the control has no clock or no limit."""
        if self.now_us is None or self.max_pose_age_ms is None:
            return None
        return (self.max_pose_age_ms * 1e3 - (self.now_us() - capture_usec)) * 1e-6

    @property
    def cancelled(self) -> bool:
        """True once the daemon is shutting down; return ``None`` soon."""
        return self.stop.is_set()

    def progress(self) -> None:
        """Tell the watchdog the pipeline is advancing."""
        self.watchdog.kick()


@runtime_checkable
class Localiser(Protocol):
    """What the daemon needs from a pipeline."""

    def process(self, frame: Frame, control: ProcessControl) -> LocalisationResult | None:
        """Localise ``frame``; ``None`` when no estimate could be made (counted, nothing sent)."""

    def reset(self) -> None:
        """Forget the track: the next :meth:`process` must make a global fix (called on LOST)."""
