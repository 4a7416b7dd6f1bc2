"""Alpha compositing along rays exactly as upstream ``rendering._inference`` (upstream.md §3)."""

from __future__ import annotations

import torch

# Upstream's transmittance epsilon: T_i = prod_{j<i} (1 - alpha_j + 1e-8).
_TRANSMITTANCE_EPS = 1e-8


def composite(depths: torch.Tensor, rgb: torch.Tensor, sigma: torch.Tensor,
              last_delta: float = 1e10) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Composite S samples per ray into a colour, an expected depth and per-sample weights.

    ``depths`` (N, S) sorted ascending (normalised units along unit rays), ``rgb`` (N, S, 3),
    ``sigma`` (N, S) >= 0. ``delta_i = t_{i+1} - t_i`` with the last ``last_delta``;
    ``alpha_i = 1 - exp(-delta_i sigma_i)``; ``w_i = alpha_i T_i``. No background colour is
    added. Returns ``rgb`` (N, 3) = sum w_i c_i, ``depth`` (N,) = sum w_i t_i, ``weights`` (N, S).
    """
    if depths.ndim != 2 or sigma.shape != depths.shape or rgb.shape != (*depths.shape, 3):
        raise ValueError(f"composite: expected depths/sigma (N, S) and rgb (N, S, 3), got {tuple(depths.shape)}, {tuple(sigma.shape)}, {tuple(rgb.shape)}")
    deltas = torch.cat([depths[:, 1:] - depths[:, :-1], torch.full_like(depths[:, :1], last_delta)], 1)
    alphas = 1 - torch.exp(-deltas * sigma)
    transmittance = torch.cumprod(1 - alphas + _TRANSMITTANCE_EPS, 1)
    transmittance = torch.cat([torch.ones_like(transmittance[:, :1]), transmittance[:, :-1]], 1)
    weights = alphas * transmittance
    return (weights[..., None] * rgb).sum(1), (weights * depths).sum(1), weights
