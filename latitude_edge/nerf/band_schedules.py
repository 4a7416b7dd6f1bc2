"""Per-band weights of the positional encoding over a pose optimisation (coarse-to-fine).

Every function returns a (L,) float32 tensor ``w`` for bands ``k = 0 .. L-1`` (frequency
``2^k``), to pass as ``xyz_band_weights`` / ``dir_band_weights``. Full bandwidth (all ones) is
the default everywhere else in the package.

- :func:`truncated_hard_mask`: the paper's TDLF (latitude-paper.tex eq. 9-10):
  ``w_k = 1 if k <= (alpha + alpha0 / L) L else 0`` with ``alpha = iteration / total`` held
  piecewise constant (updated every ``update_every`` steps) and ``alpha0 = 0.4 L`` by default.
- :func:`upstream_window`: what the released LATITUDE code does (upstream.md §4.2): BARF's cosine
  window at ``(progress + 0.7) L``, with ``progress`` updated after steps 0, 49, 99, ...
- :func:`barf_window`: BARF's cosine window, opening linearly from no band to all bands
  (the TDLF with ``alpha0 = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

#: Offset of the released LATITUDE window: ``alpha = (progress + 0.7) L``.
UPSTREAM_OFFSET = 0.7

# Slack on the inclusive hard-mask boundary so that e.g. 0.1 * 12 + 0.4 * 12 == 6 keeps band 6.
_BOUNDARY_SLACK = 1e-9


def full_band(bands: int) -> torch.Tensor:
    """All-ones weights (L,): the full-bandwidth field as trained."""
    return torch.ones(bands)


def cosine_window(bands: int, alpha: float) -> torch.Tensor:
    """BARF's window ``w_k = (1 - cos(pi clamp(alpha - k, 0, 1))) / 2`` for k < ``bands``.

    ``alpha`` is in bands (0: no band, >= ``bands``: all bands).
    """
    k = torch.arange(bands, dtype=torch.float64)
    return ((1 - torch.cos(math.pi * (alpha - k).clamp(0, 1))) / 2).float()


def quantised_fraction(iteration: int, total: int, update_every: int = 50) -> float:
    """``alpha = iteration / total`` held constant within blocks of ``update_every`` steps."""
    _check_steps(iteration, total, update_every)
    return (iteration // update_every) * update_every / total


def hard_mask(bands: int, fraction: float) -> torch.Tensor:
    """Band k on iff ``k <= fraction * L`` (``fraction`` >= 1: all bands)."""
    k = torch.arange(bands, dtype=torch.float64)
    return (k <= fraction * bands + _BOUNDARY_SLACK).float()


def truncated_hard_mask(bands: int, iteration: int, total: int, alpha0_fraction: float = 0.4,
                        update_every: int = 50) -> torch.Tensor:
    """The paper's TDLF (eq. 10): band k on iff ``k <= (alpha + alpha0 / L) L``.

    ``alpha0 = alpha0_fraction * L`` (paper: 40 % of L), ``alpha`` from :func:`quantised_fraction`.
    """
    return hard_mask(bands, quantised_fraction(iteration, total, update_every) + alpha0_fraction)


def upstream_progress(iteration: int, total: int, alpha0: float = 0.0, update_every: int = 50) -> float:
    """LATITUDE's ``Embedding.progress`` in force during step ``iteration`` (upstream.md §4.2).

    The released loop sets ``progress = k / total + alpha0`` after the render of steps k with
    ``(k + 1) % update_every == 0`` (and k = 0), so step ``iteration`` sees the last such k below
    it: 0, 0.098, 0.198, ... for 500 steps. (Upstream's missing reset between images is not
    reproduced: every image starts at ``alpha0``.)
    """
    _check_steps(iteration, total, update_every)
    last_update = (iteration // update_every) * update_every - 1
    return max(last_update, 0) / total + alpha0


def upstream_window(bands: int, iteration: int, total: int, alpha0: float = 0.0, update_every: int = 50) -> torch.Tensor:
    """The released TDLF: :func:`cosine_window` at ``(progress + 0.7) L`` (:func:`upstream_progress`)."""
    return cosine_window(bands, (upstream_progress(iteration, total, alpha0, update_every) + UPSTREAM_OFFSET) * bands)


def barf_window(bands: int, iteration: int, total: int, start: float = 0.0, end: float = 1.0) -> torch.Tensor:
    """BARF: the cosine window opening linearly from 0 bands at ``start`` to L at ``end``.

    ``start``/``end`` are fractions of the run (BARF's ``c2f`` range; [0.1, 0.5] in its configs).
    """
    _check_steps(iteration, total, 1)
    if not 0 <= start < end:
        raise ValueError(f"barf_window: expected 0 <= start < end, got start={start}, end={end}")
    progress = min(max((iteration / total - start) / (end - start), 0.0), 1.0)
    return cosine_window(bands, progress * bands)


@dataclass(frozen=True)
class BandSchedule:
    """A named schedule over ``total_steps`` iterations, for both encodings of every cell.

    ``kind``: ``"full"``, ``"tdlf"`` (paper, ``alpha0`` = fraction of L, default 0.4),
    ``"upstream"`` (released code, ``alpha0`` = initial progress, default 0.0) or ``"barf"``.
    """

    kind: str = "full"
    total_steps: int = 500
    alpha0: float | None = None
    update_every: int = 50

    KINDS = ("full", "tdlf", "upstream", "barf")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"band schedule kind: expected one of {list(self.KINDS)}, got {self.kind!r}")
        _check_steps(0, self.total_steps, self.update_every)

    def weights(self, bands: int, iteration: int) -> torch.Tensor:
        """(bands,) weights in force at step ``iteration`` (0-based)."""
        if self.kind == "tdlf":
            a0 = 0.4 if self.alpha0 is None else self.alpha0
            return truncated_hard_mask(bands, iteration, self.total_steps, a0, self.update_every)
        if self.kind == "upstream":
            a0 = 0.0 if self.alpha0 is None else self.alpha0
            return upstream_window(bands, iteration, self.total_steps, a0, self.update_every)
        if self.kind == "barf":
            return barf_window(bands, iteration, self.total_steps)
        return full_band(bands)


def _check_steps(iteration: int, total: int, update_every: int) -> None:
    if total < 1 or update_every < 1 or iteration < 0:
        raise ValueError(f"band schedule: expected iteration >= 0, total >= 1, update_every >= 1, got {iteration}, {total}, {update_every}")
