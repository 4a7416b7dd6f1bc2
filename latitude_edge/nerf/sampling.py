"""Depth sampling along rays as upstream ``rendering.py`` / ``ray_utils.py`` (upstream.md §3).

Rays are in normalised DRB with unit directions; depths are normalised distances along the ray.
"""

from __future__ import annotations

import torch

from .config import SamplingConfig

# Upstream inverse-CDF epsilon: added to the weights and the smallest CDF step treated as flat.
_PDF_EPS = 1e-8


def ray_bounds(origins: torch.Tensor, dirs: torch.Tensor, sampling: SamplingConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``near``, ``far`` (N,) for rays ``origins``/``dirs`` (N, 3), with altitude-slab clipping.

    Default bounds are ``sampling.near``/``far``. With ``altitude_range = [top, ground]`` (DRB
    down coordinates, top < ground): a ray starting above a plane (o_x < a) and going down
    (d_x > 0) is bounded at its distance to that plane: near at the top plane (then
    ``>= sampling.near``), far at the ground plane (then ``<= sampling.far``); finally
    ``far = max(near, far)``. Other rays keep the defaults. Differentiable w.r.t. the rays.
    """
    if origins.ndim != 2 or origins.shape[1] != 3 or dirs.shape != origins.shape:
        raise ValueError(f"ray_bounds: expected origins and dirs of shape (N, 3), got {tuple(origins.shape)}, {tuple(dirs.shape)}")
    near = torch.full_like(origins[:, 0], sampling.near)
    far = torch.full_like(origins[:, 0], sampling.far)
    if sampling.altitude_range is None:
        return near, far
    top, ground = sampling.altitude_range
    near = _clip_at_plane(origins, dirs, top, near).clamp_min(sampling.near)
    far = _clip_at_plane(origins, dirs, ground, far).clamp_max(sampling.far)
    return near, torch.maximum(near, far)


def _clip_at_plane(origins: torch.Tensor, dirs: torch.Tensor, altitude: float, default: torch.Tensor) -> torch.Tensor:
    """Distance to the plane ``x = altitude`` for rays above it heading down, else ``default``."""
    boundable = (origins[:, 0] < altitude) & (dirs[:, 0] > 0)
    safe_dx = torch.where(boundable, dirs[:, 0], 1.0)
    distance = (altitude - origins[:, 0]) / safe_dx * dirs.norm(dim=1)
    return torch.where(boundable, distance, default)


def coarse_depths(near: torch.Tensor, far: torch.Tensor, n: int, perturb: bool,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """(N, n) depths ``near (1 - s) + far s`` at ``s = linspace(0, 1, n)``.

    ``perturb``: stratified jitter, each depth uniform within its bin (bins split at the
    mid-points, the end bins half-width), as upstream training.
    """
    s = torch.linspace(0, 1, n, dtype=near.dtype, device=near.device)
    z = near[:, None] * (1 - s) + far[:, None] * s
    if not perturb:
        return z
    mids = 0.5 * (z[:, :-1] + z[:, 1:])
    upper = torch.cat([mids, z[:, -1:]], 1)
    lower = torch.cat([z[:, :1], mids], 1)
    u = torch.rand(z.shape, dtype=z.dtype, device=z.device, generator=generator)
    return lower + (upper - lower) * u


def fine_depths(coarse: torch.Tensor, coarse_weights: torch.Tensor, n: int, deterministic: bool,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """(N, n) importance depths by inverse-CDF sampling of the coarse weights (detached).

    Bins are the S - 1 mid-points of the sorted ``coarse`` (N, S) depths; the piecewise-constant
    pdf between them is ``coarse_weights[:, 1:-1] + 1e-8``, normalised. ``deterministic``:
    ``u = linspace(0, 1, n)`` for every ray, else ``u ~ U[0, 1)``.
    """
    if coarse.ndim != 2 or coarse_weights.shape != coarse.shape or coarse.shape[1] < 3:
        raise ValueError(f"fine_depths: expected coarse depths and weights of the same shape (N, S >= 3), got {tuple(coarse.shape)}, {tuple(coarse_weights.shape)}")
    bins = (0.5 * (coarse[:, :-1] + coarse[:, 1:])).detach()
    w = coarse_weights[:, 1:-1].detach() + _PDF_EPS
    cdf = torch.cumsum(w / w.sum(1, keepdim=True), 1)
    cdf = torch.cat([torch.zeros_like(cdf[:, :1]), cdf], 1).contiguous()  # (N, S - 1), like bins
    rays = coarse.shape[0]
    if deterministic:
        u = torch.linspace(0, 1, n, dtype=cdf.dtype, device=cdf.device).expand(rays, n).contiguous()
    else:
        u = torch.rand(rays, n, dtype=cdf.dtype, device=cdf.device, generator=generator)
    above_idx = torch.searchsorted(cdf, u, right=True)
    below = (above_idx - 1).clamp_min(0)
    above = above_idx.clamp_max(bins.shape[1] - 1)
    cdf_below, cdf_above = cdf.gather(1, below), cdf.gather(1, above)
    bins_below, bins_above = bins.gather(1, below), bins.gather(1, above)
    denom = cdf_above - cdf_below
    denom = torch.where(denom < _PDF_EPS, 1.0, denom)
    return bins_below + (u - cdf_below) / denom * (bins_above - bins_below)
