"""Upstream Mega-NeRF positional encoding with optional per-band weights (the TDLF hook).

``gamma(x) = [x, sin(2^0 x), cos(2^0 x), sin(2^1 x), cos(2^1 x), ..., cos(2^(L-1) x)]``: each
sin / cos block covers all ``D`` input dims, frequencies are ``2^k`` without a pi factor, as in
upstream ``Embedding``. A band weight ``w_k`` multiplies the ``2 D`` entries of band ``k``; the
raw ``x`` part always has weight 1 (LATITUDE's windowed ``Embedding``).
"""

from __future__ import annotations

import torch


def encoded_dim(dim: int, bands: int) -> int:
    """Width ``D + 2 D L`` of the encoding of ``dim``-d inputs with ``bands`` frequencies."""
    return dim * (1 + 2 * bands)


def positional_encoding(x: torch.Tensor, bands: int, band_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Encode ``x`` (N, D) -> (N, D + 2 D bands), layout as upstream (see the module docstring).

    ``band_weights``: optional (bands,) weights in [0, 1] (``None`` = full bandwidth, all ones).
    Units are those of ``x`` (normalised DRB for positions, unitless for directions).
    """
    if x.ndim != 2:
        raise ValueError(f"positional_encoding: expected x of shape (N, D), got {tuple(x.shape)}")
    if bands == 0:
        return x
    freqs = torch.pow(2.0, torch.arange(bands, dtype=x.dtype, device=x.device))
    scaled = x[:, None, :] * freqs[:, None]  # (N, L, D)
    blocks = torch.stack([torch.sin(scaled), torch.cos(scaled)], 2)  # (N, L, 2, D)
    if band_weights is not None:
        if band_weights.shape != (bands,):
            raise ValueError(f"band_weights: expected shape ({bands},), got {tuple(band_weights.shape)}")
        blocks = blocks * band_weights.to(x)[:, None, None]
    return torch.cat([x, blocks.reshape(x.shape[0], -1)], 1)
