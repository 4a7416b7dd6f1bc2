"""TDLF refinement vs tracking on the same consecutive frames of a test flight, in one run.

(a) *Refinement*: every frame is refined with :func:`latitude_edge.refine.refine_pose` (method
``latitude``: tangent twist + TDLF, the given preset) from its true pose perturbed by exactly
``start_translation_m`` / ``start_rotation_deg`` (:func:`~latitude_edge.evaluation.perturbation.perturb_pose`,
one seed per frame, also seeding the pixel sampling).

(b) *Tracking*: a :class:`~latitude_edge.tracking.Tracker` starts on the first frame at its true
pose (``track_start="truth"``) or at that frame's refined pose (``"refined"``), its keyframe
rendered through the map there (:func:`~latitude_edge.tracking.render_keyframe`) with the
appearance of a fix (as the daemon would after a global fix: the affine exposure of the aligner
cannot absorb a wrong appearance): for ``"refined"`` the first frame's refinement's, for
``"truth"`` that of a refinement of the first frame started at its true pose (a converged fix;
the perturbed start's may have diverged). It then tracks every following frame from the previous
estimate (motion model), frames stamped ``frame_interval_us`` apart. With ``autopilot``
(:class:`~.autopilot_feed.TrackAutopilot`) the motion model gets the autopilot's ATTITUDE and
LOCAL_POSITION_NED simulated from the true poses with the demo emulator's errors, as the daemon
always has them (tilt, rotation and height priors, delta odometry); without, constant velocity. Keyframe renders (the
start and the inline renewals) are timed and counted apart from the per-frame tracking time.
A failed frame leaves the tracker as it was (as in the daemon) and is counted with its reasons.

Per frame and in total: seconds, errors (metres between camera centres, geodesic degrees;
:func:`latitude_edge.refine.pose_errors`) and FLOPs: the field evaluations the refinement and
the renders really made (:class:`~.flops.FieldEvaluationCounter`) and the tracker's count
(:func:`~.flops.tracked_frame_flops`). Poses are metric DRB c2w (3, 4); times seconds (frame
stamps microseconds). The test flight should be a video (consecutive frames metres apart): the
result states the true motion between frames, which the tracker must bridge.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, TextIO

import numpy as np
import torch

from ..camera import PinholeCamera
from ..dataset import Dataset, ImageRecord
from ..evaluation.images import undistort_image
from ..evaluation.perturbation import perturb_pose
from ..evaluation.plan import OURS
from ..nerf.config import FieldConfig, SamplingConfig
from ..nerf.renderer import MapRenderer
from ..refine import RefineConfig, method_config, pose_errors, preset, refine_pose
from ..tracking import Keyframe, Tracker, TrackerConfig, render_keyframe
from ..tracking.pyramid import Pyramid
from .autopilot_feed import TrackAutopilot
from .flops import PASSES_AUTOGRAD, FieldEvaluationCounter, refinement_cost, tracked_frame_flops

TRACK_STARTS = ("truth", "refined")


@dataclass(frozen=True)
class RefineVsTrackSettings:
    """What to run: the first ``frames`` frames (>= 2), the refinement ``refine`` config (its
    seed is replaced by ``seed + frame index``), the start error of the refinement, the
    ``tracker`` config, how the tracker starts (:data:`TRACK_STARTS`), the frame spacing and the
    simulated ``autopilot`` (``None``: none)."""

    frames: int = 5
    refine: RefineConfig = field(default_factory=lambda: preset("edge"))
    start_translation_m: float = 8.0
    start_rotation_deg: float = 8.0
    seed: int = 0
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    track_start: str = "truth"
    frame_interval_us: int = 100_000
    autopilot: TrackAutopilot | None = None

    def __post_init__(self) -> None:
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 2:
            raise ValueError(f"frames: expected an integer >= 2 (one to start tracking, one to track), got {self.frames!r}")
        if self.track_start not in TRACK_STARTS:
            raise ValueError(f"track_start: expected one of {list(TRACK_STARTS)}, got {self.track_start!r}")
        if not self.frame_interval_us > 0:
            raise ValueError(f"frame_interval_us: expected a positive number of microseconds, got {self.frame_interval_us!r}")


class _TimedSource:
    """A tracker keyframe source rendering through the map, recording each render's seconds and
    field FLOPs (``renders``: a list of ``(seconds, flops, rays)``)."""

    def __init__(self, renderer: MapRenderer, appearance: Any, config: TrackerConfig) -> None:
        self._render = functools.partial(render_keyframe, renderer, appearance=appearance, config=config.keyframe)
        self._model = renderer.model
        self.renders: list[tuple[float, float, int]] = []

    def __call__(self, camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid) -> Keyframe:
        t0 = time.perf_counter()
        with FieldEvaluationCounter(self._model) as counter:
            keyframe = self._render(camera, c2w, guide)
        self.renders.append((time.perf_counter() - t0, counter.flops, keyframe.rays))
        return keyframe


def frame_images(dataset: Dataset, records: list[ImageRecord]) -> tuple[list[np.ndarray], PinholeCamera]:
    """float32 (H, W, 3) images in [0, 1] of ``records`` (undistorted as the evaluation does,
    :func:`~latitude_edge.evaluation.images.undistort_image`) and their common ideal pinhole
    camera; all must share one camera."""
    camera = records[0].camera
    if any(r.camera != camera for r in records):
        raise ValueError(f"{dataset.root}: the frames do not share one camera; tracking needs a single calibration")
    undistorted = [undistort_image(dataset.load_rgb(r), camera) for r in records]
    return [image for image, _ in undistorted], undistorted[0][1]


def run_refine_vs_track(dataset: Dataset, renderer: MapRenderer, split: str, settings: RefineVsTrackSettings,
                        progress: TextIO | None = None) -> dict[str, Any]:
    """Run (a) and (b) on the first ``settings.frames`` frames of ``split``; a JSON-ready dict:
    ``frames`` (per-frame rows), ``refine`` / ``track`` (summaries), ``speed_ratio``,
    ``paper_cost`` (the paper preset's FLOPs and their time at the measured rate), ``motion``
    (true motion between frames) and ``notes``."""
    out = progress if progress is not None else sys.stderr
    records = list(dataset.split(split))[: settings.frames]
    if len(records) < 2:
        raise ValueError(f"{dataset.root}: split {split!r} has {len(records)} frame(s); refine-vs-track needs at least 2")
    images, camera = frame_images(dataset, records)
    truths = [r.c2w_metric for r in records]
    refined = _refine_frames(renderer, camera, images, records, truths, settings, out)
    if settings.track_start == "truth":
        start, fix = truths[0], refine_pose(images[0], camera, truths[0], renderer, method_config(OURS, settings.refine))
        track_appearance = fix.appearance
        print(f"bench track: appearance from a refinement of frame 0 started at its true pose "
              f"(ended {pose_errors(fix.c2w, truths[0])[0]:.3f} m off)", file=out, flush=True)
    else:
        start, track_appearance = refined[0]["c2w_final"], refined[0]["appearance"]
    appearance = _appearance(track_appearance)
    tracked, source, start_s = _track_frames(renderer, camera, images, truths, start, appearance, settings, out)
    rows = [{"name": r.name, "refine": {k: v for k, v in a.items() if k not in ("c2w_final", "appearance")}, "track": b}
            for r, a, b in zip(records, refined, [None] + tracked)]
    refine_summary = _refine_summary(refined)
    track_summary = _track_summary(tracked, source, start_s)
    motion = _motion(truths, settings.tracker)
    return {"frames": rows, "refine": refine_summary, "track": track_summary,
            "speed_ratio": {"per_frame": refine_summary["seconds_mean"] / track_summary["seconds_mean"],
                            "with_renewals": refine_summary["seconds_mean"] / track_summary["seconds_with_renewals_mean"]},
            "paper_cost": _paper_cost(renderer, refine_summary["achieved_gflops"]),
            "motion": motion, "track_appearance": track_appearance, "camera": f"{camera.width}x{camera.height}",
            "settings": {"frames": len(records), "refine": settings.refine.to_dict(),
                         "start_translation_m": settings.start_translation_m, "start_rotation_deg": settings.start_rotation_deg,
                         "seed": settings.seed, "track_start": settings.track_start,
                         "frame_interval_us": settings.frame_interval_us,
                         "autopilot": None if settings.autopilot is None else settings.autopilot.noise.to_dict(),
                         "tracker": asdict(settings.tracker),
                         "keyframe": asdict(settings.tracker.keyframe), "align_iterations": list(settings.tracker.align.iterations)},
            "notes": _notes(tracked, motion, settings)}


def _refine_frames(renderer: MapRenderer, camera: PinholeCamera, images: list[np.ndarray], records: list[ImageRecord],
                   truths: list[np.ndarray], settings: RefineVsTrackSettings, out: TextIO) -> list[dict[str, Any]]:
    config = method_config(OURS, settings.refine)
    rows = []
    for i, (record, image, truth) in enumerate(zip(records, images, truths)):
        start = perturb_pose(truth, settings.start_translation_m, settings.start_rotation_deg, settings.seed + i).c2w
        t0, r0 = pose_errors(start, truth)
        with FieldEvaluationCounter(renderer.model) as counter:
            result = refine_pose(image, camera, start, renderer, config.replace(seed=settings.seed + i))
        dt, dr = pose_errors(result.c2w, truth)
        rows.append({"initial_translation_m": t0, "initial_rotation_deg": r0, "translation_m": dt, "rotation_deg": dr,
                     "seconds": result.wall_time_s, "steps": result.steps, "stop_reason": result.stop_reason,
                     "flops": counter.flops, "field_samples": counter.samples, "c2w_final": result.c2w,
                     "appearance": result.appearance})
        print(f"bench refine [{i + 1}/{len(records)}] {record.name}: {t0:.2f} m {r0:.2f} deg -> {dt:.3f} m {dr:.3f} deg, "
              f"{result.steps} steps, {result.wall_time_s:.1f} s", file=out, flush=True)
    return rows


def _appearance(refined: dict[str, Any]) -> int | torch.Tensor:
    """What the first frame's refinement rendered with (:meth:`Appearance.to_dict` form): its
    vector, else its embedding index."""
    if refined["vector"] is not None:
        return torch.tensor(refined["vector"], dtype=torch.float32)
    return int(refined["index"])


def _track_frames(renderer: MapRenderer, camera: PinholeCamera, images: list[np.ndarray], truths: list[np.ndarray],
                  start: np.ndarray, appearance: int | torch.Tensor, settings: RefineVsTrackSettings,
                  out: TextIO) -> tuple[list[dict[str, Any]], _TimedSource, float]:
    source = _TimedSource(renderer, appearance, settings.tracker)
    times = [i * settings.frame_interval_us for i in range(len(images))]
    autopilot = None if settings.autopilot is None else settings.autopilot.simulate(truths, times, settings.seed)
    tracker = Tracker(camera, source, settings.tracker, None if autopilot is None else settings.autopilot.motion_model())
    if autopilot is not None:
        autopilot.feed(tracker.motion, 0)
    t0 = time.perf_counter()
    tracker.start(0, images[0], start)
    start_s = time.perf_counter() - t0
    rows = []
    for i in range(1, len(images)):
        if autopilot is not None:
            autopilot.feed(tracker.motion, i)
        keyframe, renders = tracker.keyframe, len(source.renders)
        t0 = time.perf_counter()
        result = tracker.track(times[i], images[i])
        seconds = time.perf_counter() - t0
        render_s = sum(s for s, _, _ in source.renders[renders:])
        dt, dr = pose_errors(result.c2w if result.ok else result.candidate_c2w, truths[i])  # the reported pose
        rows.append({"ok": result.ok, "failures": list(result.failures), "translation_m": dt, "rotation_deg": dr,
                     "seconds": seconds - render_s, "renewed": result.keyframe_renewed, "render_seconds": render_s,
                     "flops": tracked_frame_flops(keyframe, result, (camera.width, camera.height)),
                     "iterations": list(result.alignment.iterations), "rms": result.alignment.rms,
                     "points": result.alignment.points})
        print(f"bench track [{i}/{len(images) - 1}]: {'ok' if result.ok else 'FAILED ' + ','.join(result.failures)}, "
              f"{dt:.3f} m {dr:.3f} deg, {1e3 * (seconds - render_s):.1f} ms"
              f"{f' + keyframe {render_s:.2f} s' if result.keyframe_renewed else ''}", file=out, flush=True)
    return rows, source, start_s


def _stats(values: list[float]) -> dict[str, float | None]:
    v = np.asarray(values, dtype=np.float64)
    if not v.size:
        return {"mean": None, "median": None, "max": None}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max())}


def _refine_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    seconds = sum(r["seconds"] for r in rows)
    flops = sum(r["flops"] for r in rows)
    return {"poses": len(rows), "seconds_mean": seconds / len(rows), "seconds_median": float(np.median([r["seconds"] for r in rows])),
            "steps_mean": float(np.mean([r["steps"] for r in rows])),
            "translation_m": _stats([r["translation_m"] for r in rows]), "rotation_deg": _stats([r["rotation_deg"] for r in rows]),
            "flops_per_pose": flops / len(rows), "achieved_gflops": flops / seconds * 1e-9}


def _track_summary(rows: list[dict[str, Any]], source: _TimedSource, start_s: float) -> dict[str, Any]:
    ok = [r for r in rows if r["ok"]]
    failures: dict[str, int] = {}
    for r in rows:
        for f in r["failures"]:
            failures[f] = failures.get(f, 0) + 1
    seconds = sum(r["seconds"] for r in rows)
    flops = sum(r["flops"] for r in rows)
    render_s, render_flops, render_rays = zip(*source.renders)
    renewal_s = sum(render_s[1:])
    return {"frames": len(rows), "accepted": len(ok), "failures": failures,
            "seconds_mean": seconds / len(rows), "seconds_median": float(np.median([r["seconds"] for r in rows])),
            "seconds_with_renewals_mean": (seconds + renewal_s) / len(rows),
            "translation_m": _stats([r["translation_m"] for r in ok]), "rotation_deg": _stats([r["rotation_deg"] for r in ok]),
            "flops_per_frame": flops / len(rows), "achieved_gflops": flops / seconds * 1e-9,
            "keyframe_start_seconds": start_s, "renewals": len(source.renders) - 1,
            "renewal_seconds_mean": renewal_s / (len(source.renders) - 1) if len(source.renders) > 1 else None,
            "keyframe_rays_mean": float(np.mean(render_rays)), "keyframe_flops_mean": float(np.mean(render_flops)),
            "keyframe_seconds_mean": float(np.mean(render_s))}


def _paper_cost(renderer: MapRenderer, achieved_gflops: float) -> list[dict[str, Any]]:
    """The paper preset through this map's cells (frozen field) and as published (upstream's 8 x
    256 field, weights not frozen), in FLOPs and in seconds at the edge run's achieved rate."""
    cell = renderer.model.cells[0].config
    rows = [("edge preset, this map's field", refinement_cost(cell, preset("edge"), renderer.sampling)),
            ("paper preset, this map's field", refinement_cost(cell, preset("paper"), renderer.sampling)),
            ("paper preset, upstream 8x256 field as published",
             refinement_cost(FieldConfig.paper(1), preset("paper"), SamplingConfig(), passes=PASSES_AUTOGRAD, as_upstream=True))]
    return [{"what": what, **cost.to_dict(), "seconds_at_achieved_rate": cost.flops_per_pose / (achieved_gflops * 1e9)}
            for what, cost in rows]


