"""Autopilot samples for the motion model, handed over from the MAVLink I/O thread.

The daemon's MAVLink link calls :meth:`AutopilotFeed.on_mavlink_message` for every message
from the autopilot (on its I/O thread); ATTITUDE (body FRD -> NED 3-2-1 Euler angles, radians)
(and its ``yawspeed``, rad/s) and LOCAL_POSITION_NED (north, east, down metres and the velocity
``vx, vy, vz`` m/s) are queued, and the daemon thread moves
them into the :class:`~latitude_edge.tracking.MotionModel` with :meth:`drain` before it
predicts (the motion model is not thread-safe). Samples are stamped with their *arrival* time
on the daemon clock (the clock of the frames' capture stamps), microseconds: the autopilot's
``time_boot_ms`` would need a TIMESYNC offset estimate, and the serial or UDP latency (a few
milliseconds) is far below the motion model's ``tolerance_us``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from ..tracking import MotionModel

#: At most this many samples wait between two drains (older ones are dropped first): 270 s of
#: ATTITUDE at 50 Hz and LOCAL_POSITION_NED at 10 Hz. The pipeline drains at every frame and at
#: every refinement step, but parts of a global fix (tile loading, appearance warm-up) do not
#: report progress, and a sample lost from around the fix's frame loses the catch-up.
_CAPACITY = 16384


class AutopilotFeed:
    """A thread-safe hand-over queue of autopilot samples (see the module docstring)."""

    def __init__(self) -> None:
        self._queue: deque[tuple[str, int, tuple[float, ...]]] = deque(maxlen=_CAPACITY)

    def on_mavlink_message(self, kind: str, msg: Any, received_us: int) -> None:
        """Queue ``msg`` (a pymavlink message of type ``kind``) received at ``received_us``."""
        if kind == "ATTITUDE":
            self._queue.append((kind, int(received_us), (float(msg.roll), float(msg.pitch), float(msg.yaw), float(msg.yawspeed))))
        elif kind == "LOCAL_POSITION_NED":
            self._queue.append((kind, int(received_us), (float(msg.x), float(msg.y), float(msg.z),
                                                         float(msg.vx), float(msg.vy), float(msg.vz))))

    def drain(self, motion: MotionModel) -> int:
        """Move the queued samples into ``motion``; returns how many were taken (non-finite
        samples are skipped)."""
        taken = 0
        while self._queue:
            kind, t_us, values = self._queue.popleft()
            try:
                if kind == "ATTITUDE":
                    motion.add_attitude(t_us, *values[:3], yaw_rate=values[3])
                else:
                    motion.add_local_position(t_us, *values[:3], velocity=values[3:])
            except ValueError:
                continue
            taken += 1
        return taken
