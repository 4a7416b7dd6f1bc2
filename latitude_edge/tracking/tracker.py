"""The per-frame tracking loop: predict -> align to the keyframe -> quality gate -> keyframe upkeep.

The daemon calls :meth:`Tracker.start` after a global fix (prior + TDLF refinement) and then
:meth:`Tracker.track` for every frame. A failed frame (``TrackResult.ok`` false, with the
reasons) leaves the tracker's state untouched and returns no pose: the daemon counts failures,
declares LOST after N of them and relocalises through the global TDLF; it also increments
``reset_counter`` when a re-acquired fix jumps. Frames must be undistorted images of
``camera`` (uint8 or float RGB); poses are metric DRB c2w (3, 4); times are microseconds.

Quality gate (any failing check fails the frame):

- ``too_few_points``: fewer valid finest-level points than ``min_points``;
- ``residual``: RMS photometric residual above ``max_rms``;
- ``inliers``: fraction of the valid (in-view) finest points within the Huber threshold below
  ``min_inlier_fraction`` (points that left the view say the keyframe is stale, not that the
  fit is wrong: ``too_few_points`` and the renewal rules deal with them);
- ``degenerate``: Jacobi-scaled condition number of the pose information above ``max_condition``;
- ``uncertain``: largest pose standard deviation above ``max_sigma_m`` / ``max_sigma_deg``;
- ``exposure``: gain ``a`` outside ``gain_range`` (a flat frame is explained by a -> 0);
- ``prior``: the pose disagrees with the motion-model prediction by more than
  ``gate_translation_m`` / ``gate_rotation_deg`` (a jump is a relocalisation, not tracking);
- ``odometry``: over the last ``odometry_window_s``, the track's motion disagrees with the
  autopilot's increments (the window's *reference* carried to the frame by
  :meth:`MotionModel.carry`) by more than ``odometry_gate_m`` plus ``odometry_gate_fraction`` of
  the distance flown, or ``odometry_gate_deg``. The prior check is frame to frame, and each
  prediction starts from the last accepted pose: on a blurry map the fit can slide 0.3-2 m and
  0.3 deg a frame, every frame the same way, while each frame passes; the autopilot's flow
  odometry and gyro over a few seconds are far better than that. Checked once the window holds
  a third of its span (a track just started or relocated is young); without increments, never.
  The reference is the :func:`medoid` of the window's accepted poses in its oldest quarter (at
  most ``_REFERENCE_CANDIDATES``, evenly picked), each carried to the frame: it used to be the
  single oldest pose, and one accepted outlier (1.4 m / 1.6 deg in a demo flight) then failed
  the frames four seconds later and sent their realignments to the wrong place.

Realignment: a frame that fails only the prior and/or odometry gates is aligned once more in
the same call, from the window's reference carried to it by the autopilot's increments, against
the current keyframe (no render: the slide was slow, the keyframe is still in view) and gated
like a tracked frame, the prediction check against that carried pose. A prior failure alone is
either a fit that jumped to a wrong minimum or a right fit whose prediction came from poses that
had slid (in a demo flight, six right frames in a row failed it that way, 1.9 m from a slid
prediction, and the track relocked); the carried reference tells which. If the realignment passes, the tracker
rewinds to the reference (:meth:`Tracker.rewind`: the later poses slid), takes the frame's
pose (``TrackResult.realigned``) and asks for a keyframe there, replacing any pending request
(asked for at a slid pose). A slide then costs no frame: it used to cost a streak of failed
frames and a relocation with a keyframe render on top.

Bounded alignment (``bounded_sigma_m`` > 0): a blurry map can offer a minimum a metre or two
from a right prediction that fits the frame *better* (demo flight s8-smooth3: from a prediction
0.31 m off the truth the fit jumped 1.64 m, RMS 0.121 against the track's 0.155, and its
realignment from the odometry landed there too: three failed frames, a 292 ms gap). A frame
whose fit failed the prediction check, with at most the odometry and exposure checks besides (and
its realignment, if any), is aligned once more from the prediction with the prediction's horizontal position as a prior of ``bounded_sigma_m``
(:class:`~.aligner.HorizontalPrior`; only when that position was carried by the autopilot's
increments) and gated like a tracked frame (``TrackResult.bounded``; a keyframe is asked for
at its pose). The exposure check counts because a jump to a wrong minimum often comes with a
collapsed gain (the keyframe's patches no longer match there: gain 0.13-0.24 against 0.5-0.9 on
the frames before, in offline replays of the demo mission and in demo flight s8-rb3); the bounded
fit must pass it itself. Bounded frames in a row span at most ``max_bounded_s`` (from the
first): the prediction carries the track across ambiguous frames until the keyframe renewal a
bounded frame asks for arrives (a renewal lag, 0.5-0.9 s on the demo machine; with a limit of
three frames, demo flight s9-f1 failed four frames after three bounded ones at 136 s), it never
replaces the images for longer.

A renewal that misleads: a fresh keyframe can render its part of a blurry map shifted, so that
every frame aligned to it lands 0.7-1 m from the truth while its residuals are low (demo flight
s7-5: twice, each time six frames in a row failed the prior gate and the track relocked, while
the keyframe it replaced, 5 m behind, still tracked to 0.1 m), or so that the fit explains the
frame by a gain near 0 (``exposure``, in the banked turn of s7-7). So a new keyframe must pass its
first frame: when that frame fails (its realignment too, if it had one), it is aligned to the
replaced keyframe from the prediction; if that passes the new keyframe is dropped
(``TrackResult.keyframe_rejected``) and a renewal is asked for at the frame's pose. A frame that
fails on both (garbage, a lost view) keeps the new keyframe.

Covariances are the aligner's Gauss-Newton ones times ``covariance_inflation``: pixel errors
are not independent (a patch shares its render error, neighbouring pixels their blur), so the
raw figure is optimistic; on the synthetic fly-by of the tests the errors are 2-4 raw standard
deviations, hence the default variance factor 9 (calibrate it on real flights).

Gravity: when the motion model has the autopilot's attitude at the frame's time, its roll and
pitch are a tilt prior of standard deviation ``gravity_sigma_deg`` in the alignment
(:class:`~.aligner.GravityPrior`, weighed with ``covariance_inflation``): a nadir view cannot
tell tilt from a sideways shift, and a blurry map biases the pose along that ambiguity. When
the prediction's rotation comes from the autopilot's attitude increments (gyro-driven), it is a
rotation prior of ``rotation_prior_deg`` per axis (:class:`~.aligner.RotationPrior`): over
ground with little texture the heading otherwise drifts by degrees within a second. When its
position comes from the autopilot's increments, the camera height is a prior of
``height_prior_m`` (:class:`~.aligner.HeightPrior`): a nadir view sees height only through
image scale, and the fit otherwise slid metres along the optical axis on a blurry map. The
height is the motion model's anchored one (:meth:`MotionModel.anchored_down`: the autopilot's
height plus a long-run offset), the prediction's only until an offset exists: a prior chained
from the last estimate lets a slide of 0.1 m per frame through (4 m in 4.7 s on the demo flight).
Relocations use it too.

Catching up (:meth:`Tracker.relocate`): a global fix takes seconds to tens of seconds, so the
next frame is far from the fix's keyframe. The caller predicts the frame's pose over the gap
(:meth:`Tracker.predict`: the autopilot's delta odometry), renders a keyframe there with the
frame as guide, and :meth:`Tracker.relocate` aligns the frame to it from a grid of starts
around the prediction (horizontal offsets ``relocate_spacing_m`` apart within
``relocate_radius_m``: the odometry's error grows with the distance flown, the aligner's basin
does not), keeps the best (passing the gate first, then the lowest RMS: a start may slide
into a wrong, out-of-view-trimmed minimum) and gates it like a tracked frame, the prediction
check widened by the search radius; the relocated pose starts a new odometry window (the
window's reference, which a relock rewinds to, may itself be off: checking the relocation
against it made relocks fail over and over in the demo flights, and tracks drop to a global
fix). An accepted catch-up always asks for a keyframe at its
pose: the one it aligned to was rendered at the prediction, metres off, and aligning later
frames to a blurry-map keyframe rendered away from the truth biases them.

After an accepted frame the keyframe is re-rendered at the new pose (the frame is the guide)
when the pose left the keyframe by ``renew_translation_m`` / ``renew_rotation_deg``, the RMS
residual grew past ``renew_rms_growth`` times the first one on this keyframe, or fewer than
``renew_visible_fraction`` of its points stayed in view. With ``renew_inline`` the render
happens inside :meth:`Tracker.track`; otherwise the tracker keeps aligning to the old keyframe
and leaves a :class:`KeyframeRequest` in :attr:`Tracker.request` for the caller to render
elsewhere (a worker thread; a 2048-ray render through the edge field takes seconds on two
cores) and hand back with :meth:`Tracker.set_keyframe`.

Leading the renewals: a keyframe rendered elsewhere arrives a *renewal lag* after its request
(0.45-0.9 s on the demo machine), by when the vehicle has flown on: at 7 m/s a keyframe rendered
at the request's pose is 3-6 m behind when installed, and on a 4 m renewal rule 7-10 m behind
when replaced; the gain fades with that distance and the fits find wrong minima (demo flights s9-f1 at
136 s, s9-f2 at 124 and 148 s). So the tracker measures the lag (the time from a request to the
first frame tracked on its keyframe, given to :meth:`Tracker.set_keyframe`, averaged) and, when the autopilot's increments cover the
frame, renders ahead: the request's pose is the accepted pose carried by the increments that
lag ahead (:meth:`MotionModel.carry`, following the newest velocity and yaw rate), at most
``renew_lead_max_s``, and the translation and rotation renewal rules test that carried pose, so
a keyframe stays within ``renew_translation_m`` of the vehicle over its life instead of
``renew_translation_m`` plus twice the lag's flight, for the same number of renders. Its guide
is the frame reprojected to that pose over the plane at the keyframe's median depth
(:func:`~.keyframe.reproject_guide`): patches picked on the frame itself would lie where the
texture was, not where it will be (an offline replay of the demo video with a 1 s lag tracked
at 0.34 m mean that way, against 0.13 m for a keyframe at the requesting pose).

A second view (``second_view_gate_m`` > 0): a keyframe renders its part of a blurry map with its
own error, and every frame aligned to it shares that error for the keyframe's life. So a frame
whose fit passed is aligned once more, from that fit, to the keyframe the current one replaced
(rendered from elsewhere, its error partly independent), with the same priors; when that
alignment passes the quality gates and lies within ``second_view_gate_m`` of the first, the
reported position is the mean of the two (the rotation is the first fit's: the attitude priors
hold it) unless the mean fails the odometry gate. Equal weights, not the covariances: both
covariances are optimistic by a similar factor and the two render errors are correlated. The
mean is the pose the frame reports (``TrackResult.c2w``); the track itself (the motion model,
the odometry window, the renewals) goes on from the first fit: fed back, the mean moved the
predictions and renewals, and offline replays of the demo mission failed 18 frames (20 windows,
0.220 m mean) where reporting it alone failed none and took the mean error from 0.208 to
0.196 m. It costs a second alignment per frame, so it is optional work: :meth:`Tracker.track` skips it
when a ``deadline`` is given and the frame's first alignment, taken again, would end past it (on
a slow spell of the machine a second alignment pushes frames past the age at which their pose is
still sent).
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import PinholeCamera
from .aligner import AlignConfig, AlignResult, GravityPrior, HeightPrior, HorizontalPrior, RotationPrior, align
from .covariance import camera_to_map, condition_number, marginal_information, pose_covariance, standard_deviations
from .keyframe import Keyframe, KeyframeConfig, reproject_guide
from .motion_model import SOURCE_ATTITUDE, SOURCE_POSITION, MotionModel, Prediction
from .pyramid import Pyramid

#: ``source(camera, c2w, guide) -> Keyframe``: render a keyframe at metric DRB ``c2w`` (3, 4)
#: choosing its pixels on ``guide`` (the current frame's pyramid), e.g.
#: ``functools.partial(render_keyframe, renderer, appearance=index, config=config.keyframe)``.
#: Baseline RMS below this (intensity) counts as this for the growth test (exact renders give ~0).
_RMS_FLOOR = 0.005

KeyframeSource = Callable[[PinholeCamera, np.ndarray, Pyramid], Keyframe]
#: At most this many poses of the odometry window's oldest quarter are carried to find its reference.
_REFERENCE_CANDIDATES = 7
#: Failures that say the pose disagrees with the prediction or the odometry, not that the fit is poor: realigned.
_GEOMETRIC_FAILURES = frozenset({"prior", "odometry"})
#: Weight of each new renewal lag in its running mean (about the last four renewals count).
_LAG_WEIGHT = 0.25
#: Failures a bounded alignment takes on (with "prior" among them): a jump, and the collapsed gain that often comes with it.
_BOUNDED_FAILURES = _GEOMETRIC_FAILURES | {"exposure"}


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (see the module docstring for the gate and renewal rules)."""

    keyframe: KeyframeConfig = field(default_factory=KeyframeConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    renew_translation_m: float = 4.0
    renew_rotation_deg: float = 5.0
    renew_rms_growth: float = 1.5
    renew_visible_fraction: float = 0.7
    min_points: int = 100
    max_rms: float = 0.15
    min_inlier_fraction: float = 0.5
    max_condition: float = 1e5
    max_sigma_m: float = 1.0
    max_sigma_deg: float = 1.0
    gain_range: tuple[float, float] = (0.33, 3.0)
    gate_translation_m: float = 5.0
    gate_rotation_deg: float = 5.0
    covariance_inflation: float = 9.0
    gravity_sigma_deg: float = 0.1
    rotation_prior_deg: float = 1.0
    height_prior_m: float = 0.3
    relocate_radius_m: float = 3.0
    odometry_window_s: float = 4.0
    odometry_gate_m: float = 1.5
    odometry_gate_fraction: float = 0.05
    odometry_gate_deg: float = 2.0
    relocate_spacing_m: float = 1.5
    bounded_sigma_m: float = 0.0
    max_bounded_s: float = 0.2
    renew_inline: bool = True
    renew_lead_max_s: float = 1.0
    second_view_gate_m: float = 0.0

    def __post_init__(self) -> None:
        if len(self.align.iterations) != self.keyframe.levels:
            raise ValueError(f"tracker.align.iterations: expected {self.keyframe.levels} entries (keyframe.levels), "
                             f"got {len(self.align.iterations)}")
        for name in ("renew_translation_m", "renew_rotation_deg", "renew_rms_growth", "max_rms", "max_condition",
                     "max_sigma_m", "max_sigma_deg", "gate_translation_m", "gate_rotation_deg", "covariance_inflation",
                     "gravity_sigma_deg", "rotation_prior_deg", "height_prior_m", "relocate_spacing_m",
                     "odometry_window_s", "odometry_gate_m", "odometry_gate_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"tracker.{name}: expected a positive number, got {v!r}")
        for name in ("renew_visible_fraction", "min_inlier_fraction", "odometry_gate_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 <= v <= 1):
                raise ValueError(f"tracker.{name}: expected a fraction in [0, 1], got {v!r}")
        if isinstance(self.min_points, bool) or not isinstance(self.min_points, int) or self.min_points < 1:
            raise ValueError(f"tracker.min_points: expected an integer >= 1, got {self.min_points!r}")
        if isinstance(self.bounded_sigma_m, bool) or not (isinstance(self.bounded_sigma_m, (int, float)) and self.bounded_sigma_m >= 0):
            raise ValueError(f"tracker.bounded_sigma_m: expected a non-negative number (0: off), got {self.bounded_sigma_m!r}")
        for name in ("relocate_radius_m", "renew_lead_max_s", "max_bounded_s", "second_view_gate_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"tracker.{name}: expected a non-negative number, got {v!r}")
        lo, hi = self.gain_range
        if not 0 < lo < 1 < hi:
            raise ValueError(f"tracker.gain_range: expected (low, high) with 0 < low < 1 < high, got {self.gain_range!r}")


@dataclass(frozen=True)
class TrackResult:
    """One frame's outcome.

    ``ok`` and ``failures`` (gate names, empty when ok); ``c2w`` the accepted metric DRB pose
    (3, 4), ``None`` on failure; ``candidate_c2w`` what the aligner found either way (for
    logs only); ``prediction`` the motion-model prior; ``covariance_camera`` / ``covariance_map``
    (6, 6) (:mod:`.covariance` conventions, inflated); ``alignment`` the aligner's statistics;
    ``keyframe_renewed`` (rendered inline) / ``keyframe_requested`` (a new :class:`KeyframeRequest`);
    ``timings_s`` seconds per stage (``pyramid``, ``align``, ``keyframe``; :meth:`Tracker.relocate`: ``align``
    over all its starts, ``keyframe``; a realignment adds ``realign``); ``realigned``: the pose
    is the realignment's from the carried odometry (see the module docstring);
    ``realign_failures``: the gates a realignment failed on (empty when none was tried or it passed);
    ``keyframe_rejected``: the keyframe installed for this frame was dropped, the pose is the
    one aligned to the keyframe it had replaced; ``bounded``: the pose is the bounded
    alignment's (see the module docstring); ``first_failures``: the gates the fit from the
    prediction failed (empty when it passed), whatever a realignment, bounded alignment or
    fall-back made of the frame after it. ``second_view``: the frame's alignment to the
    keyframe before the current one, when one was tried (see "a second view"), and
    ``second_view_used`` whether it passed and ``c2w`` is the two fits' mean position;
    ``second_view_skipped``: it was not tried because the frame's deadline was too near.
    """

    t_us: int
    ok: bool
    failures: tuple[str, ...]
    c2w: np.ndarray | None
    candidate_c2w: np.ndarray
    prediction: Prediction
    covariance_camera: np.ndarray
    covariance_map: np.ndarray
    alignment: AlignResult
    keyframe_renewed: bool
    keyframe_requested: bool
    timings_s: dict[str, float]
    realigned: bool = False
    realign_failures: tuple[str, ...] = ()
    keyframe_rejected: bool = False
    bounded: bool = False
    first_failures: tuple[str, ...] = ()
    second_view: AlignResult | None = None
    second_view_used: bool = False
    second_view_skipped: bool = False


@dataclass(frozen=True)
class KeyframeRequest:
    """A keyframe to render: ``source(camera, c2w, guide)`` for the frame accepted at ``t_us``
    (``c2w`` that frame's pose, or where it will be a renewal lag later: "leading the renewals")."""

    t_us: int
    c2w: np.ndarray
    guide: Pyramid


def horizontal_axes(down: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two orthonormal vectors (3,) spanning the plane normal to ``down`` (unit, map frame)."""
    e1 = np.cross(down, [0.0, 0.0, 1.0] if abs(down[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(down, e1)


def pose_difference(c2w_a: np.ndarray, c2w_b: np.ndarray) -> tuple[float, float]:
    """Distance (metres) between the camera centres and rotation angle (degrees) between two
    metric c2w (3, 4). The angle is ``2 asin(|R_a - R_b|_F / sqrt(8))`` (exact, and stable for
    small angles), in numpy: gates and the odometry reference call this dozens of times a frame."""
    a, b = np.asarray(c2w_a, dtype=np.float64), np.asarray(c2w_b, dtype=np.float64)
    chord = float(np.linalg.norm(a[:, :3] - b[:, :3])) / np.sqrt(8.0)
    return float(np.linalg.norm(a[:, 3] - b[:, 3])), float(np.degrees(2.0 * np.arcsin(min(1.0, chord))))


def medoid(poses: list[np.ndarray]) -> int:
    """Index of the pose (metric c2w (3, 4)) whose summed :func:`pose_difference` to the others
    (metres plus degrees, a metre per degree) is least: a consensus one outlier cannot be."""
    if not poses:
        raise ValueError("medoid: expected at least one pose")
    spread = [sum(sum(pose_difference(a, b)) for b in poses) for a in poses]
    return int(np.argmin(spread))


def gravity_prior(motion: MotionModel, config: TrackerConfig, t_us: int) -> GravityPrior | None:
    """The tilt prior at ``t_us`` from ``motion``'s autopilot attitude (``config.gravity_sigma_deg``,
    weighed with ``config.covariance_inflation``), or ``None`` without attitude there."""
    down = motion.gravity_camera(t_us)
    if down is None:
        return None
    return GravityPrior(down / np.linalg.norm(down), motion.r_ned_drb[2], np.radians(config.gravity_sigma_deg),
                        config.covariance_inflation)


class Tracker:
    """Tracks frames of ``camera`` against keyframes from ``source`` (see the module docstring).

    ``motion`` predicts each frame's pose (default: constant velocity only); feed it autopilot
    samples through its ``add_attitude`` / ``add_local_position`` as they arrive.
    """

    def __init__(self, camera: PinholeCamera, source: KeyframeSource, config: TrackerConfig = TrackerConfig(),
                 motion: MotionModel | None = None) -> None:
        self.camera, self.source, self.config = camera, source, config
        self.motion = motion if motion is not None else MotionModel()
        self.keyframe: Keyframe | None = None
        self.request: KeyframeRequest | None = None
        self.exposure = (1.0, 0.0)
        self._baseline_rms: float | None = None
        self._replaced: tuple[Keyframe, float | None] | None = None  # the keyframe the last install replaced, for one frame
        self._previous: Keyframe | None = None  # the keyframe the current one replaced, while it lasts: the second view
        self._history: deque[tuple[int, np.ndarray]] = deque()  # accepted (t_us, c2w) of the odometry window
        self._bounded_since_us: int | None = None  # the first of the bounded frames accepted since the last free one
        self._renewal_lag_us: float | None = None  # mean time from a request to the first frame on its keyframe

    @property
    def active(self) -> bool:
        """Whether :meth:`start` has given the tracker a keyframe."""
        return self.keyframe is not None

    def pyramid(self, image: np.ndarray) -> Pyramid:
        """The frame's pyramid (``image`` (H, W, 3) of :attr:`camera`; ``ValueError`` otherwise)."""
        shape = np.shape(image)
        if len(shape) < 2 or shape[:2] != (self.camera.height, self.camera.width):
            raise ValueError(f"frame: expected a {self.camera.width}x{self.camera.height} image, got shape {shape}")
        return Pyramid.build(image, self.config.keyframe.levels, "frame")

    def set_keyframe(self, keyframe: Keyframe, t_us: int | None = None) -> float | None:
        """Install a keyframe (e.g. rendered for :attr:`request`); clears the request. The one it
        replaces is kept for the next frame (see the module docstring, "a renewal that misleads").
        ``t_us``: the capture time of the first frame to be tracked on it. Given while a request is
        pending, the keyframe is taken as that request's: its renewal lag (``t_us`` minus the
        request's) joins the running mean the renewals are led by ("leading the renewals") and is
        returned, in seconds; otherwise ``None``."""
        lag_s = None
        if t_us is not None and self.request is not None:
            lag_us = t_us - self.request.t_us
            if lag_us < 0:
                raise ValueError(f"keyframe t_us: expected a time after the request's ({self.request.t_us}), got {t_us}")
            mean = self._renewal_lag_us
            self._renewal_lag_us = float(lag_us) if mean is None else mean + _LAG_WEIGHT * (lag_us - mean)
            lag_s = lag_us * 1e-6
        self._install(keyframe, None if self.keyframe is None else (self.keyframe, self._baseline_rms))
        return lag_s

    def _install(self, keyframe: Keyframe, replaced: tuple[Keyframe, float | None] | None) -> None:
        """Install ``keyframe`` with ``replaced`` as the next frame's fall-back (``None``: none)."""
        self._replaced = replaced
        self._previous = None if replaced is None else replaced[0]
        self.keyframe = keyframe
        self.request = None
        self._baseline_rms = None

    def start(self, t_us: int, image: np.ndarray, c2w: np.ndarray, exposure: tuple[float, float] = (1.0, 0.0)) -> Keyframe:
        """(Re)start from a global fix ``c2w`` (3, 4) metric DRB of ``image`` at ``t_us``: forget
        the motion history and any keyframe request, render a keyframe there (inline, whatever
        ``renew_inline`` says). Returns the keyframe."""
        pose = np.asarray(c2w, dtype=np.float64)
        pyramid = self.pyramid(image)
        self.motion.reset()
        self.motion.add_estimate(t_us, pose)
        self._history = deque([(t_us, pose)])
        self._bounded_since_us = None
        self.exposure = (float(exposure[0]), float(exposure[1]))
        self._install(self.source(self.camera, pose, pyramid), None)  # no fall-back to a previous track's keyframe
        return self.keyframe

    def rewind(self, t_us: int) -> bool:
        """Restart the motion model from the odometry window's reference (see the module
        docstring; the autopilot's increments have checked it the longest), forgetting the poses
        after it, when the increments carry it to ``t_us``: a relocation then searches around it,
        not around the last pose of a track that may have slid. Returns whether it rewound
        (without the increments the motion model is left as it is)."""
        reference = self._reference(t_us, 0)
        if reference is None:
            return False
        self._rewind_to(reference[0], reference[1])
        return True

    def _rewind_to(self, t_ref: int, c2w: np.ndarray) -> None:
        self.motion.reset()
        self.motion.add_estimate(t_ref, c2w)
        self._history = deque([(t_ref, c2w)])

    def predict(self, t_us: int) -> Prediction:
        """The motion model's pose at ``t_us`` (after the last accepted frame; ``ValueError`` otherwise)."""
        last_t = self.motion.last[0] if self.motion.last else -1
        if t_us <= last_t:
            raise ValueError(f"frame t_us: expected a time after the last accepted frame ({last_t}), got {t_us}")
        return self.motion.predict(t_us)

    def track(self, t_us: int, image: np.ndarray, deadline: float | None = None) -> TrackResult:
        """Track one frame (see the module docstring); raises ``RuntimeError`` before :meth:`start`.
        ``deadline``: a :func:`time.perf_counter` instant by which the result is wanted; the
        second view is skipped when it would end later (``None``: no limit)."""
        if self.keyframe is None:
            raise RuntimeError("tracker: call start() with a global fix before track()")
        t0 = time.perf_counter()
        prediction = self.predict(t_us)
        pyramid = self.pyramid(image)
        t1 = time.perf_counter()
        replaced, self._replaced = self._replaced, None
        out = self._accept(t_us, pyramid, prediction, self._align(t_us, pyramid, prediction), 0.0,
                           {"pyramid": t1 - t0, "align": time.perf_counter() - t1}, deadline=deadline)
        first = out.failures
        if out.failures and set(out.failures) <= _GEOMETRIC_FAILURES:
            out = self._realign(t_us, pyramid, out, deadline)
        if not out.ok and "prior" in out.failures and set(out.failures) <= _BOUNDED_FAILURES:
            out = self._bounded(t_us, pyramid, prediction, out)
        if not out.ok and replaced is not None:
            out = self._fall_back(t_us, pyramid, prediction, replaced, out, deadline)
        if out.ok:
            self._bounded_since_us = (self._bounded_since_us if self._bounded_since_us is not None else t_us) if out.bounded else None
        return replace(out, first_failures=first) if first else out  # a passing fit: nothing to record (every frame)

    def _bounded(self, t_us: int, pyramid: Pyramid, prediction: Prediction, failed: TrackResult) -> TrackResult:
        """The bounded alignment of a frame whose fit jumped from the prediction (and whose
        realignment, if any, failed too): aligned again from the prediction with its horizontal
        position as a prior of ``bounded_sigma_m`` and gated like a tracked frame; at most
        ``max_bounded_s`` of bounded frames in a row, and only when the prediction's position is the
        autopilot's increments. ``failed`` otherwise or when it fails."""
        cfg = self.config
        if (cfg.bounded_sigma_m <= 0
                or (self._bounded_since_us is not None and t_us - self._bounded_since_us >= cfg.max_bounded_s * 1e6)
                or prediction.translation != SOURCE_POSITION):  # only a prediction carried by the autopilot's increments
            return failed
        t0 = time.perf_counter()
        horizontal = HorizontalPrior(self.motion.r_ned_drb[2], prediction.c2w[:, 3], cfg.bounded_sigma_m, cfg.covariance_inflation)
        result = self._align(t_us, pyramid, prediction, horizontal)
        if self._verdict(t_us, result, prediction):
            return failed  # gated before _accept so that a failure leaves the state untouched
        out = self._accept(t_us, pyramid, prediction, result, 0.0, {**failed.timings_s, "bounded": time.perf_counter() - t0},
                           renew=True, second_view=False)  # the keyframe offered a wrong minimum: renew it
        return replace(out, bounded=True, realign_failures=failed.realign_failures)

    def _fall_back(self, t_us: int, pyramid: Pyramid, prediction: Prediction, replaced: tuple[Keyframe, float | None],
                   failed: TrackResult, deadline: float | None) -> TrackResult:
        """The first frame on a new keyframe failed (after its realignment, if it had one): align
        it to the keyframe that one replaced, from the prediction. If that passes, the new
        keyframe is dropped and one is asked for at the frame's pose; else ``failed`` (the new
        keyframe stays). ``deadline`` as in :meth:`track`."""
        t0 = time.perf_counter()
        new = (self.keyframe, self._baseline_rms)
        self.keyframe, self._baseline_rms = replaced
        out = self._accept(t_us, pyramid, prediction, self._align(t_us, pyramid, prediction), 0.0,
                           {**failed.timings_s, "fall_back": time.perf_counter() - t0}, renew=True, deadline=deadline)
        if not out.ok:
            self.keyframe, self._baseline_rms = new
            return failed
        self._previous = None  # the dropped keyframe is no second view
        return replace(out, keyframe_rejected=True)

    def _align(self, t_us: int, pyramid: Pyramid, prediction: Prediction, horizontal: HorizontalPrior | None = None,
               keyframe: Keyframe | None = None, exposure: tuple[float, float] | None = None) -> AlignResult:
        """Align the frame to ``keyframe`` (default: the current one) from ``prediction`` and
        ``exposure`` (default: the track's) with the tracking priors (and ``horizontal``)."""
        cfg = self.config
        rotation = (RotationPrior(prediction.c2w[:, :3], np.radians(cfg.rotation_prior_deg), cfg.covariance_inflation)
                    if prediction.rotation == SOURCE_ATTITUDE else None)
        return align(self.keyframe if keyframe is None else keyframe, pyramid, self.camera, prediction.c2w,
                     self.exposure if exposure is None else exposure, cfg.align,
                     gravity_prior(self.motion, cfg, t_us), rotation, self._height_prior(t_us, prediction), horizontal)

    def _has_second_view(self) -> bool:
        """Whether a second view is configured and there is a previous keyframe to align to."""
        previous = self._previous
        return self.config.second_view_gate_m > 0 and previous is not None and previous is not self.keyframe

    def _second_view(self, t_us: int, pyramid: Pyramid, prediction: Prediction, result: AlignResult,
                     reference: tuple[int, np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, AlignResult]:
        """The reported pose of a frame whose fit ``result`` passed (see "a second view"): the
        fits' mean position when the frame aligned to the previous keyframe from ``result`` passes
        the quality gates and lies within ``second_view_gate_m`` of it, and the mean passes the
        odometry check against ``reference`` (the one ``result`` passed), else ``result.c2w``; and
        that second alignment. Only when :meth:`_has_second_view`."""
        cfg = self.config
        start = Prediction(t_us, result.c2w, prediction.rotation, prediction.translation)
        second = self._align(t_us, pyramid, start, keyframe=self._previous, exposure=result.exposure)
        if self._gate(second, self._covariance(second), prediction) or pose_difference(second.c2w, result.c2w)[0] > cfg.second_view_gate_m:
            return result.c2w, second
        fused = result.c2w.copy()
        fused[:, 3] = 0.5 * (result.c2w[:, 3] + second.c2w[:, 3])
        return (result.c2w, second) if self._odometry_check(reference, fused) else (fused, second)

    def _realign(self, t_us: int, pyramid: Pyramid, failed: TrackResult, deadline: float | None) -> TrackResult:
        """The realignment of a frame that failed the prior or odometry gates only (see the
        module docstring); ``failed`` when it fails too or there is no reference to start from.
        ``deadline`` as in :meth:`track`."""
        t0 = time.perf_counter()
        reference = self._reference(t_us, 0)
        if reference is None:  # a prior failure with no autopilot increments to carry a reference
            return failed
        t_ref, c2w_ref, carried = reference
        prediction = Prediction(t_us, carried, SOURCE_ATTITUDE, SOURCE_POSITION)
        result = self._align(t_us, pyramid, prediction)
        # Gated before the rewind, so that a failure leaves the state untouched; after it, _accept's
        # own check compares with the same reference and gives the same verdict.
        failures = self._verdict(t_us, result, prediction)
        if failures:
            return replace(failed, realign_failures=failures)
        self._rewind_to(t_ref, c2w_ref)
        self.request = None
        out = self._accept(t_us, pyramid, prediction, result, 0.0,
                           {**failed.timings_s, "realign": time.perf_counter() - t0}, renew=True, deadline=deadline)
        return replace(out, realigned=True)

    def relocate(self, t_us: int, pyramid: Pyramid, keyframe: Keyframe, prediction: Prediction) -> TrackResult:
        """Catch up after a slow global fix (see the module docstring): install ``keyframe``
        (rendered at ``prediction.c2w`` with ``pyramid``, the frame's, as guide), align the frame
        from the grid of starts around the prediction, gate and accept the best like :meth:`track`."""
        if not self.active:
            raise RuntimeError("tracker: call start() with a global fix before relocate()")
        t0 = time.perf_counter()
        self._install(keyframe, None)  # no fall-back to the keyframe the track had failed on
        self._history.clear()  # the relocated pose starts a new odometry window
        candidates = self.relocation_candidates(t_us, pyramid, prediction)
        best = min(range(len(candidates)), key=lambda i: (not candidates[i][0], candidates[i][1].rms, i))  # passing first, then the lowest RMS
        return self._accept(t_us, pyramid, prediction, candidates[best][1], self.config.relocate_radius_m,
                            {"align": time.perf_counter() - t0}, renew=True)

    def relocation_candidates(self, t_us: int, pyramid: Pyramid, prediction: Prediction) -> list[tuple[bool, AlignResult]]:
        """The frame aligned to the current keyframe from each of :meth:`relocate`'s starts
        (the prediction first), with whether each fit passes the gate widened by
        ``relocate_radius_m``; the state is left as it was."""
        gravity = gravity_prior(self.motion, self.config, t_us)
        height = self._height_prior(t_us, prediction)
        out = []
        for offset in self._search_offsets():
            start = prediction.c2w.copy()
            start[:, 3] += offset
            result = align(self.keyframe, pyramid, self.camera, start, self.exposure, self.config.align, gravity, None, height)
            out.append((not self._gate(result, self._covariance(result), prediction, self.config.relocate_radius_m), result))
        return out

    def _height_prior(self, t_us: int, prediction: Prediction) -> HeightPrior | None:
        """The camera-height prior at ``t_us`` (see the module docstring), or ``None`` when the
        prediction's position is not the autopilot's."""
        if prediction.translation != SOURCE_POSITION:
            return None
        down = self.motion.r_ned_drb[2]
        anchored = self.motion.anchored_down(t_us)
        height = float(down @ prediction.c2w[:, 3]) if anchored is None else anchored
        return HeightPrior(down, height, self.config.height_prior_m, self.config.covariance_inflation)

    def _search_offsets(self) -> list[np.ndarray]:
        """Start offsets (metric DRB metres) of :meth:`relocate`: the prediction first, then a
        square grid in the map's horizontal plane within ``relocate_radius_m``."""
        cfg = self.config
        e1, e2 = horizontal_axes(self.motion.r_ned_drb[2])
        n = int(cfg.relocate_radius_m // cfg.relocate_spacing_m)
        steps = cfg.relocate_spacing_m * np.arange(-n, n + 1)
        grid = [a * e1 + b * e2 for a in steps for b in steps if np.hypot(a, b) <= cfg.relocate_radius_m + 1e-9]
        return [np.zeros(3)] + [g for g in grid if np.any(g != 0)]

    def _accept(self, t_us: int, pyramid: Pyramid, prediction: Prediction, result: AlignResult, search_m: float,
                timings: dict[str, float], renew: bool = False, second_view: bool = True,
                deadline: float | None = None) -> TrackResult:
        """Gate ``result`` for the frame at ``t_us`` (the prediction check widened by ``search_m``),
        and on success take it as the new estimate, report it or (``second_view``) its mean with
        the second view unless that would end past ``deadline`` (:meth:`track`; its cost is taken
        to be the frame's first alignment's, ``timings["align"]``), and look after the keyframe
        (``renew``: ask for a new one at the accepted pose whatever the renewal rules say)."""
        cfg = self.config
        t1 = time.perf_counter()
        cov_cam = self._covariance(result)
        cov_map = camera_to_map(cov_cam, result.c2w)
        reference = self._odometry_reference(t_us)
        failures = self._gate(result, cov_cam, prediction, search_m) + self._odometry_check(reference, result.c2w)
        renewed = requested = False
        c2w, second, skipped = result.c2w, None, False
        if not failures:
            second_view = second_view and self._has_second_view()
            skipped = second_view and deadline is not None and time.perf_counter() + timings.get("align", 0.0) > deadline
            if second_view and not skipped:
                t2 = time.perf_counter()
                c2w, second = self._second_view(t_us, pyramid, prediction, result, reference)
                timings = {**timings, "second_view": time.perf_counter() - t2}
                t1 += timings["second_view"]  # "keyframe" is the upkeep alone
            self.motion.add_estimate(t_us, result.c2w)
            self._history.append((t_us, result.c2w))
            self.exposure = result.exposure
            if self._baseline_rms is None:
                self._baseline_rms = result.rms
            if self.request is None:
                ahead = result.c2w if cfg.renew_inline else self._lead(t_us, result.c2w)
                if renew or self._needs_renewal(result, ahead):
                    if cfg.renew_inline:
                        self.set_keyframe(self.source(self.camera, result.c2w, pyramid))
                        renewed = True
                    else:
                        guide = pyramid if ahead is result.c2w else self._guide_ahead(pyramid, result.c2w, ahead)
                        self.request = KeyframeRequest(t_us, ahead, guide)
                        requested = True
        return TrackResult(t_us, not failures, failures, None if failures else c2w, result.c2w, prediction,
                           cov_cam, cov_map, result, renewed, requested, {**timings, "keyframe": time.perf_counter() - t1},
                           second_view=second, second_view_used=second is not None and c2w is not result.c2w,
                           second_view_skipped=skipped)

    def _verdict(self, t_us: int, result: AlignResult, prediction: Prediction) -> tuple[str, ...]:
        """The gates ``result`` would fail as the frame at ``t_us`` (:meth:`_accept`'s, without taking it)."""
        return self._gate(result, self._covariance(result), prediction) + self._odometry_gate(t_us, result.c2w)

    def _covariance(self, result: AlignResult) -> np.ndarray:
        """``result``'s pose covariance (6, 6), camera axes, inflated by ``covariance_inflation``."""
        return self.config.covariance_inflation * pose_covariance(result.hessian, result.residual_variance)

    def _gate(self, result: AlignResult, cov_cam: np.ndarray, prediction: Prediction, search_m: float = 0.0) -> tuple[str, ...]:
        cfg = self.config
        failures = []
        if result.points < cfg.min_points:
            failures.append("too_few_points")
        if not result.rms <= cfg.max_rms:
            failures.append("residual")
        if result.inlier_fraction < cfg.min_inlier_fraction:
            failures.append("inliers")
        if condition_number(marginal_information(result.hessian)) > cfg.max_condition:
            failures.append("degenerate")
        sigma_m, sigma_rad = standard_deviations(cov_cam)
        if sigma_m > cfg.max_sigma_m or np.degrees(sigma_rad) > cfg.max_sigma_deg:
            failures.append("uncertain")
        if not cfg.gain_range[0] <= result.exposure[0] <= cfg.gain_range[1]:
            failures.append("exposure")
        moved_m, turned_deg = pose_difference(result.c2w, prediction.c2w)
        if moved_m > cfg.gate_translation_m + search_m or turned_deg > cfg.gate_rotation_deg:
            failures.append("prior")
        return tuple(failures)

    def _odometry_gate(self, t_us: int, c2w: np.ndarray) -> tuple[str, ...]:
        """``("odometry",)`` when ``c2w`` at ``t_us`` disagrees with the window's reference
        carried by the autopilot's increments (see the module docstring), else ``()``."""
        return self._odometry_check(self._odometry_reference(t_us), c2w)

    def _odometry_reference(self, t_us: int) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The odometry gate's reference at ``t_us`` (:meth:`_reference`, once the window holds a third of its span)."""
        return self._reference(t_us, round(self.config.odometry_window_s * 1e6 / 3))

    def _odometry_check(self, reference: tuple[int, np.ndarray, np.ndarray] | None, c2w: np.ndarray) -> tuple[str, ...]:
        """:meth:`_odometry_gate` against a ``reference`` already found (``None``: passes)."""
        if reference is None:
            return ()
        cfg = self.config
        _, c2w_ref, carried = reference
        moved_m, turned_deg = pose_difference(c2w, carried)
        flown_m = float(np.linalg.norm(carried[:, 3] - c2w_ref[:, 3]))
        if moved_m > cfg.odometry_gate_m + cfg.odometry_gate_fraction * flown_m or turned_deg > cfg.odometry_gate_deg:
            return ("odometry",)
        return ()

    def _reference(self, t_us: int, min_age_us: int) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The odometry window's reference at ``t_us`` (see the module docstring) as ``(t_ref,
        c2w_ref, carried to t_us)``, after dropping poses older than the window; ``None`` when
        the window spans less than ``min_age_us`` or the increments carry none of the candidates."""
        history = self._history
        window_us = self.config.odometry_window_s * 1e6
        while len(history) > 1 and t_us - history[1][0] >= window_us:
            history.popleft()
        if not history or t_us - history[0][0] < min_age_us:
            return None
        oldest = list(itertools.takewhile(lambda h: h[0] - history[0][0] <= window_us / 4, history))
        picks = oldest[::-(-len(oldest) // _REFERENCE_CANDIDATES)]
        carried = [(t, c2w, self.motion.carry(t, c2w, t_us)) for t, c2w in picks]
        carried = [c for c in carried if c[2] is not None]
        return carried[medoid([c[2] for c in carried])] if carried else None

    def _lead(self, t_us: int, c2w: np.ndarray) -> np.ndarray:
        """``c2w`` at ``t_us`` carried a renewal lag ahead by the autopilot's increments (see
        "leading the renewals"); ``c2w`` itself before a lag is known or without the increments."""
        if self._renewal_lag_us is None or self.config.renew_lead_max_s <= 0:
            return c2w
        lead_us = int(min(self._renewal_lag_us, self.config.renew_lead_max_s * 1e6))
        # The newest samples may already trail t_us by up to the model's own window; the lead comes on top.
        ahead = self.motion.carry(t_us, c2w, t_us + lead_us, self.motion.extrapolate_us + lead_us)
        return c2w if ahead is None else ahead

    def _guide_ahead(self, pyramid: Pyramid, c2w: np.ndarray, ahead: np.ndarray) -> Pyramid:
        """The frame's ``pyramid`` (seen from ``c2w``) reprojected to ``ahead`` over the plane at the
        keyframe's median depth: the guide of a keyframe rendered there (see "leading the renewals")."""
        depth = float(np.median(-self.keyframe.levels[0].points[:, 2]))
        return reproject_guide(pyramid, self.camera, c2w, ahead, depth)

    def _needs_renewal(self, result: AlignResult, ahead: np.ndarray) -> bool:
        """Whether the keyframe is due: ``ahead`` (the accepted pose, or where it will be when a
        render requested now arrives) has left it, or ``result``'s fit has degraded."""
        cfg = self.config
        moved_m, turned_deg = pose_difference(ahead, self.keyframe.c2w)
        return (moved_m > cfg.renew_translation_m or turned_deg > cfg.renew_rotation_deg
                or result.rms > cfg.renew_rms_growth * max(self._baseline_rms, _RMS_FLOOR)
                or result.valid_fraction < cfg.renew_visible_fraction)
