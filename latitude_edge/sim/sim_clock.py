"""The simulated world's clock: flight time tied 1:1 to the daemon's clock.

Two time bases, both integer microseconds:

- *daemon time*: the :class:`~latitude_edge.links.clock.Clock` of the daemon's ``[daemon]
  clock`` (``unix`` or ``monotonic``). Capture stamps, MAVLink ``usec`` and every arrival time
  the emulator records are on it, exactly as on a vehicle where camera driver, daemon and
  autopilot link share one clock.
- *flight time* (``sim_us``): microseconds since :meth:`SimClock.start`, the time base of the
  ground-truth :class:`~latitude_edge.sim.vehicle.Trajectory`. Before the start it reads 0 (the
  vehicle hovers at its first waypoint).

The two advance together with wall time; there is no time scaling.
"""

from __future__ import annotations

import threading

from ..links.clock import Clock


class SimClock:
    """Flight time on top of the daemon clock; :meth:`start` once, from any thread."""

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock = clock or Clock("unix")
        self._start_us: int | None = None
        self._lock = threading.Lock()

    def now_us(self) -> int:
        """Daemon time now."""
        return self.clock.now_us()

    def start(self, at_us: int | None = None) -> int:
        """Start flight time at daemon time ``at_us`` (default: now); returns that time."""
        with self._lock:
            if self._start_us is not None:
                raise RuntimeError("SimClock.start: the flight has already started")
            self._start_us = self.now_us() if at_us is None else int(at_us)
            return self._start_us

    @property
    def start_us(self) -> int | None:
        """Daemon time of the flight start, or ``None`` before it."""
        return self._start_us

    def sim_us(self, daemon_us: int | None = None) -> int:
        """Flight time at daemon time ``daemon_us`` (default: now); 0 before the start."""
        start = self._start_us
        if start is None:
            return 0
        return max(0, (self.now_us() if daemon_us is None else int(daemon_us)) - start)

    def daemon_us(self, sim_us: int) -> int:
        """Daemon time of flight time ``sim_us`` (the flight must have started)."""
        if self._start_us is None:
            raise RuntimeError("SimClock.daemon_us: the flight has not started")
        return self._start_us + int(sim_us)
