"""Spotting an autopilot reboot from its boot clock, however short the reboot.

A reboot longer than ``[mavlink] link_timeout_s`` shows as a lost link (no HEARTBEAT), and the
link re-sends SET_GPS_GLOBAL_ORIGIN when it reopens. A shorter one does not: heartbeats resume
before the timeout, and the rebooted autopilot, which has forgotten its EKF origin, fuses
nothing. HEARTBEAT carries no boot time, and its packet sequence number wraps every 256
messages, so neither tells a reboot apart from a gap.

The signal used instead: ``time_boot_ms``, milliseconds since the autopilot booted, which both
autopilots put in the messages they stream to a companion: ATTITUDE (ArduPilot's ``SRn_EXTRA1``
stream, PX4's onboard mode at 100 Hz), LOCAL_POSITION_NED (``SRn_POSITION``; PX4 onboard
30 Hz) and SYSTEM_TIME (``SRn_EXTRA3``; PX4 1 Hz). A reboot restarts that count, so it goes
backwards. Only a step back larger than ``tolerance_ms`` counts: messages of different types
are stamped at slightly different moments and UDP may reorder them. A link stall that delivers
old messages late never looks like a reboot (their boot times still increase). Missed: a
reboot of an autopilot that had been up for less than the new boot takes (a few seconds).

Pure logic; the caller feeds the ``time_boot_ms`` of the autopilot component's messages.
"""

from __future__ import annotations


class BootClockWatch:
    """Watches one component's ``time_boot_ms`` (milliseconds) for a step backwards."""

    def __init__(self, tolerance_ms: int = 1000) -> None:
        if tolerance_ms < 0:
            raise ValueError(f"tolerance_ms: expected >= 0, got {tolerance_ms}")
        self._tolerance_ms = tolerance_ms
        self.last_ms: int | None = None

    def observe(self, time_boot_ms: int) -> bool:
        """Feed one message's boot time; True when it went back by more than the tolerance
        (a reboot). The newest value becomes the reference either way."""
        previous, self.last_ms = self.last_ms, int(time_boot_ms)
        return previous is not None and self.last_ms < previous - self._tolerance_ms

    def forget(self) -> None:
        """Drop the reference (a new connection: the next value starts afresh)."""
        self.last_ms = None
