"""Depth-guided training samples: an option for datasets with metric depth (our synthetic city,
or lidar-aided surveys). Not in upstream.

Instead of coarse + inverse-CDF fine samples, each ray gets ``uniform`` stratified samples over
its (altitude-clipped) bounds, which teach empty space, plus ``surface`` samples drawn from a
normal distribution around the known depth (``sigma_m`` metres), which teach the surface;
rays without depth get only the uniform ones (more of them). Rendering and evaluation keep the
upstream sampler, so the map is used exactly like an upstream one.
"""

from __future__ import annotations

import torch

from latitude_edge.nerf.config import SamplingConfig
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_edge.nerf.sampling import coarse_depths, ray_bounds
from latitude_edge.nerf.volume_rendering import composite


def render_depth_guided(model: MegaNeRF, origins: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                        depth_norm: torch.Tensor, sampling: SamplingConfig, uniform: int, surface: int,
                        sigma_norm: float, generator: torch.Generator, xyz_band_weights: torch.Tensor | None = None,
                        dir_band_weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Training render of N rays: ``rgb`` (N, 3) and expected ``depth`` (N,), normalised units.

    ``depth_norm`` (N,): known depth along the unit ray (normalised; ``inf`` when unknown);
    ``sigma_norm``: spread of the surface samples (normalised). Sigma noise is on (training).
    Band weights as :func:`latitude_edge.nerf.encoding.positional_encoding` (``None``: full).
    """
    near, far = ray_bounds(origins, dirs, sampling)
    known = torch.isfinite(depth_norm)
    z_uniform = coarse_depths(near, far, uniform + surface, True, generator)
    noise = torch.randn((origins.shape[0], surface), generator=generator)
    z_surface = (torch.where(known, depth_norm, near)[:, None] + sigma_norm * noise)
    z_surface = torch.minimum(torch.maximum(z_surface, near[:, None]), far[:, None])
    # Rays with a known depth: `uniform` free-space samples + `surface` samples; others: all uniform.
    z_known = torch.cat([coarse_depths(near, far, uniform, True, generator), z_surface], 1)
    z = torch.where(known[:, None], z_known, z_uniform)
    z, _ = torch.sort(z, 1)
    n, s = z.shape
    pts = origins[:, None, :] + dirs[:, None, :] * z[..., None]
    app = appearance[:, None].expand(n, s).reshape(-1) if appearance.ndim == 1 else appearance
    rgb, sigma = model(pts.reshape(-1, 3), dirs[:, None, :].expand(n, s, 3).reshape(-1, 3), app,
                       xyz_band_weights, dir_band_weights, sigma_noise=True)
    rgb_out, depth_out, _ = composite(z, rgb.reshape(n, s, 3), sigma.reshape(n, s))
    return rgb_out, depth_out
