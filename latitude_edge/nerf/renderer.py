"""Rendering a Mega-NeRF map: rays -> samples -> field -> composite (upstream non-cascade path).

:func:`render_rays` works in normalised DRB: ``coarse_samples`` linear depths between the
altitude-clipped bounds, ``fine_samples`` inverse-CDF depths from the coarse weights; the coarse
pass is *not* composited on its own: coarse and fine raw outputs are merged, sorted by depth and
composited once (upstream.md §3, §9.11). :class:`MapRenderer` is the metric front end (camera +
metric c2w) used onboard and by pose optimisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..camera import PinholeCamera
from ..frames import Normalisation
from .config import SamplingConfig
from .mega_nerf import DEFAULT_CHUNK, MegaNeRF
from .routing import check_cells
from .sampling import coarse_depths, fine_depths, ray_bounds
from .volume_rendering import composite

# Samples (rays x samples per ray) per render_rays call when rendering whole images.
_IMAGE_BATCH_POINTS = 1 << 18


@dataclass
class RenderOutput:
    """What :func:`render_rays` returns for N rays (normalised units along unit rays).

    ``rgb`` (N, 3), ``depth`` (N,) expected distance along the ray, ``depths`` (N, S) the sorted
    coarse + fine sample depths and ``weights`` (N, S) their compositing weights,
    ``coarse_weights`` (N, coarse_samples) the detached weights that drove fine sampling.
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    depths: torch.Tensor
    weights: torch.Tensor
    coarse_weights: torch.Tensor


def render_rays(model: MegaNeRF, origins: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                sampling: SamplingConfig, xyz_band_weights: torch.Tensor | None = None,
                dir_band_weights: torch.Tensor | None = None, cells: Sequence[int] | None = None,
                training: bool = False, generator: torch.Generator | None = None,
                chunk: int = DEFAULT_CHUNK) -> RenderOutput:
    """Render rays ``origins``/``dirs`` (N, 3) (normalised DRB, unit directions).

    ``appearance``: per ray ((N,) indices or (N, appearance_dim) vectors) or one shared (0-d
    index or (appearance_dim,) vector). ``training=True``: stratified jitter, random fine ``u``
    and sigma noise (``generator`` drives the first two); ``False`` is deterministic.
    Differentiable w.r.t. the rays, the appearance vectors and unfrozen field weights.
    """
    n_rays = origins.shape[0]
    near, far = ray_bounds(origins, dirs, sampling)
    z_coarse = coarse_depths(near, far, sampling.coarse_samples, training, generator)
    query = _Query(model, origins, dirs, appearance, xyz_band_weights, dir_band_weights, cells, training, chunk)
    rgb_coarse, sigma_coarse = query(z_coarse)
    if sampling.fine_samples == 0:
        rgb, depth, weights = composite(z_coarse, rgb_coarse, sigma_coarse)
        return RenderOutput(rgb, depth, z_coarse, weights, weights.detach())
    with torch.no_grad():
        _, _, coarse_weights = composite(z_coarse, rgb_coarse, sigma_coarse)
    z_fine = fine_depths(z_coarse, coarse_weights, sampling.fine_samples, not training, generator)
    rgb_fine, sigma_fine = query(z_fine)
    depths, order = torch.sort(torch.cat([z_coarse, z_fine], 1), dim=1, stable=True)
    rgb_all = torch.cat([rgb_coarse, rgb_fine], 1).gather(1, order[..., None].expand(n_rays, -1, 3))
    sigma_all = torch.cat([sigma_coarse, sigma_fine], 1).gather(1, order)
    rgb, depth, weights = composite(depths, rgb_all, sigma_all)
    return RenderOutput(rgb, depth, depths, weights, coarse_weights)


