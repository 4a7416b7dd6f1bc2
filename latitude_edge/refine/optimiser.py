"""Photometric pose refinement against a Mega-NeRF map (LATITUDE, paper §IV-C).

Given an observed, undistorted image, its camera and an initial metric c2w, Adam minimises the
photometric loss of eq. 5 (MSE over sampled pixels, colours in [0, 1]) through
:meth:`MapRenderer.render_pixels`, with the field frozen and rendered deterministically
(``training=False``: no jitter, no sigma noise; pixel centres at +0.5), only through the cells
near the current estimate, and with the positional encodings of every cell masked by a band
schedule (the TDLF of eq. 9-10 by default). The baselines are configurations of the same loop
(:mod:`latitude_edge.refine.baselines`).
"""

from __future__ import annotations

import contextlib
import copy
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np
import torch

from ..camera import PinholeCamera
from ..nerf.renderer import MapRenderer
from .appearance import Appearance, choose_appearance
from .config import RefineConfig
from .metrics import photometric_mse
from .parametrisation import make_parametrisation, mean_pose
from .pixel_sampling import PixelSampler
from .polish import polish_pose
from .result import STOP_MAX_STEPS, RefineHistory, RefineResult
from .start_search import search_start
from .stopping import ConvergenceMonitor

#: ``progress(step, loss)`` is called after every step when given; the appearance warm-up's steps
#: come first, numbered ``-appearance_warmup_steps`` .. ``-1``.
ProgressCallback = Callable[[int, float], None]
#: ``poll()`` is called before each unit of work (an Adam step, a residual on the eval pixels, a
#: start-search candidate, a 1024-ray chunk of a polish cost or Jacobian), so the longest gap is
#: one such unit; it may raise to abort the refinement (the daemon's shutdown) and tells the
#: daemon's watchdog the refinement advances.
PollCallback = Callable[[], None]


