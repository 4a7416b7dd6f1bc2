"""One Mega-NeRF cell: the upstream ``NeRF`` sub-module (upstream.md §1.1, §1.5).

Parameter names and shapes equal upstream's state dict (without LATITUDE's ``progress``
scalars), so upstream cell weights load one to one with ``load_state_dict``:
``xyz_encodings.{i}.0`` (Sequential(Linear, ReLU)), ``embedding_a``, ``xyz_encoding_final``,
``dir_a_encoding.0``, ``sigma``, ``rgb``. Inputs are normalised DRB positions and unit world
directions. A config with ``grid_levels`` > 0 (not upstream) adds ``grid.table``: the hash-grid
features are appended to the xyz encoding wherever the trunk reads it.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import FieldConfig
from .encoding import encoded_dim, positional_encoding
from .hash_grid import FEATURES as GRID_FEATURES
from .hash_grid import HashGrid


def xyz_encoding_dim(config: FieldConfig) -> int:
    """Width of the xyz encoding the trunk reads: the positional encoding, then the grid's features."""
    return encoded_dim(config.xyz_dim, config.xyz_bands) + GRID_FEATURES * config.grid_levels


class MegaNeRFField(nn.Module):
    """The per-cell MLP: density from the xyz trunk, colour from trunk + direction + appearance.

    ``appearance_dim == 0`` drops ``embedding_a`` (the colour branch then sees no appearance).
    """

    def __init__(self, config: FieldConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.grid = (HashGrid(c.grid_levels, c.grid_log2_table, c.grid_base_resolution,
                              c.grid_finest_resolution, c.grid_min, c.grid_max) if c.grid_levels > 0 else None)
        self.xyz_pe_dim = xyz_encoding_dim(c)
        self.dir_pe_dim = encoded_dim(3, c.dir_bands)
        self.xyz_encodings = nn.ModuleList(
            nn.Sequential(nn.Linear(self._layer_in(i), c.layer_dim), nn.ReLU(True)) for i in range(c.layers)
        )
        if c.appearance_dim > 0:
            self.embedding_a = nn.Embedding(c.appearance_count, c.appearance_dim)
        self.xyz_encoding_final = nn.Linear(c.layer_dim, c.layer_dim)
        self.dir_a_encoding = nn.Sequential(
            nn.Linear(c.layer_dim + self.dir_pe_dim + c.appearance_dim, c.colour_dim), nn.ReLU(True)
        )
        self.sigma = nn.Linear(c.layer_dim, 1)
        self.rgb = nn.Linear(c.colour_dim, 3)

    def _layer_in(self, i: int) -> int:
        if i == 0:
            return self.xyz_pe_dim
        return self.config.layer_dim + (self.xyz_pe_dim if i in self.config.skip_layers else 0)

    def _trunk(self, xyz: torch.Tensor, xyz_band_weights: torch.Tensor | None) -> torch.Tensor:
        if xyz.ndim != 2 or xyz.shape[1] != self.config.xyz_dim:
            raise ValueError(f"field: expected xyz of shape (N, {self.config.xyz_dim}), got {tuple(xyz.shape)}")
        pe = positional_encoding(xyz, self.config.xyz_bands, xyz_band_weights)
        if self.grid is not None:
            pe = torch.cat([pe, self.grid(xyz, xyz_band_weights).to(pe.dtype)], 1)
        h = pe
        for i, (linear, relu) in enumerate(self.xyz_encodings):
            if i in self.config.skip_layers:  # Linear(cat([pe, h])) as two GEMMs, without the copy
                w = linear.weight
                h = torch.addmm(torch.addmm(linear.bias, pe, w[:, :self.xyz_pe_dim].T), h, w[:, self.xyz_pe_dim:].T)
            else:
                h = linear(h)
            h = relu(h)
        return h

    def _activate_sigma(self, raw: torch.Tensor, sigma_noise: bool) -> torch.Tensor:
        raw = raw[:, 0]
        if sigma_noise:
            raw = raw + torch.rand_like(raw)
        return F.softplus(raw - 1) if self.config.shifted_softplus else F.relu(raw)

    def appearance_vectors(self, appearance: torch.Tensor, n: int) -> torch.Tensor:
        """Appearance embeddings (N or 1, appearance_dim) for ``appearance`` (1: shared by all).

        Accepts (N,) integer indices into ``embedding_a``, (N, appearance_dim) float vectors, or
        a single index (0-d) / vector (appearance_dim,) or (1, appearance_dim) shared by all N.
        """
        dim = self.config.appearance_dim
        if not appearance.is_floating_point():
            if appearance.ndim > 1 or (appearance.ndim == 1 and appearance.shape[0] not in (1, n)):
                raise ValueError(f"appearance: expected {n} indices or one, got shape {tuple(appearance.shape)}")
            if appearance.numel() and (int(appearance.min()) < 0 or int(appearance.max()) >= self.config.appearance_count):
                raise ValueError(f"appearance: indices must lie in [0, {self.config.appearance_count}), got {appearance.min()}..{appearance.max()}")
            vectors = self.embedding_a(appearance.reshape(-1))
        else:
            vectors = appearance.reshape(1, dim) if appearance.ndim == 1 else appearance
            if vectors.ndim != 2 or vectors.shape[1] != dim or vectors.shape[0] not in (1, n):
                raise ValueError(f"appearance: expected vectors of shape ({n}, {dim}) or ({dim},), got {tuple(appearance.shape)}")
        return vectors.to(self.rgb.weight.dtype)

    def forward(self, xyz: torch.Tensor, dirs: torch.Tensor, appearance: torch.Tensor,
                xyz_band_weights: torch.Tensor | None = None, dir_band_weights: torch.Tensor | None = None,
                sigma_noise: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour and density at N points.

        ``xyz`` (N, xyz_dim) normalised DRB, ``dirs`` (N, 3) unit world directions,
        ``appearance`` see :meth:`appearance_vectors` (ignored when appearance_dim is 0),
        band weights (xyz_bands,) / (dir_bands,) or ``None`` (full band). ``sigma_noise`` adds
        upstream's training noise U[0, 1) to raw sigma. Returns ``rgb`` (N, 3) in [0, 1] (sigmoid)
        and ``sigma`` (N,) >= 0 in 1 / normalised unit (shifted softplus or ReLU).
        """
        n = xyz.shape[0]
        if dirs.shape != (n, 3):
            raise ValueError(f"field: expected dirs of shape ({n}, 3), got {tuple(dirs.shape)}")
        h = self._trunk(xyz, xyz_band_weights)
        sigma = self._activate_sigma(self.sigma(h), sigma_noise)
        return self._colour(h, positional_encoding(dirs, self.config.dir_bands, dir_band_weights), appearance), sigma

    def _colour(self, h: torch.Tensor, pe_dir: torch.Tensor, appearance: torch.Tensor) -> torch.Tensor:
        """``rgb(relu(dir_a(cat[xyz_encoding_final(h), pe_dir, app])))``, computed without the cat.

        ``xyz_encoding_final`` has no activation, so it folds into ``dir_a_encoding`` (one
        layer_dim x colour_dim GEMM per point instead of two); a shared appearance is a bias.
        """
        linear, relu = self.dir_a_encoding
        w_feat = linear.weight[:, :self.config.layer_dim]
        w_dir = linear.weight[:, self.config.layer_dim:self.config.layer_dim + self.dir_pe_dim]
        final = self.xyz_encoding_final
        bias = torch.addmv(linear.bias, w_feat, final.bias)
        app = None
        if self.config.appearance_dim > 0:
            w_app = linear.weight[:, self.config.layer_dim + self.dir_pe_dim:]
            app = self.appearance_vectors(appearance, h.shape[0])
            if app.shape[0] == 1:
                bias = torch.addmv(bias, w_app, app[0])
                app = None
        pre = torch.addmm(torch.addmm(bias, h, (w_feat @ final.weight).T), pe_dir, w_dir.T)
        if app is not None:
            pre = torch.addmm(pre, app, w_app.T)
        return torch.sigmoid(self.rgb(relu(pre)))

    def density(self, xyz: torch.Tensor, xyz_band_weights: torch.Tensor | None = None) -> torch.Tensor:
        """Density sigma (N,) at ``xyz`` (N, xyz_dim) normalised DRB (no colour branch, no noise)."""
        return self._activate_sigma(self.sigma(self._trunk(xyz, xyz_band_weights)), False)
