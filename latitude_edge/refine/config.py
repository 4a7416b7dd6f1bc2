"""Configuration of one photometric pose refinement, and the named presets.

A :class:`RefineConfig` fixes the budget (steps, rays per step, samples per ray), the
optimiser (Adam, learning rate and its decay), the pose parametrisation, the band schedule
(TDLF and its variants), pixel sampling, the query image's appearance and the stopping rule.
Lengths are metres; ``None`` for a map-dependent length means "derived from the map's
``pose_scale_factor``" as each field says.

Presets (:data:`PRESETS`): ``paper`` (LATITUDE as published: 500 steps x 2048 rays x 256+512
samples, TDLF alpha0 = 40 % of L updated every 50 steps, translation in normalised units as
upstream) and ``edge`` (300 steps x 256 rays, TDLF updated every 20 steps, lr decayed 0.8x per 60
steps). Why the edge preset differs, as measured on the demo map and test flight:

- translation in 30 m units (about half the survey altitude), so that an Adam step (lr 0.01:
  0.3 m) shifts the image about as much as a rotation step (0.01 rad); in normalised units
  (169 m, 1.7 m per step) 4 m starts ended 25-36 m away;
- 30 appearance warm-up steps: the test-flight lighting is outside the survey's, and without
  them the pose absorbed the colour error;
- 32+32 samples per ray until step 150, the map's own after: started at the truth, 32+32
  throughout drifted to 0.58 m / 0.40 deg, the map's 64+64 from step 200 to 0.19 m / 0.19 deg;
- early stop on the pose alone, after 200 steps: with 256 rays the loss is too noisy for the
  plateau rule, which stopped 4 m starts at ~1 m.

``thorough`` is the edge refinement stretched over three times the steps (900; learning rate,
bands and samples per ray follow the same curve, :meth:`RefineConfig.stretched`) with twice the
rays (512), returning the mean pose of its last 90 steps; about six times the edge time, for
offline evaluation and any fix without a deadline. From 8 m + 8 deg on the demo map, edge runs
were still descending at step 300 (000000: 8 m -> 2.8 m, moving ~0.3 m per 30 steps; 000047
0.17 m); stretched, 000047's iterates wandered 0.04-0.2 m about the truth over the last 300
steps, and their mean over the last 90 was 0.02 m / 0.03 deg from it where the last iterate was
0.10 m.

``polished`` is ``thorough`` followed by up to 16 Levenberg-Marquardt iterations (4 on the
appearance alone) on 8192 fixed pixels (:mod:`latitude_edge.refine.polish`): the thorough
preset's iterates stop 0.2-0.4 m off along a low-curvature shift-and-turn direction that Adam's
per-coordinate steps crawl along. From 8 m + 8 deg on eight demo-map test images the mean error
went from 0.23 m / 0.19 deg (thorough) to 0.19 m / 0.15 deg, at 600-850 s per refinement on one
thread here (20-30 s per polish iteration).

``robust`` is ``polished`` with the polish on Cauchy's cost (scale 0.1 on a pixel's RGB error
norm, about the demo map's typical error) instead of least squares. Started at the true pose of
eight demo-map test images, the least-squares polish walks 0.120 m mean away from it, to where
the map's error is least; the Cauchy one 0.083 m (docs/results/demo-map/floor/). From
8 m + 8 deg on the eight standard starts the polished preset ended at 0.127 m / 0.105 deg mean
and ``robust`` at 0.092 m / 0.078 deg, in 433-620 s per refinement on one thread. It sharpens
a converged start only: of four fresh starts, two did not converge (4.0 and 11.5 m).

``searched`` is ``robust`` after a search over the start's pitch and yaw (+-12 deg in 3 deg
steps, 81 candidates on 512 pixels, :mod:`latitude_edge.refine.start_search`). The two fresh
starts that ``robust`` lost were shifted and turned the same way (7 m right and looking 7 deg
right, on the plaza image 000000), which misplaces the view by about twice what either does
alone; the search turned them by 12 and 9 deg and they ended at 0.13 and 0.04 m. Over the
twelve starts ``searched`` ends at 0.106 m / 0.090 deg mean, every one within 0.23 m, where
``robust`` averaged 1.37 m; on the eight standard starts 0.115 m against ``robust``'s 0.092 m,
as the search changes every later pixel draw and with them where the polish's minimum lies
(docs/results/localisation-eval/start-search/). 527-904 s per refinement on one thread here.
Its polish stays at 8192 pixels: 16384 ended the same twelve at 0.102 m / 0.085 deg, for twice
the polish's cost.

On the shared two-core development machine one edge step through a 4x128 cell took 0.12-0.35 s
with one torch thread (load-dependent): 40-100 s per refinement.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ..nerf.band_schedules import BandSchedule

PARAMETRISATIONS = ("tangent", "matrix")
SAMPLINGS = ("random", "interest_regions")
KEYPOINTS = ("sift", "gradient")
APPEARANCES = ("optimise", "mean", "best", "index")


@dataclass(frozen=True)
class RefineConfig:
    """Everything that steers :func:`latitude_edge.refine.refine_pose`.

    Budget: ``steps`` Adam steps of ``rays_per_step`` pixels each; ``coarse_samples`` /
    ``fine_samples`` per ray (``None``: the map's :class:`~latitude_edge.nerf.config.SamplingConfig`);
    from step ``precise_from_step`` on (``None``: never) the map's own samples per ray instead,
    which the reported residuals then use too (fewer samples are cheaper while the bands open
    but bias the converged pose).

    Optimiser: learning rate at step k is ``lr * lr_decay_base ** (k / lr_decay_steps)``
    (upstream: 0.01 * 0.8^(k/100)), for the pose and (if optimised) the appearance vector
    (``appearance_lr`` before decay). ``translation_unit_m``: metres per unit of the translation
    variables (``None``: the map's ``pose_scale_factor``, i.e. normalised units as upstream, so
    that an Adam step of ~lr moves the camera ~lr normalised units whatever the map's scale).

    ``parametrisation``: ``"tangent"`` (LATITUDE: a twist xi = (v, w), T = exp(xi) T0 in
    world-frame axes about the initial camera centre) or ``"matrix"`` (iNeRF baseline / upstream
    ``--inerf``: the 12 raw entries of the 3x4 c2w, rotation unconstrained while optimising).

    ``schedule``: a :class:`~latitude_edge.nerf.band_schedules.BandSchedule` kind (``"tdlf"``,
    ``"upstream"``, ``"barf"``, ``"full"``) over ``steps``, with ``alpha0`` (``None``: the
    schedule's default, 0.4 L for tdlf) and ``band_update_every`` steps between updates; it
    drives both the xyz and the direction encodings of every cell.

    ``sampling``: ``"random"`` pixels or ``"interest_regions"`` (``keypoints`` SIFT or gradient
    maxima, at most ``max_keypoints``, dilated with a ``dilation_kernel`` square kernel
    ``dilation_iterations`` times; no keypoints -> random, noted in the result).

    ``appearance``: ``"optimise"`` (a free vector initialised at the mean of the selected cells'
    embeddings, optimised jointly), ``"mean"`` (that mean, frozen), ``"best"`` (the training
    embedding, among ``appearance_candidates`` evenly spaced ones, with the lowest residual at
    the initial pose) or ``"index"`` (``appearance_index``). In ``optimise`` mode,
    ``appearance_warmup_steps`` Adam steps (``appearance_lr``, same pixel budget, bands of step
    0) first fit the vector alone at the initial pose: a query under other lighting (exposure,
    white balance) otherwise starts with a colour error that the pose absorbs by moving to a
    wrongly lit but better-matching place before the appearance catches up.

    Cells: those whose centroid lies within ``cell_radius_m`` (horizontally) of the current
    estimate, always including the nearest (``None``: half the map's ``pose_scale_factor``),
    re-selected every step (:meth:`MapRenderer.cells_near`).

    Stopping: always at ``steps``; with ``convergence`` also, at full bandwidth and not before
    ``min_steps``, once the pose moved less than ``converge_translation_m`` and
    ``converge_rotation_deg`` over the last ``converge_window`` steps, or (``converge_loss_rel``
    not ``None``) once the mean loss of the last window is not ``converge_loss_rel`` (a
    fraction) below that of the window before (:mod:`latitude_edge.refine.stopping`).

    Result: with ``average_last_steps`` N > 0 the returned pose is the mean
    (:func:`~latitude_edge.refine.parametrisation.mean_pose`) of the poses after the last N steps
    taken (all of them if fewer), Polyak-Ruppert averaging: with a few hundred rays per step the
    converged iterates wander about the minimum; 0: the last pose.

    Start search (not in the paper): with ``start_search_deg`` > 0, before the appearance warm-up,
    turns of the initial pose about its camera x and y axes on a grid of ``start_search_step_deg``
    steps within +-``start_search_deg`` are scored at the first band mask on
    ``start_search_rays`` fixed random pixels, by a lighting-invariant error, and the refinement
    starts from the best (:mod:`latitude_edge.refine.start_search`); 0: the initial pose as given.

    Polish: with ``polish_iterations`` > 0 that pose (and an optimised appearance vector) is then
    refined by Levenberg-Marquardt on ``polish_rays`` fixed random pixels at full bandwidth, with
    the samples per ray the reported residuals use (:mod:`latitude_edge.refine.polish`), the first
    ``polish_appearance_iterations`` moving the appearance alone; it stops early once no damping
    lowers the error. ``polish_robust_scale``: ``None`` for least squares, else the Cauchy scale
    (colour units, on a pixel's RGB error norm) of an iteratively reweighted polish that lets
    pixels the map renders badly pull less. The same for every method, so the ablation rows stay
    comparable.

    Reporting: residuals before / after on ``eval_rays`` fixed random pixels (``None``:
    ``rays_per_step``) at full bandwidth; the pose is recorded every ``pose_every`` steps.
    ``seed`` seeds the pixel sampling.
    """

    steps: int = 500
    rays_per_step: int = 2048
    coarse_samples: int | None = None
    fine_samples: int | None = None
    precise_from_step: int | None = None
    lr: float = 0.01
    lr_decay_base: float = 0.8
    lr_decay_steps: float = 100.0
    translation_unit_m: float | None = None
    parametrisation: str = "tangent"
    schedule: str = "tdlf"
    alpha0: float | None = None
    band_update_every: int = 50
    sampling: str = "random"
    keypoints: str = "sift"
    max_keypoints: int = 1024
    dilation_kernel: int = 3
    dilation_iterations: int = 1
    appearance: str = "optimise"
    appearance_index: int | None = None
    appearance_lr: float = 0.02
    appearance_warmup_steps: int = 0
    appearance_candidates: int = 16
    cell_radius_m: float | None = None
    convergence: bool = False
    converge_window: int = 25
    converge_translation_m: float = 0.01
    converge_rotation_deg: float = 0.05
    converge_loss_rel: float | None = 0.01
    min_steps: int = 0
    average_last_steps: int = 0
    start_search_deg: float = 0.0
    start_search_step_deg: float = 3.0
    start_search_rays: int = 512
    polish_iterations: int = 0
    polish_appearance_iterations: int = 4
    polish_rays: int = 8192
    polish_robust_scale: float | None = None
    eval_rays: int | None = None
    pose_every: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "rays_per_step", "band_update_every", "max_keypoints", "dilation_kernel",
                     "appearance_candidates", "converge_window", "pose_every", "polish_rays",
                     "start_search_rays"):
            _check_int(name, getattr(self, name), 1)
        for name in ("dilation_iterations", "min_steps", "seed", "appearance_warmup_steps", "average_last_steps",
                     "polish_iterations", "polish_appearance_iterations"):
            _check_int(name, getattr(self, name), 0)
        for name in ("coarse_samples", "fine_samples", "eval_rays", "appearance_index", "precise_from_step"):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), 2 if name == "coarse_samples" else (1 if name == "eval_rays" else 0))
        for name in ("lr", "lr_decay_base", "lr_decay_steps", "appearance_lr", "converge_translation_m", "converge_rotation_deg",
                     "start_search_step_deg"):
            _check_positive(name, getattr(self, name))
        if self.start_search_deg != 0:
            _check_positive("start_search_deg", self.start_search_deg)
        for name in ("translation_unit_m", "cell_radius_m", "converge_loss_rel", "polish_robust_scale"):
            if getattr(self, name) is not None:
                _check_positive(name, getattr(self, name))
        for name, allowed in (("parametrisation", PARAMETRISATIONS), ("schedule", BandSchedule.KINDS),
                              ("sampling", SAMPLINGS), ("keypoints", KEYPOINTS), ("appearance", APPEARANCES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"refine.{name}: expected one of {list(allowed)}, got {getattr(self, name)!r}")
        if self.appearance == "index" and self.appearance_index is None:
            raise ValueError("refine.appearance_index: required when refine.appearance is 'index'")
        self.band_schedule()  # validates alpha0 / update_every against the schedule

    def band_schedule(self) -> BandSchedule:
        """The band schedule over this run's ``steps``."""
        return BandSchedule(self.schedule, self.steps, self.alpha0, self.band_update_every)

    def replace(self, **changes: Any) -> "RefineConfig":
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)

    def with_steps(self, steps: int) -> "RefineConfig":
        """A copy with a budget of ``steps`` Adam steps; ``min_steps`` and ``band_update_every``
        are capped at it, so a short budget stays valid (the TDLF schedule still updates), and
        ``precise_from_step`` keeps its share of the budget."""
        precise = None if self.precise_from_step is None else round(self.precise_from_step * steps / self.steps)
        return self.replace(steps=steps, min_steps=min(self.min_steps, steps),
                            band_update_every=min(self.band_update_every, steps), precise_from_step=precise)

    def stretched(self, factor: int) -> "RefineConfig":
        """The same refinement over ``factor`` times the steps: every step-counted setting
        (``steps``, ``lr_decay_steps``, ``band_update_every``, ``precise_from_step``,
        ``min_steps``) multiplied by ``factor``, so that step k * factor of the copy has the
        learning rate, bands and samples per ray of step k of this one. Rays per step, the
        appearance warm-up and the convergence window are kept."""
        _check_int("stretch factor", factor, 1)
        precise = None if self.precise_from_step is None else self.precise_from_step * factor
        return self.replace(steps=self.steps * factor, lr_decay_steps=self.lr_decay_steps * factor,
                            band_update_every=self.band_update_every * factor, precise_from_step=precise,
                            min_steps=self.min_steps * factor)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "refine") -> "RefineConfig":
        """Inverse of :meth:`to_dict`; missing keys take the defaults, unknown keys are errors."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}")
        try:
            return cls(**d)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None


def _check_int(name: str, v: Any, minimum: int) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
        raise ValueError(f"refine.{name}: expected an integer >= {minimum}, got {v!r}")


def _check_positive(name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v != v or v == float("inf"):
        raise ValueError(f"refine.{name}: expected a positive finite number, got {v!r}")


#: Named budgets. ``edge`` is sized for two CPU cores and the edge field profile (4x128).
PRESETS: dict[str, RefineConfig] = {
    "paper": RefineConfig(steps=500, rays_per_step=2048, coarse_samples=256, fine_samples=512),
    "edge": RefineConfig(steps=300, rays_per_step=256, coarse_samples=32, fine_samples=32, band_update_every=20,
                         lr_decay_steps=60.0, translation_unit_m=30.0, appearance_warmup_steps=30,
                         appearance_lr=0.05, convergence=True, converge_window=20, converge_loss_rel=None,
                         min_steps=200, precise_from_step=150),
}
PRESETS["thorough"] = PRESETS["edge"].stretched(3).replace(rays_per_step=512, average_last_steps=90)
PRESETS["polished"] = PRESETS["thorough"].replace(polish_iterations=16)
PRESETS["robust"] = PRESETS["polished"].replace(polish_robust_scale=0.1)
PRESETS["searched"] = PRESETS["robust"].replace(start_search_deg=12.0)


def preset(name: str, **overrides: Any) -> RefineConfig:
    """The preset ``name`` (a key of :data:`PRESETS`) with ``overrides`` applied."""
    if name not in PRESETS:
        raise ValueError(f"refine preset: expected one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name].replace(**overrides)