def refine_pose(image: np.ndarray, camera: PinholeCamera, c2w_init: np.ndarray, renderer: MapRenderer,
                config: RefineConfig = RefineConfig(), progress: ProgressCallback | None = None,
                poll: PollCallback | None = None) -> RefineResult:
    """Refine ``c2w_init`` so that renders through ``renderer`` match ``image``.

    ``image``: (H, W, 3) float32 RGB in [0, 1], undistorted, H x W = ``camera`` size.
    ``camera``: this image's own pinhole intrinsics (fx != fy allowed). ``c2w_init``: metric
    c2w (3, 4) in the map's DRB frame (camera x right, y up, z back). ``config`` fixes budget,
    method and stopping. ``progress`` and ``poll``: see :data:`ProgressCallback` and
    :data:`PollCallback`. Returns a :class:`RefineResult` with the refined metric c2w.
    Deterministic for a given ``config.seed``.
    """
    t_start = time.perf_counter()
    _check_inputs(image, camera, c2w_init)
    poll = poll if poll is not None else (lambda: None)
    # From ``precise_from_step`` on (and for the reported residuals) the map's own samples per
    # ray: the edge preset's 32+32 biased the converged pose by ~0.6 m on the demo map.
    base = _with_samples(renderer, config)
    precise = renderer if config.precise_from_step is not None else base
    precise_from = config.precise_from_step if config.precise_from_step is not None else config.steps
    renderer = base
    scale = renderer.normalisation.pose_scale_factor
    radius = config.cell_radius_m if config.cell_radius_m is not None else 0.5 * scale
    generator = torch.Generator().manual_seed(config.seed)
    sampler = PixelSampler(image, config.sampling, generator, detector=config.keypoints,
                           max_keypoints=config.max_keypoints, kernel=config.dilation_kernel,
                           iterations=config.dilation_iterations)
    notes = [sampler.note] if sampler.note else []
    eval_uv, eval_rgb = sampler.uniform(config.eval_rays or config.rays_per_step)
    c2w0 = np.asarray(c2w_init, np.float64)
    schedule = config.band_schedule()
    model = renderer.model
    history = RefineHistory(pose_steps=[-1], poses=[c2w0])
    monitor = ConvergenceMonitor(config.converge_window, config.converge_translation_m, config.converge_rotation_deg,
                                 config.converge_loss_rel)

    with _frozen(model):
        cells = renderer.cells_near(c2w0[:, 3], radius)

        def residual(c2w: np.ndarray, appearance: Appearance) -> float:
            poll()
            return photometric_mse(precise, camera, c2w, eval_uv, eval_rgb, appearance.tensor(), cells)

        appearance = choose_appearance([model.cells[c] for c in cells], config.appearance,
                                       lambda a: residual(c2w0, a), index=config.appearance_index,
                                       candidates=config.appearance_candidates)
        if appearance.note:
            notes.append(appearance.note)
        xyz_bands, dir_bands = _band_counts(model, cells)
        first_xyz_w, first_dir_w = schedule.weights(xyz_bands, 0), schedule.weights(dir_bands, 0)
        c2w_start = c2w0
        if config.start_search_deg:
            uv, observed = sampler.uniform(config.start_search_rays)
            found = search_start(renderer, camera, c2w0, uv, observed, appearance.tensor(), cells, first_xyz_w,
                                 first_dir_w, config.start_search_deg, config.start_search_step_deg, poll)
            c2w_start = found.c2w
            notes.append(found.note())
        if appearance.trainable() and config.appearance_warmup_steps:
            _warm_up_appearance(renderer, camera, torch.as_tensor(c2w_start), appearance, sampler, cells, config,
                                first_xyz_w, first_dir_w, progress, poll)
        initial_residual = residual(c2w0, appearance)
        pose = make_parametrisation(config.parametrisation, c2w_start, config.translation_unit_m or scale)
        groups = [{"params": pose.parameters(), "lr": config.lr}]
        if appearance.trainable():
            groups.append({"params": appearance.trainable(), "lr": config.appearance_lr})
        optimiser = torch.optim.Adam(groups, lr=config.lr)
        base_lrs = [g["lr"] for g in groups]

        stop_reason, steps_done = STOP_MAX_STEPS, 0
        recent: deque[np.ndarray] = deque(maxlen=config.average_last_steps)  # empty when 0
        for step in range(config.steps):
            decay = config.lr_decay_base ** (step / config.lr_decay_steps)
            for group, base in zip(optimiser.param_groups, base_lrs):
                group["lr"] = base * decay
            if step > 0:
                cells = renderer.cells_near(pose.c2w_final()[:, 3], radius)
            xyz_bands, dir_bands = _band_counts(model, cells)
            xyz_w = schedule.weights(xyz_bands, step)
            dir_w = schedule.weights(dir_bands, step)
            poll()
            loss = _adam_step(optimiser, precise if step >= precise_from else renderer, camera, pose.c2w(),
                              appearance, sampler, cells, config.rays_per_step, xyz_w, dir_w)
            steps_done = step + 1

            c2w_now = pose.c2w_final()
            recent.append(c2w_now)
            history.losses.append(loss)
            history.xyz_bands_on.append(float(xyz_w.sum()))
            history.dir_bands_on.append(float(dir_w.sum()))
            history.learning_rates.append(config.lr * decay)
            history.cells.append(list(cells))
            if steps_done % config.pose_every == 0:
                history.pose_steps.append(step)
                history.poses.append(c2w_now)
            if progress is not None:
                progress(step, loss)
            if config.convergence and bool(xyz_w.min() >= 1 and dir_w.min() >= 1):
                reason = monitor.update(c2w_now, history.losses[-1])
                if reason is not None and steps_done >= config.min_steps:
                    stop_reason = reason
                    break

        c2w_last = pose.c2w_final()
        if history.pose_steps[-1] != steps_done - 1:
            history.pose_steps.append(steps_done - 1)
            history.poses.append(c2w_last)
        c2w_final = mean_pose(list(recent)) if recent else c2w_last
        if recent:
            notes.append(f"pose averaged over the last {len(recent)} steps")
        if config.polish_iterations:
            c2w_final = _polish(precise, camera, c2w_final, appearance, sampler, radius, config, history, notes, poll)
        final_residual = residual(c2w_final, appearance)

    return RefineResult(c2w=c2w_final, stop_reason=stop_reason, steps=steps_done, initial_residual=initial_residual,
                        final_residual=final_residual, wall_time_s=time.perf_counter() - t_start,
                        method=f"{config.parametrisation}+{config.schedule}", appearance=appearance.to_dict(),
                        notes=notes, history=history)


def _adam_step(optimiser: torch.optim.Optimizer, renderer: MapRenderer, camera: PinholeCamera, c2w: torch.Tensor,
               appearance: Appearance, sampler: PixelSampler, cells: list[int], rays: int, xyz_w: torch.Tensor,
               dir_w: torch.Tensor) -> float:
    """One Adam step of ``optimiser`` on the photometric MSE (eq. 5) of ``rays`` sampled pixels
    rendered at metric ``c2w`` (3, 4) (differentiable or fixed) with band weights ``xyz_w`` /
    ``dir_w``; returns the loss."""
    uv, observed = sampler.sample(rays)
    rgb, _ = renderer.render_pixels(camera, c2w, uv, appearance.tensor(), xyz_band_weights=xyz_w,
                                    dir_band_weights=dir_w, cells=cells)
    loss = torch.mean((rgb - observed) ** 2)
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    optimiser.step()
    return loss.item()


