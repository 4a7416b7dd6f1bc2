"""The real :class:`~latitude_edge.daemon.localiser.Localiser`: global fixes, then tracking.

Per frame (:meth:`PipelineLocaliser.process`, on the daemon thread):

- *No track* (start, after :meth:`reset`, or after ``failures_before_relocalise`` tracking
  failures in a row): regressor prior (onnxruntime) -> :func:`.global_fix.global_fix` (tiles,
  TDLF refinement, keyframe, covariance). After a track that had verified poses was dropped,
  its last verified pose carried to the frame by the autopilot's delta odometry replaces the
  regressor as the refinement's start (``prior_c2w``, counter ``fix_from_odometry``) for
  ``anchor_max_age_s``: it is metres off where a regressor is tens, and on a blurry map a
  refinement started at the wrong place can settle there with residuals that pass every gate.
  With a launch point configured (``launch``), it is the start of the first fix instead of the
  regressor (counter ``fix_from_launch``), until a fix was made. Without either, once a fix was
  made, the autopilot's own absolute pose (ATTITUDE + LOCAL_POSITION_NED: it fuses our poses,
  with the map's geo-reference as its origin, so its frame is the map's up to its dead
  reckoning) is the start (counter ``fix_from_autopilot``): e.g. when the autopilot's estimate
  was reset across the gap, so no increment carries the anchor. The regressor comes last. A fix that fails its own checks or the daemon's gate
  (:func:`latitude_edge.daemon.quality.check` without the motion check, so the track never
  starts from a fix the daemon would refuse) gives ``None``; otherwise the tracker starts at
  it and the result is ``FixKind.GLOBAL`` with ``prior_c2w`` = the regressor's pose. A fix
  takes seconds to tens of seconds, so its pose is for an old frame (the daemon refuses to
  send it as too old).
- *Catching up* (the first frame after a fix, when the motion model's prediction for it lies
  beyond the tracker's keyframe-renewal distance from the fix's pose): the fix's pose is
  carried to the new frame by the autopilot's delta odometry (:meth:`Tracker.predict`), a
  keyframe is rendered there on the daemon thread (the frame as guide, polled) and the frame is
  aligned to it from a grid of starts (:meth:`Tracker.relocate`). A pose that passes the
  tracker's gate is ``FixKind.TRACK`` for that frame (verified on it, never the propagated pose
  itself), and tracking goes on from it; a failure counts as a tracking failure (the next frame
  tries again, from the same fix, until ``failures_before_relocalise``). An accepted catch-up
  asks at once for a keyframe at its verified pose (the one it aligned to was rendered at the
  prediction, metres off), rendered on the worker like every renewal. Without the
  autopilot's position increments over the gap there is no catching up (``no_odometry``): a
  keyframe rendered at a held pose far from the vehicle can still match the frame about as well
  as a right one on a blurry map. During the fix the autopilot samples keep flowing into the
  motion model (drained at every refinement step).
- *Relocking* (after ``failures_before_relocalise`` tracking failures in a row, once the track
  has a verified pose): the next frame is caught up as above from the oldest verified pose of
  the tracker's odometry window (:meth:`Tracker.rewind`: the last ones may have slid) instead
  of dropping the track (counter ``relocked``, event ``track_relock``); a failed relock
  tries again on the next frame, ``relock_attempts`` times in a row, then the track is dropped.
  When the autopilot's estimate was reset since the last verified pose (e.g. when it first fuses
  our pose), so no increment spans the gap, a relock starts from the constant-velocity
  prediction within ``_RELOCK_COAST_US`` of that pose; otherwise, without increments, the track
  is dropped at once.
  A lost keyframe (renewal late, view left behind) costs a keyframe render this way, not a
  global fix of tens of seconds; the pose is verified on the frame as every tracked one.
- *Tracking*: motion-model prediction (constant velocity, refined by the autopilot's ATTITUDE /
  LOCAL_POSITION_NED when :meth:`on_mavlink_message` is fed) -> :meth:`Tracker.track` against
  the current keyframe (a frame realigned from the odometry, ``TrackResult.realigned``, is
  counted as ``realigned``; its renewal replaces a queued one, while a render under way is
  left to finish: cancelling it showed no gain in the demo flights and leaves no renewal
  finished while realignments come often; a bounded alignment, ``TrackResult.bounded``, as
  ``bounded``; the second view is skipped, counted as ``second_views_skipped``, when it would
  end less than ``_SEND_MARGIN_S`` before the frame's pose gets too old to send,
  :meth:`ProcessControl.time_left_s`)
  -> ``FixKind.TRACK`` with the tracker's Hessian covariance and
  ``residual`` = the alignment's mean squared luma residual; ``prior_c2w`` is ``None``; its
  position smoothed with the autopilot's increments when ``smoothing`` is on
  (:mod:`~latitude_edge.tracking.smoothing`: restarted at a relocated or realigned frame and
  when the track is dropped). A failed frame gives ``None``. Every tracked, caught-up or failed
  frame is a line of the per-frame trace when ``trace`` is on (:mod:`.trace`). Keyframe
  renewal is out of line: the tracker's request is rendered for the
  :class:`~.keyframes.KeyframeWorker` thread (by the render process) and installed at the start of a later frame. It is
  rendered where the request says: the requesting frame's verified pose carried one renewal lag
  ahead by the autopilot's increments, with that frame reprojected there as the guide that picks
  its pixels (:mod:`latitude_edge.tracking.tracker`, "leading the renewals").

The daemon decides resets: a GLOBAL result is a re-acquisition, whether the daemon is
ACQUIRING again or still TRACKING (its ``lost_after`` above ``failures_before_relocalise``); it
skips the motion gate and, when it lies beyond the motion bound from the last sent pose,
increments ``reset_counter``.

Frames: poses are metric DRB c2w (3, 4); covariances (6, 6) of ``(dp, dw)`` in DRB axes
(metres, radians); times in microseconds (the frames' capture stamps). A frame not newer than
the last one processed gives ``None`` (a pose is never made for an old frame, nor reused with
a new stamp). Thread budget: torch and onnxruntime one intra-op thread each (``torch_threads``,
``prior_threads``); the prior and the refinement run one after the other on the daemon thread
(while no track exists the worker is idle), and while tracking the daemon thread runs the numpy
aligner and the worker thread has keyframes rendered with torch, by the child render process
(:mod:`.render_process`, ``keyframe_render_process``: on the thread itself a render held the
interpreter lock between its torch calls and doubled the alignment's time) or on the thread.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
import torch

from ..camera import PinholeCamera
from ..config import GateSection
from ..daemon.eventlog import EventLog
from ..daemon.localiser import FixKind, Frame, LocalisationResult, ProcessControl
from ..daemon.quality import check
from ..maps.tile_pack import TilePackError
from ..prior import PriorEstimate, prepare_image
from ..tracking import Keyframe, MotionModel, Pyramid, Tracker, gravity_prior
from ..tracking.motion_model import SOURCE_HOLD, SOURCE_POSITION, Prediction
from ..tracking.smoothing import PositionSmoother
from ..tracking.tracker import TrackResult, pose_difference
from .autopilot import AutopilotFeed
from .global_fix import FixRejected, GlobalFix, global_fix
from .keyframes import TIMING_WINDOW, Cancelled, KeyframeWorker, RenderJob, field_pixels, render_keyframe_polled
from .map_view import MapView
from .options import PipelineOptions
from .render_budget import RenderBudget
from .render_process import RenderProcess, RenderProcessError, RenderServerSettings
from .trace import FrameTrace


#: How long after the last verified pose a relock may start from the constant-velocity
#: prediction when the autopilot's increments do not cover the gap (e.g. across the reset of its
#: estimate when it first fuses our pose): about a second of steady flight extrapolates to well
#: inside the relocation's search radius.
_RELOCK_COAST_US = 1_500_000
#: What the localiser and the daemon still do with a tracked frame before its age is checked at send time
#: (smoothing, trace, body pose, floors: 2-4 ms in the demo flights), with room for a slow spell.
_SEND_MARGIN_S = 0.02


class PriorSource(Protocol):
    """What gives the pose prior of a frame (:class:`latitude_edge.prior.PosePrior`)."""

    def predict(self, rgb: np.ndarray) -> PriorEstimate:
        """Prior pose for an RGB frame (H, W, 3)."""


def _summary_ms(seconds: list[float]) -> dict[str, float | int]:
    """``{n, mean, p95, max}`` in milliseconds of ``seconds`` (``{n: 0}`` when empty)."""
    if not seconds:
        return {"n": 0}
    ms = 1e3 * np.asarray(seconds)
    return {"n": len(ms), "mean": round(float(ms.mean()), 1), "p95": round(float(np.percentile(ms, 95)), 1),
            "max": round(float(ms.max()), 1)}


def _poller(control: ProcessControl) -> Callable[[], None]:
    """``poll()`` for long work: raises :class:`Cancelled` once the daemon stops, else reports progress."""

    def poll() -> None:
        if control.cancelled:
            raise Cancelled
        control.progress()
    return poll


class PipelineLocaliser:
    """Prior + global TDLF fix + tracking (see the module docstring).

    ``view`` gives tiles and renderers, ``prior`` the regressor; ``gate`` is the daemon's
    ``[gate]`` (a fix must pass it to start a track); ``motion`` the motion model every track
    shares (it keeps autopilot samples across tracks); ``events`` where failures are logged.
    """

    def __init__(self, options: PipelineOptions, view: MapView, prior: PriorSource, gate: GateSection,
                 motion: MotionModel, events: EventLog | None = None, launch: PriorSource | None = None) -> None:
        if options.tracker.renew_inline:
            raise ValueError("tracker.renew_inline: expected false (keyframes are renewed on the worker thread)")
        self.options, self.view, self.prior, self.gate, self.motion = options, view, prior, gate, motion
        self._launch = launch  # the first fix's prior, until a fix was made
        self._fixed = False  # a global fix was made (the autopilot has our poses since)
        self._events = events or EventLog()
        self._feed = AutopilotFeed()
        self._render_process = RenderProcess(RenderServerSettings(
            options.map_dir, options.tile_cache_bytes, options.max_footprint_m, view.keyframe_samples,
            options.torch_threads)) if options.keyframe_render_process else None
        process = self._render_process  # its CPU time counts as the worker's
        self._worker = KeyframeWorker(options.torch_threads, time.thread_time if process is None
                                      else lambda: time.thread_time() + process.cpu_s)
        self._generation = self._worker.cancel()
        self._tracker: Tracker | None = None
        self._smoother = PositionSmoother(options.smoothing)
        self._budget = RenderBudget(options.keyframe_render_budget_ms, options.tracker.keyframe.patches,
                                    min(options.keyframe_min_patches, options.tracker.keyframe.patches))
        self._trace = FrameTrace(*(options.trace or (None, 0.0)), self._events)
        # Capture times of the frames that asked for the keyframe in use and the one it replaced (the trace's ages).
        self._keyframe_from_us = self._replaced_from_us = 0
        self._fix: GlobalFix | None = None
        self._fresh_fix = False  # the next frame is the first after a global fix
        self._relocking = False  # the next frame is relocated (a relock: see _can_relock)
        self._relocks_left = options.relock_attempts
        self._resets_when_verified = 0  # the motion model's autopilot reset count at the last verified pose
        self._verified = False  # the current track has a pose verified by tracking (not just its fix)
        self._anchor: tuple[int, np.ndarray] | None = None  # the last verified pose of a dropped track
        self._renewal_requested_us = 0  # capture time of the frame that asked for the pending keyframe
        self._renewal_lags_s: deque[float] = deque(maxlen=TIMING_WINDOW)  # request -> install, capture-time seconds
        self._failures = 0
        self._last_usec = -1
        self._counters: Counter[str] = Counter()
        self._counters_lock = threading.Lock()  # status() may be called from another thread
        self._last_failure: str | None = None

    # -- the Localiser contract ---------------------------------------------------------------

    def process(self, frame: Frame, control: ProcessControl) -> LocalisationResult | None:
        """Localise ``frame`` (see the module docstring); raises ``TilePackError`` when a tile
        it needs cannot be loaded (the daemon counts it and skips the frame)."""
        t0 = time.perf_counter()
        if frame.capture_usec <= self._last_usec:
            self._fail("stale_frame", f"capture time {frame.capture_usec} us is not after the last frame's {self._last_usec} us")
            return None
        self._last_usec = frame.capture_usec
        self._feed.drain(self.motion)
        if self._tracker is not None:
            self._install_keyframe(frame.capture_usec)
        if self._tracker is not None and self._tracker.camera != frame.camera:
            self._drop("the camera intrinsics changed")
        if self._tracker is not None and (self._relocking or (self._fresh_fix and self._moved_since_fix(frame.capture_usec))):
            return self._catch_up(frame, control, t0)
        self._fresh_fix = False
        if self._tracker is not None:
            left = control.time_left_s(frame.capture_usec)  # read beside perf_counter: the two clocks meet here
            return self._track(frame, t0, None if left is None else time.perf_counter() + left - _SEND_MARGIN_S)
        return self._acquire(frame, control, t0)

    def reset(self) -> None:
        """Forget the track: the next frame gets a global fix."""
        self._drop("reset by the daemon")

    # -- extras -------------------------------------------------------------------------------

    def on_mavlink_message(self, kind: str, msg: Any, received_us: int) -> None:
        """Autopilot message hook (called on the MAVLink I/O thread; see :mod:`.autopilot`)."""
        if self.options.use_autopilot:
            self._feed.on_mavlink_message(kind, msg, received_us)

    @property
    def tracking(self) -> bool:
        """Whether a track exists (the next frame is tracked, not globally localised)."""
        return self._tracker is not None

    def wait_for_keyframe(self, timeout_s: float) -> bool:
        """Block until the keyframe worker is idle (tests, benchmarks); False on timeout."""
        return self._worker.wait_idle(timeout_s)

    def status(self) -> dict[str, Any]:
        """JSON-ready state: ``tracking``, consecutive ``failures``, the capture time of the last
        frame processed (``last_frame_usec``), ``keyframes`` (over the last renewals: the
        ``renewal_lag_ms`` from the requesting frame's capture to the frame that installed the
        keyframe, and the worker's ``render_ms`` wall clock and ``render_cpu_ms`` thread CPU, each
        ``{n, mean, p95, max}``; ``patches``: the next render's, :mod:`.render_budget`),
        ``counters``, ``last_failure`` and the tile cache (``tiles``)."""
        timings = self._worker.timings()
        with self._counters_lock:
            lags = list(self._renewal_lags_s)
        keyframes = {"renewal_lag_ms": _summary_ms(lags), "render_ms": _summary_ms([t[0] for t in timings]),
                     "render_cpu_ms": _summary_ms([t[1] for t in timings]), "patches": self._budget.patches()}
        return {"tracking": self.tracking, "failures": self._failures, "last_frame_usec": self._last_usec,
                "keyframes": keyframes, "counters": self._counters_copy(),
                "last_failure": self._last_failure, "tiles": self.view.store.stats().to_dict()}

    def close(self) -> None:
        """Stop the keyframe worker and its render process, close the trace."""
        self._worker.close()
        if self._render_process is not None:
            self._render_process.close()
        self._trace.close()

    # -- internals ----------------------------------------------------------------------------

    def _count(self, key: str) -> None:
        with self._counters_lock:
            self._counters[key] += 1

    def _counters_copy(self) -> dict[str, int]:
        with self._counters_lock:
            return dict(self._counters)

    def _fail(self, reason: str, detail: str) -> None:
        self._count("failed_" + reason)
        self._last_failure = f"{reason}: {detail}"
        self._events.event(logging.INFO, "localiser_failed", reason=reason, detail=detail, tracking=self.tracking)

    def _drop(self, why: str) -> None:
        if self._tracker is not None:
            self._events.event(logging.INFO, "track_dropped", reason=why)
            if self._verified and self._tracker.motion.last is not None:
                self._anchor = self._tracker.motion.last
        self._generation = self._worker.cancel()
        self._tracker = None
        self._smoother.reset()
        self._fix = None
        self._fresh_fix = False
        self._relocking = False
        self._relocks_left = self.options.relock_attempts
        self._verified = False
        self._failures = 0

    def _install_keyframe(self, now_us: int) -> None:
        """Install the worker's keyframe, if one is ready (``now_us``: the frame's capture time,
        for the renewal lag). A tile error drops the track and is raised (the daemon counts it);
        another render error is logged and the tracker may ask again."""
        try:
            keyframe = self._worker.take(self._generation)
        except TilePackError:
            self._count("keyframe_tile_errors")
            self._drop("a tile for the next keyframe cannot be loaded")
            raise
        except Exception as e:  # e.g. no textured patch in the guide frame: keep the old keyframe
            self._count("keyframe_errors")
            self._events.event(logging.WARNING, "keyframe_failed", reason=type(e).__name__, error=str(e))
            self._tracker.request = None
            return
        if keyframe is not None:
            lag_s = self._tracker.set_keyframe(keyframe, now_us)  # the tracker leads its renewals by this lag
            self._replaced_from_us, self._keyframe_from_us = self._keyframe_from_us, self._renewal_requested_us
            self._count("keyframes_renewed")
            if lag_s is not None:
                with self._counters_lock:
                    self._renewal_lags_s.append(lag_s)

    def _acquire(self, frame: Frame, control: ProcessControl, t0: float) -> LocalisationResult | None:
        progress = _poller(control)

        def poll() -> None:  # a fix takes tens of seconds: keep the autopilot samples flowing into the motion model
            progress()
            self._feed.drain(self.motion)

        camera = frame.camera
        try:
            poll()
            prior_c2w = self._carried_anchor(frame.capture_usec)
            if prior_c2w is not None:
                self._count("fix_from_odometry")
            elif self._launch is not None:
                prior_c2w = self._launch.predict(frame.image).c2w_metric
                self._count("fix_from_launch")
            elif (prior_c2w := self._autopilot_pose(frame.capture_usec)) is not None:
                self._count("fix_from_autopilot")
            else:
                prior_c2w = self.prior.predict(frame.image).c2w_metric
            t1 = time.perf_counter()
            poll()
            self._preload(camera, prior_c2w)
            image = prepare_image(frame.image, camera.height, camera.width)
            fix = global_fix(image, camera, prior_c2w, self.view, self.options, poll,
                             lambda: self._gravity(frame.capture_usec))
        except Cancelled:
            self._count("cancelled")
            return None
        except FixRejected as e:
            self._fail("fix_" + e.reason, e.detail)
            return None
        timing = {"prior": 1e3 * (t1 - t0), **fix.timing_ms, "total": 1e3 * (time.perf_counter() - t0)}
        result = LocalisationResult(fix.c2w, fix.covariance, fix.residual, FixKind.GLOBAL, prior_c2w, timing)
        verdict = check(result, frame.capture_usec, self.gate, None)
        if not verdict.ok:
            self._fail("fix_gate_" + verdict.reason, verdict.detail)
            return None
        self._start_track(frame, fix)
        self._launch = None  # the vehicle has left the launch point
        self._fixed = True
        self._count("global_fixes")
        return result

    def _preload(self, camera: PinholeCamera, prior_c2w: np.ndarray) -> None:
        """Have the render process load the tiles around a global fix's prior while the fix runs
        (on the worker thread, idle until a track exists): the catch-up after the fix renders
        there at once, and a fresh process took 1.6 s for its first tiles. A tile that fails
        here fails the fix itself, or the render that needs it (which handles it)."""
        process = self._render_process
        if process is None:
            return
        tiles = self.view.tiles_near(camera, prior_c2w, self.options.prior_uncertainty_m)

        def job(poll: Callable[[], None]) -> None:
            try:
                process.load(tiles)
            except (TilePackError, RenderProcessError):
                pass  # see the docstring: the fix or the render reports it
        self._worker.submit(self._generation, job)

    def _start_track(self, frame: Frame, fix: GlobalFix) -> None:
        self._drop("a new global fix")
        # The fix's keyframe (rendered at the refined pose) is the track's first: nothing renders here.
        tracker = Tracker(frame.camera, lambda camera, c2w, guide: fix.keyframe, self.options.tracker, self.motion)
        tracker.start(frame.capture_usec, frame.image, fix.c2w, fix.exposure)
        self._keyframe_from_us = frame.capture_usec
        self._tracker, self._fix, self._fresh_fix = tracker, fix, True

    def _carried_anchor(self, t_us: int) -> np.ndarray | None:
        """The last verified pose of a dropped track carried to ``t_us`` by the autopilot's delta
        odometry, when it is at most ``anchor_max_age_s`` old and the samples cover the gap."""
        if self._anchor is None:
            return None
        t_anchor, c2w = self._anchor
        if t_us - t_anchor > self.options.anchor_max_age_s * 1e6:
            self._anchor = None
            return None
        self._feed.drain(self.motion)
        return self.motion.carry(t_anchor, c2w, t_us)

    def _autopilot_pose(self, t_us: int) -> np.ndarray | None:
        """The autopilot's own pose estimate at ``t_us`` as a fix's start, once this process made
        a fix (the autopilot then fuses our poses, in the map's frame), else ``None``."""
        if not self.options.use_autopilot or not self._fixed:
            return None
        self._feed.drain(self.motion)
        return self.motion.autopilot_c2w(t_us)

    def _gravity(self, t_us: int):
        """The tilt prior at ``t_us`` from the autopilot samples that have arrived by now."""
        self._feed.drain(self.motion)
        return gravity_prior(self.motion, self.options.tracker, t_us)

    def _moved_since_fix(self, t_us: int) -> bool:
        """Whether the prediction at ``t_us`` left the fix's pose by the keyframe-renewal distance
        (logged as ``fix_carried``: how far, from which sources, over how long)."""
        tracker, cfg = self._tracker, self.options.tracker
        fix_us, fix_c2w = tracker.motion.last
        prediction = tracker.predict(t_us)
        moved_m, turned_deg = pose_difference(prediction.c2w, fix_c2w)
        self._events.event(logging.INFO, "fix_carried", gap_s=round((t_us - fix_us) * 1e-6, 2), moved_m=round(moved_m, 2),
                           turned_deg=round(turned_deg, 2), translation=prediction.translation, rotation=prediction.rotation)
        return moved_m > cfg.renew_translation_m or turned_deg > cfg.renew_rotation_deg

    def _catch_up(self, frame: Frame, control: ProcessControl, t0: float) -> LocalisationResult | None:
        """The first frame after a slow fix, or a relock's frame (see the module docstring)."""
        tracker = self._tracker
        prediction = tracker.predict(frame.capture_usec)
        if not (prediction.translation == SOURCE_POSITION or (self._relocking and self._can_coast(prediction))):
            return self._tracking_failed("catch_up", ("no_odometry",))  # held or extrapolated too far: nothing to verify against
        pyramid = tracker.pyramid(frame.image)
        try:
            keyframe = self._render(tracker.camera, prediction.c2w, pyramid, self._fix.appearance, _poller(control))
        except Cancelled:
            self._count("cancelled")
            return None
        t1 = time.perf_counter()
        out = tracker.relocate(frame.capture_usec, pyramid, keyframe, prediction)
        self._keyframe_from_us = frame.capture_usec
        if not out.ok:
            self._trace_frame("catch_up", out, None)
            return self._tracking_failed("catch_up", out.failures)
        if out.keyframe_requested:  # always: the keyframe was rendered at the prediction, metres off
            self._submit_renewal()
        self._count("relocked" if self._relocking else "caught_up")
        self._on_verified()
        self._smoother.reset()  # a relocated pose restarts the filter
        timing = {"keyframe": 1e3 * (t1 - t0), "relocate": 1e3 * out.timings_s["align"], "total": 1e3 * (time.perf_counter() - t0)}
        return LocalisationResult(self._sent(out, "catch_up"), out.covariance_map, out.alignment.rms ** 2, FixKind.TRACK, None, timing)

    def _on_verified(self) -> None:
        """A frame of the track was verified (tracked, caught up or relocked)."""
        self._fresh_fix = self._relocking = False
        self._verified = True
        self._failures = 0
        self._relocks_left = self.options.relock_attempts
        self._resets_when_verified = self.motion.autopilot_resets

    def _can_coast(self, prediction: Prediction) -> bool:
        """Whether a relock may start from ``prediction`` without (all of) the autopilot's
        increments because its estimate was reset since the last verified pose: a prediction
        that holds nothing (each part from the autopilot or constant velocity) at most
        ``_RELOCK_COAST_US`` after that pose."""
        last = self._tracker.motion.last
        return (self.motion.autopilot_resets > self._resets_when_verified and SOURCE_HOLD not in (prediction.translation, prediction.rotation)
                and last is not None and prediction.t_us - last[0] <= _RELOCK_COAST_US)

    def _can_relock(self, t_us: int) -> bool:
        """Whether a relock can start at ``t_us``: from the odometry window's reference carried
        by the autopilot's increments (the tracker rewinds to it), else from the last verified
        pose carried by them, else from the constant-velocity prediction across a reset of the
        autopilot's estimate (:meth:`_can_coast`)."""
        tracker = self._tracker
        if tracker.rewind(t_us):
            return True
        last = tracker.motion.last  # the window's reference predates a reset of the autopilot's estimate: the last verified one
        if last is not None and tracker.motion.carry(*last, t_us) is not None:
            return True
        return self._can_coast(tracker.predict(t_us))

    def _tracking_failed(self, reason: str, failures: tuple[str, ...], detail: str = "") -> None:
        """Count a failed frame (``failed_<reason>``). ``failures_before_relocalise`` in a row, or
        a failed relock, relock the track (the next frame is relocated: see :meth:`_can_relock`)
        while attempts are left, else drop it. Returns ``None``."""
        self._failures += 1
        self._fail(reason, "+".join(failures) + detail)
        if self._relocking or self._failures >= self.options.failures_before_relocalise:
            if self._verified and self._relocks_left > 0 and self._can_relock(self._last_usec):
                self._relocks_left -= 1
                self._relocking = True
                self._generation = self._worker.cancel()  # a renewal rendered before the streak is not wanted now
                self._events.event(logging.INFO, "track_relock", failures=self._failures,
                                   attempts_left=self._relocks_left)
                self._failures = 0
            else:
                self._drop(f"{self._failures} tracking failures in a row" if not self._relocking
                           else f"{self.options.relock_attempts} relocks from the odometry failed")
        return None

    def _track(self, frame: Frame, t0: float, deadline: float | None) -> LocalisationResult | None:
        """Track ``frame`` (processing started at ``t0``; ``deadline`` as in :meth:`Tracker.track`)."""
        tracker = self._tracker
        out = tracker.track(frame.capture_usec, frame.image, deadline)
        if out.second_view_skipped:
            self._count("second_views_skipped")
        if out.realigned:
            self._count("realigned")
        if out.bounded:
            self._count("bounded")
        if out.keyframe_rejected:
            self._count("keyframes_rejected")
            self._keyframe_from_us = self._replaced_from_us
        if out.keyframe_requested:
            self._submit_renewal()
        if not out.ok:
            self._trace_frame("track", out, None)
            moved_m, turned_deg = pose_difference(out.candidate_c2w, out.prediction.c2w)
            realign = f" (realigned from the odometry: {'+'.join(out.realign_failures)})" if out.realign_failures else ""
            kf_m, kf_deg = pose_difference(tracker.keyframe.c2w, out.prediction.c2w)
            return self._tracking_failed("tracking", out.failures, f"{realign}; {moved_m:.2f} m / {turned_deg:.2f} deg from the prediction "
                                         f"({out.prediction.translation}, {out.prediction.rotation}), RMS {out.alignment.rms:.3f}, "
                                         f"gain {out.alignment.exposure[0]:.2f}, keyframe {kf_m:.1f} m / {kf_deg:.1f} deg away")
        self._on_verified()
        self._count("tracked")
        if out.realigned:
            self._smoother.reset()  # the track rewound past the poses the filter followed
        timing = {**{k: 1e3 * v for k, v in out.timings_s.items()}, "total": 1e3 * (time.perf_counter() - t0)}
        return LocalisationResult(self._sent(out, "track"), out.covariance_map, out.alignment.rms ** 2, FixKind.TRACK, None, timing)

    def _sent(self, out: TrackResult, kind: str) -> np.ndarray:
        """The pose to send for the verified frame ``out`` (:mod:`~latitude_edge.tracking.smoothing`;
        counter ``smoothed``; its covariance stays the frame's), traced as ``kind``."""
        c2w, smoothed = self._smoother.update(out.t_us, out.c2w, self.motion.carry)
        if smoothed:
            self._count("smoothed")
        self._trace_frame(kind, out, c2w)
        return c2w

    def _trace_frame(self, kind: str, out: TrackResult, sent: np.ndarray | None) -> None:
        if self._trace.enabled:
            self._trace.frame(kind, out, sent, self._tracker.keyframe, out.t_us - self._keyframe_from_us)

    def _submit_renewal(self) -> None:
        """Hand the tracker's keyframe request to the worker: rendered at the request's pose with its guide."""
        tracker = self._tracker
        request = tracker.request
        self._renewal_requested_us = request.t_us
        self._worker.submit(self._generation, self._render_job(tracker.camera, request.c2w, request.guide))

    def _render(self, camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid, appearance: int | torch.Tensor,
                poll: Callable[[], None]) -> Keyframe:
        """A keyframe at ``c2w``: tiles around it (the renewal distance as margin), then a polled
        render with ``appearance`` (the track's), pixels chosen on ``guide``, as many patches as
        the render budget allows (:mod:`.render_budget`)."""
        options = self.options
        tiles = self.view.tiles_near(camera, c2w, options.tracker.renew_translation_m)
        if not tiles:
            raise TilePackError(f"no tile of the map near the keyframe position {np.round(c2w[:, 3], 1).tolist()} m (DRB)")
        config = replace(options.tracker.keyframe, patches=self._budget.patches())
        t0 = time.perf_counter()
        if self._render_process is not None:
            pixels = functools.partial(self._render_process.render_pixels, tiles, camera, c2w,
                                       appearance=appearance, precision=config.precision)
        else:
            pixels = field_pixels(self.view.renderers(tiles)[1], camera, c2w, appearance, config.precision)
        keyframe = render_keyframe_polled(pixels, camera, c2w, guide, config, options.keyframe_chunk_rays, poll)
        self._budget.record(keyframe.rays // config.patch_size ** 2, time.perf_counter() - t0)
        return keyframe

    def _render_job(self, camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid) -> RenderJob:
        """The worker's job for a keyframe at ``c2w`` (:meth:`_render` on the worker thread)."""
        appearance = self._fix.appearance
        return lambda poll: self._render(camera, c2w, guide, appearance, poll)
