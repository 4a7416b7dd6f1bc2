"""Real-time tracking after a global fix: render a sparse RGB-D keyframe once, align many frames.

- :mod:`.pyramid`: grey box pyramids with gradients and bilinear lookups.
- :mod:`.keyframe`: patch selection on a guide image and keyframes from the map
  (:func:`render_keyframe`) or from a dense RGB-D image (:func:`keyframe_from_rgbd`).
- :mod:`.aligner`: Levenberg-Marquardt direct alignment on SE(3) with affine exposure and gravity, rotation and height priors.
- :mod:`.covariance`: pose covariance from the Gauss-Newton matrix and its MAVLink form.
- :mod:`.motion_model`: constant-velocity prediction with autopilot attitude / position increments.
- :mod:`.tracker`: the per-frame loop and its quality gate.
- :mod:`.flops`: a FLOP estimate of one tracked frame.
"""

from .aligner import AlignConfig, AlignResult, GravityPrior, HeightPrior, HorizontalPrior, RotationPrior, align
from .covariance import camera_to_map, mavlink_covariance, pose_covariance, upper_triangle
from .flops import flops_per_frame
from .keyframe import Keyframe, KeyframeConfig, keyframe_from_rgbd, keyframe_from_samples, keyframe_pixels, render_keyframe
from .motion_model import MotionModel, Prediction
from .pyramid import Pyramid
from .tracker import KeyframeRequest, Tracker, TrackerConfig, TrackResult, gravity_prior

__all__ = [
    "AlignConfig", "AlignResult", "GravityPrior", "HeightPrior", "HorizontalPrior", "RotationPrior", "align",
    "camera_to_map", "mavlink_covariance", "pose_covariance", "upper_triangle",
    "flops_per_frame",
    "Keyframe", "KeyframeConfig", "keyframe_from_rgbd", "keyframe_from_samples", "keyframe_pixels", "render_keyframe",
    "MotionModel", "Prediction",
    "Pyramid",
    "KeyframeRequest", "Tracker", "TrackerConfig", "TrackResult", "gravity_prior",
]