def _motion(truths: list[np.ndarray], tracker: TrackerConfig) -> dict[str, Any]:
    steps = [pose_errors(b, a) for a, b in zip(truths, truths[1:])]
    return {"translation_m": _stats([s[0] for s in steps]), "rotation_deg": _stats([s[1] for s in steps]),
            "tracker_gate_m": tracker.gate_translation_m, "tracker_gate_deg": tracker.gate_rotation_deg}


def _notes(tracked: list[dict[str, Any]], motion: dict[str, Any], settings: RefineVsTrackSettings) -> list[str]:
    notes = []
    if motion["translation_m"]["median"] > motion["tracker_gate_m"] or motion["rotation_deg"]["median"] > motion["tracker_gate_deg"]:
        notes.append(f"the frames are not a video: the median true motion between frames ({motion['translation_m']['median']:.1f} m, "
                     f"{motion['rotation_deg']['median']:.1f} deg) exceeds the tracker's prior gate "
                     f"({motion['tracker_gate_m']:g} m, {motion['tracker_gate_deg']:g} deg)")
    if not any(r["ok"] for r in tracked):
        notes.append("no frame was tracked: the frames may be too far apart for frame-to-frame tracking "
                     "(see the true motion between frames) or the map too far from the images")
    if settings.track_start == "truth":
        notes.append("tracking started at the first frame's true pose (its refinement error is not inherited), with the "
                     "appearance of a refinement started there")
    notes.append("the tracker had the autopilot's attitude and delta odometry, simulated from the true poses with the demo "
                 "emulator's errors" if settings.autopilot is not None else
                 "the tracker had no autopilot samples (constant velocity, no tilt / rotation / height prior), unlike the daemon")
    return notes
