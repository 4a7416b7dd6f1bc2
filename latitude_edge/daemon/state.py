"""The daemon's state machine: ACQUIRING -> TRACKING -> LOST -> ACQUIRING.

- ACQUIRING: no fix. Results are gated without the motion check; the first that passes is
  sent and the state becomes TRACKING. If something was sent before (we are re-acquiring) and
  the fix lies beyond the motion bound from the last *sent* pose, ``reset_counter`` is
  incremented (mod 256): the map-frame estimate jumped. Otherwise it stays unchanged, and it
  never changes merely because tracking was lost.
- TRACKING: every passing result is sent. A ``FixKind.GLOBAL`` result (the localiser dropped
  its track and made a new fix) is a re-acquisition: gated without the motion check, and
  ``reset_counter`` is incremented as above when it lies beyond the motion bound from the last
  sent pose. ``lost_after`` consecutive failures (gate failures or no result), or
  ``frame_timeout_s`` without a frame, make it LOST. The frame timeout counts from the moment
  the last result came back from the localiser (``now_usec`` of :meth:`Tracker.on_result`),
  not from that frame's capture time: time spent inside ``Localiser.process`` (a global fix
  can take 20 s on the edge computer) is not "no frame". Stale poses are the sender's
  business (``[mavlink] max_pose_age_ms``).
- LOST: nothing is sent; the caller resets the localiser. The next frame starts ACQUIRING.

Pure logic: no I/O, no clocks (the caller passes times: capture stamps and the daemon clock,
both in microseconds on the daemon clock).
"""

from __future__ import annotations

import enum

from ..config import GateSection
from .localiser import FixKind, LocalisationResult
from .quality import PoseStamp, Verdict, check, motion_bound, pose_distance


class State(enum.Enum):
    """Daemon states (their ``value`` is what status and logs show)."""

    ACQUIRING = "ACQUIRING"
    TRACKING = "TRACKING"
    LOST = "LOST"


NO_RESULT = Verdict(False, "no_result", "the localiser returned no estimate")


class Tracker:
    """Feeds gate verdicts through the state machine and keeps ``reset_counter``."""

    def __init__(self, gate: GateSection) -> None:
        self._gate = gate
        self.state = State.ACQUIRING
        self.reset_counter = 0
        self.failures = 0
        self._last_accepted: PoseStamp | None = None
        self._last_sent: PoseStamp | None = None
        self._last_result_us: int | None = None

    def begin_frame(self) -> None:
        """A frame is about to be processed: LOST moves on to ACQUIRING."""
        if self.state is State.LOST:
            self.state = State.ACQUIRING

    def on_result(self, usec: int, result: LocalisationResult | None, now_usec: int) -> Verdict:
        """Judge the result for the frame captured at ``usec``, handed back by the localiser at
        daemon time ``now_usec``; returns the verdict (send iff ok).

        After a failed verdict check :attr:`state`: LOST means the localiser must be reset.
        """
        self._last_result_us = now_usec
        tracking = self.state is State.TRACKING
        # Only a track continues the accepted pose (motion-gated); a GLOBAL fix is a (re-)acquisition.
        continuous = tracking and result is not None and result.kind is FixKind.TRACK
        verdict = NO_RESULT if result is None else check(result, usec, self._gate, self._last_accepted if continuous else None)
        if not verdict.ok:
            if tracking:
                self.failures += 1
                if self.failures >= self._gate.lost_after:
                    self._lose()
            return verdict
        if not continuous and self._last_sent is not None:
            dist, ang = pose_distance(result.c2w, self._last_sent.c2w)
            max_m, max_deg = motion_bound(self._gate, (usec - self._last_sent.usec) * 1e-6)
            if dist > max_m or ang > max_deg:
                self.reset_counter = (self.reset_counter + 1) % 256
        self.state = State.TRACKING
        self.failures = 0
        self._last_accepted = PoseStamp(usec, result.c2w)
        return verdict

    def mark_sent(self, usec: int, result: LocalisationResult) -> None:
        """Record the pose that actually reached the autopilot (the reference for resets)."""
        self._last_sent = PoseStamp(usec, result.c2w)

    def on_idle(self, now_usec: int) -> bool:
        """Check the frame timeout at daemon time ``now_usec``: TRACKING and no result for more
        than ``frame_timeout_s`` since the last :meth:`on_result`. Returns True when this call
        made the state LOST."""
        if self.state is State.TRACKING and self._last_result_us is not None:
            if now_usec - self._last_result_us > self._gate.frame_timeout_s * 1e6:
                self._lose()
                return True
        return False

    def _lose(self) -> None:
        self.state = State.LOST
        self.failures = 0
        self._last_accepted = None
