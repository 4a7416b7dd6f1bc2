"""The daemon's clock: capture stamps, MAVLink ``usec`` and TIMESYNC ``tc1`` all use it.

``unix`` is CLOCK_REALTIME (what ROS ``header.stamp`` uses; keep NTP slewing, never stepping,
once the vehicle is armed); ``monotonic`` is CLOCK_MONOTONIC (time since boot, never steps).
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Clock:
    """A named clock; :meth:`now_ns` / :meth:`now_us` read it (integers)."""

    name: str = "unix"

    def __post_init__(self) -> None:
        if self.name not in ("unix", "monotonic"):
            raise ValueError(f"clock: expected 'unix' or 'monotonic', got {self.name!r}")

    def now_ns(self) -> int:
        """Nanoseconds on this clock."""
        return time.time_ns() if self.name == "unix" else time.monotonic_ns()

    def now_us(self) -> int:
        """Microseconds on this clock."""
        return self.now_ns() // 1000