class _Query:
    """Evaluates the model at depths (N, S) along the rays it was built with."""

    def __init__(self, model: MegaNeRF, origins: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                 xyz_band_weights: torch.Tensor | None, dir_band_weights: torch.Tensor | None,
                 cells: Sequence[int] | None, training: bool, chunk: int) -> None:
        if origins.ndim != 2 or origins.shape[1] != 3 or dirs.shape != origins.shape:
            raise ValueError(f"render_rays: expected origins and dirs of shape (N, 3), got {tuple(origins.shape)}, {tuple(dirs.shape)}")
        self.model, self.origins, self.dirs, self.appearance = model, origins, dirs, appearance
        self.band_weights = (xyz_band_weights, dir_band_weights)
        self.cells, self.training, self.chunk = cells, training, chunk

    def __call__(self, depths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n, s = depths.shape
        xyz = (self.origins[:, None, :] + self.dirs[:, None, :] * depths[..., None]).reshape(n * s, 3)
        dirs = self.dirs[:, None, :].expand(n, s, 3).reshape(n * s, 3)
        rgb, sigma = self.model(xyz, dirs, _per_sample(self.appearance, n, s), *self.band_weights, cells=self.cells,
                                sigma_noise=self.training, chunk=self.chunk)
        return rgb.reshape(n, s, 3), sigma.reshape(n, s)


def _per_sample(appearance: torch.Tensor, n_rays: int, samples: int) -> torch.Tensor:
    """Per-ray appearance -> per-sample (ray-major); a shared one stays shared."""
    per_ray = appearance.ndim == (2 if appearance.is_floating_point() else 1) and appearance.shape[0] == n_rays
    if not per_ray:
        return appearance
    return appearance[:, None].expand(n_rays, samples, *appearance.shape[1:]).reshape(n_rays * samples, *appearance.shape[1:])


class MapRenderer:
    """Renders a :class:`MegaNeRF` map from metric DRB poses.

    ``normalisation`` maps metric DRB to the model's normalised frame; ``sampling`` (normalised)
    sets the bounds and sample counts. Depths returned are metres *along the ray* (not the
    optical-axis z). ``appearance`` arguments are an embedding index (int or 0-d integer tensor)
    or one float vector (appearance_dim,) (may require grad), shared by all rays.
    """

    def __init__(self, model: MegaNeRF, normalisation: Normalisation, sampling: SamplingConfig,
                 chunk: int = DEFAULT_CHUNK) -> None:
        self.model = model
        self.normalisation = normalisation
        self.sampling = sampling
        self.chunk = chunk

    @property
    def _param(self) -> torch.Tensor:
        return next(self.model.parameters())

    def rays(self, camera: PinholeCamera, c2w_metric: torch.Tensor | np.ndarray,
             uv: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised-DRB ``origins`` and unit ``dirs`` (N, 3), in the model's dtype and device, for
        pixels ``uv`` (N, 2) (default: every pixel centre) of ``camera`` at metric ``c2w_metric``."""
        c2w = torch.as_tensor(c2w_metric)
        if c2w.shape != (3, 4):
            raise ValueError(f"c2w_metric: expected a (3, 4) [R | t] matrix, got shape {tuple(c2w.shape)}")
        if not c2w.is_floating_point():
            c2w = c2w.double()
        if uv is not None and (uv.ndim != 2 or uv.shape[1] != 2):
            raise ValueError(f"uv: expected pixel coordinates of shape (N, 2), got {tuple(uv.shape)}")
        origins, dirs = camera.rays(self.normalisation.pose_to_normalised(c2w), uv)
        p = self._param
        return origins.to(p), dirs.to(p)

    def _appearance(self, appearance: int | torch.Tensor) -> torch.Tensor:
        a = torch.as_tensor(appearance, device=self._param.device)
        if a.is_floating_point() and a.ndim != 1:
            raise ValueError(f"appearance: expected an index or one ({self.model.cells[0].config.appearance_dim},) vector, got shape {tuple(a.shape)}")
        if not a.is_floating_point() and a.ndim != 0:
            raise ValueError(f"appearance: expected one index, got shape {tuple(a.shape)}")
        return a

    @torch.no_grad()
    def render_image(self, camera: PinholeCamera, c2w_metric: torch.Tensor | np.ndarray,
                     appearance: int | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Full image at ``c2w_metric`` (3, 4) metric DRB: ``rgb`` float32 (H, W, 3) in [0, 1],
        ``depth_m`` float32 (H, W) metres along each ray. No gradients; deterministic."""
        origins, dirs = self.rays(camera, c2w_metric, None)
        app = self._appearance(appearance)
        batch = max(1, _IMAGE_BATCH_POINTS // (self.sampling.coarse_samples + self.sampling.fine_samples))
        rgb, depth = [], []
        for s in range(0, origins.shape[0], batch):
            out = render_rays(self.model, origins[s:s + batch], dirs[s:s + batch], app, self.sampling, chunk=self.chunk)
            rgb.append(out.rgb)
            depth.append(out.depth)
        h, w = camera.height, camera.width
        depth_m = torch.cat(depth) * self.normalisation.pose_scale_factor
        return (torch.cat(rgb).reshape(h, w, 3).float().cpu().numpy(), depth_m.reshape(h, w).float().cpu().numpy())

    def render_pixels(self, camera: PinholeCamera, c2w_metric: torch.Tensor, uv: torch.Tensor,
                      appearance: int | torch.Tensor, xyz_band_weights: torch.Tensor | None = None,
                      dir_band_weights: torch.Tensor | None = None,
                      cells: Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Colours ``rgb`` (N, 3) and ``depth_m`` (N,) (metres along the ray) at pixels ``uv``.

        ``c2w_metric`` (3, 4) metric DRB, may require grad (float64 is kept until the rays are
        cast to the model's dtype); ``uv`` (N, 2) pixel coordinates (centres at +0.5). Renders
        deterministically; differentiable w.r.t. ``c2w_metric`` and a float ``appearance``.
        Freeze the field (``model.requires_grad_(False)``) when only those gradients are needed.
        """
        origins, dirs = self.rays(camera, c2w_metric, uv)
        out = render_rays(self.model, origins, dirs, self._appearance(appearance), self.sampling,
                          xyz_band_weights, dir_band_weights, cells, chunk=self.chunk)
        return out.rgb, out.depth * self.normalisation.pose_scale_factor

    def cells_near(self, position_metric: np.ndarray | torch.Tensor, radius_m: float) -> list[int]:
        """Sorted indices of the cells whose centroid lies within ``radius_m`` of ``position_metric``
        (3,) metric DRB, measured horizontally (right, back), always including the nearest cell.

        Horizontal because centroids sit at the origin's altitude (upstream), far below a
        flying camera; pass the result as ``cells`` to :meth:`render_pixels`.
        """
        p = np.asarray(torch.as_tensor(position_metric).detach().cpu(), dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position_metric: expected 3 finite numbers, got {position_metric!r}")
        p_norm = self.normalisation.points_to_normalised(p)
        d = np.linalg.norm(self.model.layout.centroids[:, 1:3] - p_norm[1:3], axis=1)
        near = set(np.flatnonzero(d <= radius_m / self.normalisation.pose_scale_factor).tolist())
        return check_cells(near | {int(d.argmin())}, self.model.layout.cell_count)