def _polish(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, appearance: Appearance,
            sampler: PixelSampler, radius_m: float, config: RefineConfig, history: RefineHistory,
            notes: list[str], poll: PollCallback) -> np.ndarray:
    """Levenberg-Marquardt polish of metric ``c2w`` (3, 4) on ``config.polish_rays`` fixed pixels;
    updates an optimised appearance vector in place, records the losses and a note; returns the
    polished c2w."""
    uv, observed = sampler.uniform(config.polish_rays)
    cells = renderer.cells_near(c2w[:, 3], radius_m)
    out = polish_pose(renderer, camera, c2w, uv, observed, appearance.tensor(), cells, config.polish_iterations,
                      config.polish_appearance_iterations, config.polish_robust_scale, poll)
    if out.appearance is not None:
        with torch.no_grad():
            appearance.vector.copy_(out.appearance)
    history.polish_losses = out.losses
    cost = "MSE" if config.polish_robust_scale is None else "Cauchy cost"
    notes.append(f"Levenberg-Marquardt polish: {out.accepted} of {out.iterations} iterations accepted, "
                 f"{cost} {out.losses[0]:.6f} -> {out.losses[-1]:.6f} on {uv.shape[0]} pixels")
    return out.c2w


def _warm_up_appearance(renderer: MapRenderer, camera: PinholeCamera, c2w: torch.Tensor, appearance: Appearance,
                        sampler: PixelSampler, cells: list[int], config: RefineConfig, xyz_w: torch.Tensor,
                        dir_w: torch.Tensor, progress: ProgressCallback | None, poll: PollCallback) -> None:
    """Fit the trainable appearance vector alone at the fixed pose ``c2w`` (metric (3, 4)) for
    ``config.appearance_warmup_steps`` Adam steps of ``config.rays_per_step`` pixels."""
    optimiser = torch.optim.Adam(appearance.trainable(), lr=config.appearance_lr)
    for k in range(config.appearance_warmup_steps):
        poll()
        loss = _adam_step(optimiser, renderer, camera, c2w, appearance, sampler, cells, config.rays_per_step,
                          xyz_w, dir_w)
        if progress is not None:
            progress(k - config.appearance_warmup_steps, loss)


def _check_inputs(image: np.ndarray, camera: PinholeCamera, c2w: np.ndarray) -> None:
    image = np.asarray(image)
    if image.shape != (camera.height, camera.width, 3):
        raise ValueError(f"refine: expected an image of shape ({camera.height}, {camera.width}, 3) to match the "
                         f"camera, got {image.shape}")
    if image.dtype != np.float32 or not np.all(np.isfinite(image)) or image.min() < 0 or image.max() > 1:
        raise ValueError(f"refine: expected a float32 image with values in [0, 1], got {image.dtype} "
                         f"in [{image.min()}, {image.max()}]")
    c2w = np.asarray(c2w, dtype=np.float64)
    if c2w.shape != (3, 4) or not np.all(np.isfinite(c2w)):
        raise ValueError(f"refine: expected a finite (3, 4) metric c2w, got shape {c2w.shape}")
    r = c2w[:, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        raise ValueError("refine: the rotation block of c2w_init is not a proper rotation (R^T R != I or det <= 0)")


def _with_samples(renderer: MapRenderer, config: RefineConfig) -> MapRenderer:
    """``renderer`` with the config's samples per ray (the map's where ``None``): a shallow copy
    sharing the model, so any renderer subclass and its other settings are kept."""
    s = renderer.sampling
    coarse = config.coarse_samples or s.coarse_samples
    fine = s.fine_samples if config.fine_samples is None else config.fine_samples
    if (coarse, fine) == (s.coarse_samples, s.fine_samples):
        return renderer
    out = copy.copy(renderer)
    out.sampling = replace(s, coarse_samples=coarse, fine_samples=fine)
    return out


def _band_counts(model: torch.nn.Module, cells: list[int]) -> tuple[int, int]:
    """(xyz_bands, dir_bands) shared by ``cells``; an error if they differ."""
    counts = {(model.cells[c].config.xyz_bands, model.cells[c].config.dir_bands) for c in cells}
    if len(counts) != 1:
        raise ValueError(f"refine: cells {cells} have different positional-encoding bands {sorted(counts)}")
    return counts.pop()


@contextlib.contextmanager
def _frozen(model: torch.nn.Module) -> Iterator[None]:
    """Field weights frozen (requires_grad False) and in eval mode; both restored on exit."""
    flags = [p.requires_grad for p in model.parameters()]
    was_training = model.training
    model.requires_grad_(False)
    model.eval()
    try:
        yield
    finally:
        for p, flag in zip(model.parameters(), flags):
            p.requires_grad_(flag)
        model.train(was_training)
