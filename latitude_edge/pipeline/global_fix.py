"""A global fix: regressor prior -> tiles around it -> TDLF refinement -> keyframe -> covariance.

From the prior (metric DRB c2w), the tiles within the camera footprint plus the prior
uncertainty are loaded and :func:`latitude_edge.refine.refine_pose` (the TDLF optimiser)
refines the pose. A keyframe is then rendered at the refined pose (pixels chosen on the frame
itself) and the frame is aligned to it once (:func:`latitude_edge.tracking.align`): this polishes
the pose to sub-pixel accuracy where the refinement stopped within a few pixels, and its
Gauss-Newton matrix scaled by the residual variance (at least the 8-bit quantisation noise, so
never zero) and by the tracker's ``covariance_inflation`` gives the covariance. The keyframe is
the first keyframe of the track that follows. When the autopilot's attitude is known at the
frame's time, its roll and pitch are the alignment's tilt prior (``gravity()``, asked for after
the refinement, when the autopilot's samples around the frame have arrived), which takes out
the tilt / sideways-shift ambiguity the refinement leaves.

The fix is rejected (:class:`FixRejected`, with a reason) when no tile lies near the prior or
the alignment fails the checks below (thresholds of :class:`~latitude_edge.tracking.TrackerConfig`):
``too_few_points``, ``residual`` (RMS), ``inliers``, ``uncertain`` (largest standard
deviation), ``exposure`` (gain) and ``moved`` (the alignment left the refined pose by more than
``gate_translation_m + relocate_radius_m`` / ``gate_rotation_deg``: the refinement did not
converge; the polish searches from the refined pose as a catch-up searches from its
prediction, and the tilt prior may move it along the tilt / shift ambiguity by metres).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import PinholeCamera
from ..refine import RefineResult, refine_pose
from ..tracking import AlignResult, GravityPrior, Keyframe, Pyramid, align, camera_to_map, pose_covariance
from ..tracking.covariance import standard_deviations
from ..tracking.tracker import pose_difference
from .keyframes import field_pixels, render_keyframe_polled
from .map_view import MapView
from .options import APPEARANCE_REFINED, PipelineOptions

#: Variance of 8-bit quantisation, (1/255)^2 / 12: the least residual variance a real frame has.
QUANTISATION_VARIANCE = (1.0 / 255.0) ** 2 / 12.0


class FixRejected(Exception):
    """No usable global fix for this frame: ``reason`` a short name, ``detail`` why."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@dataclass(frozen=True)
class GlobalFix:
    """A global fix of one frame.

    ``c2w`` (3, 4) metric DRB, the refined pose polished by the keyframe alignment;
    ``covariance`` (6, 6) of ``(dp, dw)`` in DRB axes (metres, radians; the daemon contract);
    ``residual`` the refinement's final photometric MSE of [0, 1] RGB; ``keyframe`` rendered at
    ``refine.c2w``; ``exposure`` ``(a, b)`` of the frame relative to the keyframe;
    ``appearance`` what keyframes are rendered with; ``tiles`` loaded; ``timing_ms`` per stage.
    """

    c2w: np.ndarray
    covariance: np.ndarray
    residual: float
    keyframe: Keyframe
    exposure: tuple[float, float]
    appearance: int | torch.Tensor
    tiles: list[str]
    refine: RefineResult
    alignment: AlignResult
    timing_ms: dict[str, float]


def refined_appearance(result: RefineResult) -> int | torch.Tensor:
    """The appearance a refinement ended with: its (appearance_dim,) vector or embedding index."""
    vector = result.appearance.get("vector")
    if vector is not None:
        return torch.tensor(vector, dtype=torch.float32)
    return int(result.appearance.get("index") or 0)


