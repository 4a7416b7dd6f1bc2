"""Autopilot samples for the motion model, handed over from the MAVLink I/O thread.

The daemon's MAVLink link calls :meth:`AutopilotFeed.on_mavlink_message` for every message
from the autopilot (on its I/O thread); ATTITUDE (body FRD -> NED 3-2-1 Euler angles, radians)
(and its ``yawspeed``, rad/s) and LOCAL_POSITION_NED (north, east, down metres and the velocity
``vx, vy, vz`` m/s) are queued, and the daemon thread moves
them into the :class:`~latitude_edge.tracking.MotionModel` with :meth:`drain` before it
predicts (the motion model is not thread-safe).

Time: samples are stamped on the daemon clock (the clock of the frames' capture stamps),
microseconds, from the autopilot's ``time_boot_ms`` plus an offset estimated from the arrivals
(:class:`BootClock`): the smallest ``arrival - time_boot`` seen, allowed to creep up by 100 ppm
(clock drift). Arrival times alone are not enough: when the daemon process stalls (a busy CPU,
a long torch call holding the interpreter) the datagrams queue up and are read in a burst with
nearly the same arrival time, which bends the increments and fakes resets. A ``time_boot_ms``
that steps back by more than a second (an autopilot reboot) restarts the estimate.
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


#: How fast the offset estimate may grow (the two clocks' relative drift), and the backward
#: step of ``time_boot_ms`` that counts as a reboot.
_DRIFT = 100e-6
_REBOOT_US = 1_000_000


class BootClock:
    """Maps the autopilot's boot time to the daemon clock (see the module docstring)."""

    def __init__(self) -> None:
        self._offset_us: float | None = None
        self._last_boot_us = 0

    def stamp(self, time_boot_ms: int, received_us: int) -> int:
        """The daemon-clock time (us) of a sample stamped ``time_boot_ms`` that arrived at ``received_us``."""
        boot_us = int(time_boot_ms) * 1000
        candidate = float(received_us - boot_us)
        if self._offset_us is None or boot_us < self._last_boot_us - _REBOOT_US:
            self._offset_us = candidate
        else:
            self._offset_us = min(self._offset_us + _DRIFT * max(boot_us - self._last_boot_us, 0), candidate)
        self._last_boot_us = boot_us
        return round(boot_us + self._offset_us)


class AutopilotFeed:
    """A thread-safe hand-over queue of autopilot samples (see the module docstring)."""

    def __init__(self) -> None:
        self._queue: deque[tuple[str, int, tuple[float, ...]]] = deque(maxlen=_CAPACITY)
        self._clock = BootClock()  # used on the I/O thread only

    def on_mavlink_message(self, kind: str, msg: Any, received_us: int) -> None:
        """Queue ``msg`` (a pymavlink message of type ``kind``) received at ``received_us``."""
        if kind == "ATTITUDE":
            values = (float(msg.roll), float(msg.pitch), float(msg.yaw), float(msg.yawspeed))
        elif kind == "LOCAL_POSITION_NED":
            values = (float(msg.x), float(msg.y), float(msg.z), float(msg.vx), float(msg.vy), float(msg.vz))
        else:
            return
        self._queue.append((kind, self._clock.stamp(msg.time_boot_ms, int(received_us)), values))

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
