"""Multiresolution hash-grid encoding of positions (Instant-NGP), with per-level weights.

A cell's box ``[grid_min, grid_max]`` (normalised DRB) is scaled by its largest side into the
unit cube, so voxels are cubes on every axis. Level ``l`` has resolution
``R_l = floor(R_0 b^l)`` with ``b`` spanning ``R_0`` .. ``R_{L-1}`` geometrically; a level whose
``(R_l + 1)^3`` vertices fit its table of ``2^T`` rows is indexed densely, a finer one through
the spatial hash ``x * 1 ^ y * 2654435761 ^ z * 805459861 mod 2^T``. A point's feature on a level
is the trilinear blend of its voxel's eight vertex features; points outside the box are clamped
onto it. Gradients reach the table and, through the trilinear weights, the positions (which pose
refinement needs).

Low-pass schedules are written for positional-encoding bands (``2^k`` rad per normalised unit).
A level of resolution ``R`` over a box side ``W`` resolves half-periods of ``W / R``, the band
``k = log2(pi R / W)``; :func:`level_weights` reads a level's weight off the band weights there,
so a TDLF mask over bands also masks the levels finer than its cut-off.
"""

from __future__ import annotations

import math

import torch
from torch import nn

#: Features per level and vertex: Instant-NGP's default, and what a complex64 row holds.
FEATURES = 2
_PRIMES = (1, 2654435761, 805459861)


def level_resolutions(levels: int, base: int, finest: int) -> list[int]:
    """Resolutions ``floor(base * b^l)``, l < ``levels``, with ``b = (finest / base)^(1 / (levels - 1))``."""
    if levels == 1:
        return [base]
    growth = math.exp((math.log(finest) - math.log(base)) / (levels - 1))
    return [int(math.floor(base * growth ** level + 1e-9)) for level in range(levels)]


def _combine(per_axis: torch.Tensor, op) -> torch.Tensor:
    """(8, L, N) from (3, 2, L, N): ``op`` of one entry per axis for each of the voxel's eight
    vertices, vertex ``i`` taking entry ``(i >> 2) & 1`` on axis 0, ``(i >> 1) & 1`` on 1, ``i & 1`` on 2.

    Points are the innermost, contiguous dimension, so every broadcast runs over long rows.
    """
    a, b, c = per_axis[0], per_axis[1], per_axis[2]
    return op(op(a[:, None, None], b[None, :, None]), c[None, None, :]).reshape(8, *per_axis.shape[2:])