def _check(alignment: AlignResult, covariance: np.ndarray, refined: np.ndarray, options: PipelineOptions) -> None:
    cfg = options.tracker
    sigma_m, sigma_rad = standard_deviations(covariance)
    moved_m, turned_deg = pose_difference(alignment.c2w, refined)
    checks = (
        ("too_few_points", alignment.points >= cfg.min_points, f"{alignment.points} valid points < {cfg.min_points}"),
        ("residual", alignment.rms <= cfg.max_rms, f"alignment RMS {alignment.rms:.4g} > {cfg.max_rms:g}"),
        ("inliers", alignment.inlier_fraction >= cfg.min_inlier_fraction,
         f"inlier fraction {alignment.inlier_fraction:.2f} < {cfg.min_inlier_fraction:g}"),
        ("uncertain", sigma_m <= cfg.max_sigma_m and np.degrees(sigma_rad) <= cfg.max_sigma_deg,
         f"sigma {sigma_m:.2f} m / {np.degrees(sigma_rad):.2f} deg"),
        ("exposure", cfg.gain_range[0] <= alignment.exposure[0] <= cfg.gain_range[1], f"gain {alignment.exposure[0]:.2f}"),
        ("moved", moved_m <= cfg.gate_translation_m + cfg.relocate_radius_m and turned_deg <= cfg.gate_rotation_deg,
         f"the alignment moved the refined pose by {moved_m:.2f} m / {turned_deg:.2f} deg"),
    )
    for reason, ok, detail in checks:
        if not ok:
            raise FixRejected(reason, detail)


def global_fix(image: np.ndarray, camera: PinholeCamera, prior_c2w: np.ndarray, view: MapView,
               options: PipelineOptions, poll: Callable[[], None],
               gravity: Callable[[], GravityPrior | None] = lambda: None) -> GlobalFix:
    """Globally localise ``image`` (H, W, 3) float32 RGB in [0, 1] of ``camera`` from the metric
    DRB ``prior_c2w`` (3, 4) (see the module docstring). ``poll()`` runs between the
    refinement's units of work (:data:`~latitude_edge.refine.optimiser.PollCallback`) and keyframe
    chunks (it may raise to abort); ``gravity()`` gives the tilt
    prior at the frame's time, if any. Raises :class:`FixRejected`, or ``TilePackError`` for a
    tile near the prior that cannot be loaded."""
    t0 = time.perf_counter()
    tiles = view.tiles_near(camera, prior_c2w, options.prior_uncertainty_m)
    if not tiles:
        raise FixRejected("no_tiles", f"no tile of the map within {view.footprint_m(camera, prior_c2w) + options.prior_uncertainty_m:.0f} m "
                                      f"of the prior position {np.round(prior_c2w[:, 3], 1).tolist()} m (DRB)")
    renderer, keyframe_renderer = view.renderers(tiles)
    t1 = time.perf_counter()
    refined = refine_pose(image, camera, prior_c2w, renderer, options.refine, poll=poll)
    t2 = time.perf_counter()
    appearance = (refined_appearance(refined) if options.keyframe_appearance == APPEARANCE_REFINED
                  else int(options.keyframe_appearance))
    tracker = options.tracker
    guide = Pyramid.build(image, tracker.keyframe.levels, "frame")
    pixels = field_pixels(keyframe_renderer, camera, refined.c2w, appearance, tracker.keyframe.precision)
    keyframe = render_keyframe_polled(pixels, camera, refined.c2w, guide, tracker.keyframe,
                                      options.keyframe_chunk_rays, poll)
    t3 = time.perf_counter()
    alignment = align(keyframe, guide, camera, refined.c2w, (1.0, 0.0), tracker.align, gravity())
    variance = max(alignment.residual_variance, QUANTISATION_VARIANCE)
    covariance_camera = tracker.covariance_inflation * pose_covariance(alignment.hessian, variance)
    _check(alignment, covariance_camera, refined.c2w, options)
    t4 = time.perf_counter()
    timing = {"tiles": t1 - t0, "refine": t2 - t1, "keyframe": t3 - t2, "align": t4 - t3}
    return GlobalFix(alignment.c2w, camera_to_map(covariance_camera, alignment.c2w), refined.final_residual, keyframe,
                     alignment.exposure, appearance, tiles, refined, alignment, {k: 1e3 * v for k, v in timing.items()})
