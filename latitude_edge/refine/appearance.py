"""The appearance (NeRF-W latent) used to render for a query image.

A query image was not in the training set, so it has no row of its own in the cells'
``embedding_a`` tables; upstream used row 0 for every query, which is an arbitrary training
image's lighting. The modes (``RefineConfig.appearance``):

- ``optimise`` (default): a free vector initialised at the mean of the selected cells'
  embedding rows and optimised jointly with the pose (colour branch only: it can absorb
  lighting, not geometry).
- ``mean``: that mean, frozen.
- ``best``: the training row, among evenly spaced candidates, whose render at the initial pose
  has the lowest photometric residual.
- ``index``: a given training row (e.g. when the query is a training image).

Cells are trained independently, so their embedding spaces are not aligned: a vector (modes
``optimise``/``mean``) is shared by every rendered cell, while an index looks up each cell's own
row. With one selected cell (the usual case) the two agree in meaning.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn


@dataclass
class Appearance:
    """An index into every cell's table, or a vector (appearance_dim,) float32."""

    mode: str
    index: int | None = None
    vector: torch.Tensor | None = None
    note: str | None = None
    scores: dict[int, float] = field(default_factory=dict)

    def tensor(self) -> torch.Tensor:
        """What :meth:`MapRenderer.render_pixels` takes: a 0-d index or the (appearance_dim,) vector."""
        if self.vector is not None:
            return self.vector
        return torch.tensor(self.index, dtype=torch.long)

    def trainable(self) -> list[torch.Tensor]:
        """Tensors to optimise with the pose (the vector in ``optimise`` mode)."""
        return [self.vector] if self.vector is not None and self.vector.requires_grad else []

    def to_dict(self) -> dict:
        """JSON-ready description (mode, index or vector, candidate residuals, note)."""
        return {"mode": self.mode, "index": self.index,
                "vector": None if self.vector is None else self.vector.detach().tolist(),
                "candidate_residuals": {str(k): v for k, v in self.scores.items()}, "note": self.note}


def embedding_tables(cells: Sequence[nn.Module]) -> list[torch.Tensor] | None:
    """Each cell's ``embedding_a.weight`` (rows, dim), or ``None`` when the map has no appearance."""
    tables = [getattr(c, "embedding_a", None) for c in cells]
    if any(t is None for t in tables):
        return None
    return [t.weight for t in tables]


def choose_appearance(cells: Sequence[nn.Module], mode: str, score: Callable[[Appearance], float], *,
                      index: int | None = None, candidates: int = 16) -> Appearance:
    """Appearance for a query rendered through ``cells`` (the selected fields) under ``mode``.

    ``score(appearance)`` returns the photometric residual at the initial pose (used by
    ``best`` only). Raises ``ValueError`` naming ``refine.appearance_index`` when the index is
    outside the tables.
    """
    tables = embedding_tables(cells)
    if tables is None:
        return Appearance("none", index=0, note="the map has no appearance embedding")
    rows = min(t.shape[0] for t in tables)
    if mode == "index":
        if index is None or not 0 <= index < rows:
            raise ValueError(f"refine.appearance_index: expected an index in [0, {rows}), got {index!r}")
        return Appearance("index", index=index)
    if mode in ("optimise", "mean"):
        mean = torch.cat([t.detach() for t in tables]).float().mean(0)
        note = None if len(tables) == 1 else f"mean over the rows of {len(tables)} cells (embedding spaces not aligned)"
        return Appearance(mode, vector=mean.clone().requires_grad_(mode == "optimise"), note=note)
    if mode == "best":
        picks = np.unique(np.linspace(0, rows - 1, min(candidates, rows)).round().astype(int))
        scores = {int(i): float(score(Appearance("index", index=int(i)))) for i in picks}
        best = min(scores, key=scores.get)
        return Appearance("best", index=best, scores=scores)
    raise ValueError(f"refine.appearance: expected one of optimise, mean, best, index, got {mode!r}")
