"""Runs planned trials (:mod:`.plan`) against a map and a dataset, one :class:`TrialRecord` each.

A trial loads its image (undistorted when the camera has distortion), builds its initial pose
(the regressor's prior for Table I, else :func:`~.perturbation.perturb_pose` of the truth) and
refines it with :func:`latitude_edge.refine.refine_pose` under the trial's method (the base
preset switched by :func:`latitude_edge.refine.method_config`, with the trial's seed and
alpha0). The regressor row of Table I is the prior itself. Poses are metric DRB c2w (3, 4).
Progress goes to ``progress`` (stderr by default), one line per trial with an ETA.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Protocol, TextIO

import numpy as np

from ..camera import PinholeCamera
from ..dataset import Dataset
from ..nerf.renderer import MapRenderer
from ..prior import PriorEstimate
from ..refine import RefineConfig, RefineResult, method_config, pose_errors, refine_pose
from .images import UNDISTORT_NOTE, undistort_image
from .perturbation import perturb_pose
from .plan import TrialSpec
from .records import ErrorCurve, TrialRecord

#: ``TrialRecord.stop_reason`` of the regressor row (no refinement).
STOP_PRIOR = "prior"


class Prior(Protocol):
    """What Table I needs from :class:`latitude_edge.prior.PosePrior`."""

    def predict(self, rgb: np.ndarray) -> PriorEstimate: ...


def trial_config(spec: TrialSpec, base: RefineConfig) -> RefineConfig:
    """``base`` switched to the trial's method, seeded with its seed, with its alpha0 if set."""
    config = method_config(spec.method, base).replace(seed=spec.seed)
    return config if spec.alpha0 is None else config.replace(alpha0=spec.alpha0)


class TrialRunner:
    """Runs trials on ``dataset`` images through ``renderer`` with the ``base`` refinement config.

    ``prior`` is needed for Table I trials only. Images and priors are computed once per image.
    Progress lines go to ``progress`` (``None``: the current ``sys.stderr``).
    """

    def __init__(self, dataset: Dataset, renderer: MapRenderer, base: RefineConfig, prior: Prior | None = None,
                 progress: TextIO | None = None) -> None:
        self.dataset = dataset
        self.renderer = renderer
        self.base = base
        self.prior = prior
        self._progress = progress if progress is not None else sys.stderr
        self._images: dict[str, tuple[np.ndarray, PinholeCamera, list[str]]] = {}
        self._priors: dict[str, tuple[np.ndarray, float]] = {}

    def run(self, specs: Sequence[TrialSpec], done: dict[str, TrialRecord] | None = None,
            on_record: Callable[[TrialRecord], None] | None = None) -> list[TrialRecord]:
        """Records of ``specs`` in order; those in ``done`` (by key) are reused, not rerun.
        ``on_record`` is called with every new record as soon as it is finished."""
        done = done or {}
        todo = sum(s.key not in done for s in specs)
        out, ran, spent = [], 0, 0.0
        if todo < len(specs):
            print(f"eval: {len(specs) - todo} of {len(specs)} trials already done, resuming", file=self._progress, flush=True)
        for spec in specs:
            if spec.key in done:
                out.append(done[spec.key])
                continue
            t0 = time.perf_counter()
            record = self.run_one(spec)
            spent += time.perf_counter() - t0
            ran += 1
            out.append(record)
            if on_record is not None:
                on_record(record)
            self._report(ran, todo, spent, record)
        return out

    def run_one(self, spec: TrialSpec) -> TrialRecord:
        """Run one trial (see the module docstring)."""
        truth = self.dataset.record(spec.image).c2w_metric
        image, camera, notes = self._image(spec.image)
        if spec.translation_m is None:
            start, prior_seconds = self._prior_pose(spec.image)
            if spec.method == "regressor":
                t0, r0 = pose_errors(start, truth)
                return TrialRecord(spec, truth.tolist(), start.tolist(), start.tolist(), t0, r0, t0, r0, prior_seconds, 0,
                                   STOP_PRIOR, None, None, list(notes))
        else:
            start = perturb_pose(truth, spec.translation_m, float(spec.rotation_deg or 0.0), spec.seed, spec.direction).c2w
        t0, r0 = pose_errors(start, truth)
        result = refine_pose(image, camera, start, self.renderer, trial_config(spec, self.base))
        t1, r1 = pose_errors(result.c2w, truth)
        return TrialRecord(spec, truth.tolist(), start.tolist(), result.c2w.tolist(), t0, r0, t1, r1,
                           result.wall_time_s, result.steps, result.stop_reason, result.initial_residual,
                           result.final_residual, list(notes) + list(result.notes), error_curve(result, truth))

    def _image(self, name: str) -> tuple[np.ndarray, PinholeCamera, list[str]]:
        """float32 (H, W, 3) RGB in [0, 1], its undistorted camera, and notes."""
        if name not in self._images:
            record = self.dataset.record(name)
            rgb, camera = undistort_image(self.dataset.load_rgb(record), record.camera)
            self._images[name] = (rgb, camera, [UNDISTORT_NOTE] if record.camera.has_distortion else [])
        return self._images[name]

    def _prior_pose(self, name: str) -> tuple[np.ndarray, float]:
        """The prior's metric c2w (3, 4) for image ``name`` and the seconds ``predict`` took."""
        if self.prior is None:
            raise ValueError("Table I needs a pose regressor (prior) to start from; none was given")
        if name not in self._priors:
            rgb = self._image(name)[0]
            t0 = time.perf_counter()
            estimate = self.prior.predict(rgb)
            self._priors[name] = (np.asarray(estimate.c2w_metric, dtype=np.float64), time.perf_counter() - t0)
        return self._priors[name]

    def _report(self, ran: int, todo: int, spent: float, r: TrialRecord) -> None:
        eta = spent / ran * (todo - ran)
        print(f"eval [{ran}/{todo}] {r.spec.key}: {r.initial_translation_m:.2f} m {r.initial_rotation_deg:.2f} deg -> "
              f"{r.final_translation_m:.3f} m {r.final_rotation_deg:.3f} deg, {r.steps} steps ({r.stop_reason}), "
              f"{r.seconds:.1f} s; eta {eta / 60:.1f} min", file=self._progress, flush=True)


def error_curve(result: RefineResult, truth: np.ndarray) -> ErrorCurve:
    """The refinement's per-step losses and the errors (m, deg) of its recorded poses from ``truth``."""
    errors = [pose_errors(p, truth) for p in result.history.poses]
    return ErrorCurve(list(result.history.losses), list(result.history.pose_steps),
                      [e[0] for e in errors], [e[1] for e in errors])