class _TrilinearGather(torch.autograd.Function):
    """``out[f, l, n] = sum_c w[c, l, n] table[idx[c, l, n], f]``: (2, L, N) from (R, 2), (8, L, N), (8, L, N).

    A table row (two float32 features) is read as one complex64 number: torch's gather of 1-d
    8-byte elements is about ten times faster than of 2-wide rows (measured on two cores), and
    autograd's embedding backward would also sort the indices. The gradient is scattered into each
    feature's strided column with a 1-d ``index_add_``. The arithmetic is real and feature-planar:
    torch's complex products, and broadcasts over a trailing dimension of 2, are not vectorised on
    the CPU and cost more than the gather itself.
    """

    @staticmethod
    def forward(ctx, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        rows = torch.view_as_complex(table).index_select(0, idx.reshape(-1)).view(idx.shape)
        first, second = rows.real.contiguous(), rows.imag.contiguous()  # (8, L, N) each
        ctx.save_for_backward(idx, w, first, second)
        ctx.rows = table.shape[0]
        return torch.stack([(first * w).sum(0), (second * w).sum(0)])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        idx, w, first, second = ctx.saved_tensors
        g = grad.contiguous()  # (2, L, N); autograd hands over a transposed view
        grad_table = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_table = torch.zeros(ctx.rows, 2, dtype=first.dtype, device=first.device)
            flat = idx.reshape(-1)
            for f in range(2):  # into each feature's strided column: no interleaving copy
                grad_table[:, f].index_add_(0, flat, (g[f] * w).reshape(-1))
        if ctx.needs_input_grad[2]:
            grad_w = g[0] * first + g[1] * second
        return grad_table, None, grad_w


class HashGrid(nn.Module):
    """Learned features (N, levels * FEATURES) at positions (N, 3) normalised DRB.

    ``table`` holds ``levels * 2^log2_table`` rows of ``FEATURES`` (level ``l``'s rows start at
    ``l * 2^log2_table``), initialised uniform in +-1e-4 as Instant-NGP does.
    """

    def __init__(self, levels: int, log2_table: int, base_resolution: int, finest_resolution: int,
                 box_min: tuple[float, float, float], box_max: tuple[float, float, float]) -> None:
        super().__init__()
        self.levels, self.rows_per_level = levels, 1 << log2_table
        self.box_min, self.box_max = tuple(box_min), tuple(box_max)
        self.side = max(hi - lo for lo, hi in zip(box_min, box_max))
        self.resolutions = level_resolutions(levels, base_resolution, finest_resolution)
        # Per level, per axis: dense strides (1, R+1, (R+1)^2) or the hash primes; a level's index
        # is the sum (dense) or the XOR (hashed) of the vertex coordinates times them. Plain Python
        # values, not buffers: a field is built on the meta device when a map file is loaded.
        # Resolutions grow, so the levels that fit densely come first.
        self.dense_levels = sum((r + 1) ** 3 <= self.rows_per_level for r in self.resolutions)
        self.multipliers = [[1, r + 1, (r + 1) ** 2] if level < self.dense_levels else list(_PRIMES)
                            for level, r in enumerate(self.resolutions)]
        self.table = nn.Parameter(torch.empty(levels * self.rows_per_level, FEATURES).uniform_(-1e-4, 1e-4))

    @property
    def output_dim(self) -> int:
        """Width ``levels * FEATURES`` of the encoding."""
        return self.levels * FEATURES

    def equivalent_bands(self) -> torch.Tensor:
        """(levels,) float64: the positional-encoding band ``log2(pi R_l / W)`` each level resolves."""
        return torch.log2(math.pi * torch.tensor(self.resolutions, dtype=torch.float64) / self.side)

    def level_weights(self, band_weights: torch.Tensor) -> torch.Tensor:
        """(levels,) weights read off (L,) band weights at :meth:`equivalent_bands` (linear between
        bands; 1 below band 0, the last band's weight above band L-1)."""
        k = self.equivalent_bands()
        bands = band_weights.shape[0]
        padded = torch.cat([torch.ones(1, dtype=torch.float64), band_weights.to(torch.float64)])  # index 0 is "band -1"
        pos = (k + 1).clamp(0, bands)
        low = pos.floor().long().clamp(max=bands)
        high = (low + 1).clamp(max=bands)
        frac = pos - low
        return ((1 - frac) * padded[low] + frac * padded[high]).to(torch.float32)

    def forward(self, xyz: torch.Tensor, band_weights: torch.Tensor | None = None) -> torch.Tensor:
        """Features (N, levels * FEATURES) at ``xyz`` (N, 3) normalised DRB, level-major; with
        ``band_weights`` (L,) each level's features are scaled by :meth:`level_weights`."""
        device, dtype = xyz.device, xyz.dtype
        box_min, box_max = (torch.tensor(b, dtype=dtype, device=device)[:, None] for b in (self.box_min, self.box_max))
        unit = torch.minimum(((xyz.T - box_min) / self.side).clamp(min=0), (box_max - box_min) / self.side)  # (3, N)
        pos = unit[:, None, :] * torch.tensor(self.resolutions, dtype=dtype, device=device)[None, :, None]  # (3, L, N) voxels
        base = pos.detach().floor()
        frac = pos - base  # gradients reach xyz through the trilinear weights
        m = torch.tensor(self.multipliers, device=device).T[:, :, None]  # (3, L, 1)
        low = base.long() * m
        term = torch.stack([low, low + m], 1)  # (3, 2, L, N): an axis' share of the low / high vertex index
        mask, d = self.rows_per_level - 1, self.dense_levels  # levels [0, d) are dense, the finer ones hashed
        # XOR acts bit by bit, so the hashed shares are masked to the table's bits (int32: FieldConfig
        # keeps the table under 2^31 rows; half the memory traffic of int64) and the level's row
        # offset, above those bits, rides on one axis.
        offsets = torch.arange(self.levels, device=device, dtype=torch.int32)[:, None] * self.rows_per_level  # (L, 1)
        dense = (_combine(term[:, :, :d], torch.add) & mask).int() + offsets[:d]
        shares = (term[:, :, d:] & mask).int()
        shares[0] += offsets[d:]
        idx = torch.cat([dense, _combine(shares, torch.bitwise_xor)], 1)  # (8, L, N) table rows
        w = _combine(torch.stack([1 - frac, frac], 1), torch.mul)  # (8, L, N) trilinear weights
        out = _TrilinearGather.apply(self.table, idx, w.to(self.table.dtype))  # (2, L, N)
        if band_weights is not None:
            out = out * self.level_weights(band_weights).to(out)[None, :, None]
        return out.permute(2, 1, 0).reshape(xyz.shape[0], self.output_dim)
