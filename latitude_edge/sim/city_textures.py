"""Procedural, band-limited albedo of the city's surfaces.

Every function takes surface coordinates in metres (map DRB or box-local, as documented) and a
filter width ``w`` (N,) in metres, the footprint of the pixel on the surface. Patterns are
box-filtered analytically over ``w`` (edges, stripes, pulse trains are exact box-filter
integrals), and noise octaves whose wavelength is below about ``4 w`` fade out, so the textures
do not alias at any ground sampling distance; ``w`` may be small (0.01 m) for supersampled
renders. Albedo is RGB (N, 3) float32 in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .city import (PARK_PATH_WIDTH_M, PARKING_AISLE_M, PARKING_BAY_DEPTH_M, PARKING_BAY_WIDTH_M, PARKING_MARGIN_M,
                   BlockKind, City, FacadeKind, RoofKind, parking_counts)

W_MIN_M = 0.01
_FULL = 0.999  # coverage at or above this counts as full (float32 box integrals are not exact)


# -- filtered primitives -------------------------------------------------------------------------
def box_coverage(d: torch.Tensor, half: torch.Tensor | float, w: torch.Tensor) -> torch.Tensor:
    """Fraction of a ``w``-wide footprint centred at offset ``d`` inside ``|d| < half``."""
    return ((torch.minimum(d + w / 2, torch.as_tensor(half)) - torch.maximum(d - w / 2, -torch.as_tensor(half))) / w).clamp(0.0, 1.0)


def step(d: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Box-filtered unit step: fraction of the footprint at ``d`` where the signed offset > 0."""
    return (d / w + 0.5).clamp(0.0, 1.0)


def pulses(x: torch.Tensor, period: torch.Tensor | float, width: torch.Tensor | float, w: torch.Tensor) -> torch.Tensor:
    """Box-filtered pulse train: pulses ``[k * period, k * period + width)``; coverage in [0, 1]."""
    period = torch.as_tensor(period, dtype=x.dtype)
    width = torch.as_tensor(width, dtype=x.dtype)
    xr = x - torch.floor(x / period) * period  # the integral below is periodic up to k * width

    def integral(s: torch.Tensor) -> torch.Tensor:
        k = torch.floor(s / period)
        return k * width + torch.minimum(s - k * period, width)

    return ((integral(xr + w / 2) - integral(xr - w / 2)) / w).clamp(0.0, 1.0)


def cell_index(x: torch.Tensor, period: float | torch.Tensor) -> torch.Tensor:
    """Integer index of the period that ``x`` falls in."""
    return torch.floor(x / period).long()


_HASH_MASK = 0xFFFF
_hash_rng = np.random.default_rng(0x5EED)
_PERM = torch.from_numpy(_hash_rng.permutation(_HASH_MASK + 1).astype(np.int64))
_VALUES = torch.from_numpy(_hash_rng.random(_HASH_MASK + 1).astype(np.float32))


def _perm(h: torch.Tensor) -> torch.Tensor:
    return _PERM.index_select(0, (h & _HASH_MASK).reshape(-1)).reshape(h.shape)


def hash01(*ints: torch.Tensor, salt: int) -> torch.Tensor:
    """Deterministic pseudo-random float in [0, 1) per element of integer tensors ``ints``
    (a chain of lookups in a fixed random permutation of 2^16 entries, as Perlin's)."""
    h = _perm(ints[0] + salt)
    for v in ints[1:]:
        h = _perm(h + v)
    return _VALUES.index_select(0, h.reshape(-1)).reshape(h.shape)


def _smooth(t: torch.Tensor) -> torch.Tensor:
    return t * t * (3 - 2 * t)


_NOISE_SIDE = 512
_NOISE2 = torch.from_numpy(_hash_rng.random(_NOISE_SIDE * _NOISE_SIDE).astype(np.float32))


def value_noise(p: torch.Tensor, salt: int) -> torch.Tensor:
    """Smooth value noise in [0, 1) at points ``p`` (N, D), D = 2 or 3, lattice spacing 1.

    2-D: a fixed random 512 x 512 lattice (periodic; :func:`fbm` rotates its octaves);
    3-D: hashed lattice values (:func:`hash01`).
    """
    base = torch.floor(p)
    f = _smooth(p - base)
    ib = base.long()
    if p.shape[1] == 2:
        iy = (ib[:, 0] + salt) & (_NOISE_SIDE - 1)
        iz = (ib[:, 1] + 7 * salt) & (_NOISE_SIDE - 1)
        iy1, iz1 = (iy + 1) & (_NOISE_SIDE - 1), (iz + 1) & (_NOISE_SIDE - 1)
        row0, row1 = iy * _NOISE_SIDE, iy1 * _NOISE_SIDE
        v = [_NOISE2.index_select(0, r + c) for r, c in ((row0, iz), (row1, iz), (row0, iz1), (row1, iz1))]
        fy, fz = f[:, 0], f[:, 1]
        a = v[0] + (v[1] - v[0]) * fy
        b = v[2] + (v[3] - v[2]) * fy
        return a + (b - a) * fz
    # Hash prefixes per lattice corner, one axis at a time: (N, 2^k) after k axes.
    h = _perm(torch.stack([ib[:, 0], ib[:, 0] + 1], -1) + salt)
    weights = torch.stack([1 - f[:, 0], f[:, 0]], -1)
    for k in range(1, p.shape[1]):
        h = _perm(torch.cat([h + ib[:, k:k + 1], h + ib[:, k:k + 1] + 1], -1))
        weights = torch.cat([weights * (1 - f[:, k:k + 1]), weights * f[:, k:k + 1]], -1)
    vals = _VALUES.index_select(0, h.reshape(-1)).reshape(h.shape)
    return (vals * weights).sum(-1)


_ROT = {2: torch.tensor([[0.8, -0.6], [0.6, 0.8]]), 3: torch.tensor([[0.8, -0.6, 0.0], [0.36, 0.48, -0.8], [0.48, 0.64, 0.6]])}


def fbm(p: torch.Tensor, w: torch.Tensor, wavelength: float, octaves: int, salt: int) -> torch.Tensor:
    """Band-limited fractal noise in about [-1, 1] at points ``p`` (N, D) metres.

    Octave k has wavelength ``wavelength / 2^k``, amplitude ``2^-k`` and is rotated against the
    previous one; it fades out as the footprint ``w`` exceeds an eighth of its wavelength and is
    gone (and skipped) at a quarter.
    """
    out = torch.zeros_like(p[:, 0])
    total = 0.0
    q = p
    for k in range(octaves):
        lam = wavelength / 2.0**k
        amp = 0.5**k
        total += amp
        fade = ((0.25 - w / lam) / 0.125).clamp(0.0, 1.0)
        if k and not bool((fade > 0).any()):
            break
        out = out + (amp * fade) * (2 * value_noise(q / lam, salt + 7919 * k) - 1)
        q = q @ _ROT[p.shape[1]]
    return out / total


def spots(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor, size: float, density: float, salt: int) -> torch.Tensor:
    """Sparse rectangles on a ``size`` grid over ``(a, b)`` metres: signed intensity (N,) in
    [-1, 1] inside a rectangle, 0 elsewhere (rectangles stay inside their cell, so the hash
    discontinuities at cell borders never show). ``density`` is the fraction of cells used."""
    ia, ib = cell_index(a, size), cell_index(b, size)
    h = hash01(ia, ib, salt=salt)
    shape = hash01(ib, ia, salt=salt + 1)
    half_a, half_b = (0.15 + 0.28 * shape) * size, (0.43 - 0.28 * shape) * size
    cover = box_coverage(a - (ia + 0.5) * size, half_a, w) * box_coverage(b - (ib + 0.5) * size, half_b, w)
    sign = (h - (1 - density)) / density * 2 - 1
    return cover * sign * (h > 1 - density).float() * (1 - w / size).clamp(0.0, 1.0)


def mix(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Per-row blend ``a + (b - a) * t`` of colours (N, 3) (or (3,)) with weights ``t`` (N,)."""
    return a + (b - a) * t[:, None]


def rgb(c, like: torch.Tensor) -> torch.Tensor:
    """A colour (3,) tensor with ``like``'s dtype."""
    return torch.as_tensor(c, dtype=like.dtype)


def _shade(colour: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    return (colour * factor[:, None]).clamp(0.0, 1.0)


# -- tables --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TextureTables:
    """City data the textures need, as tensors: street lines, block kinds (nby, nbz), per
    block parking counts (nby, nbz, 2), per building facade and roof styles, noise salt."""

    lines_y: torch.Tensor
    lines_z: torch.Tensor
    road_half: float
    sidewalk: float
    extent: float
    block_kind: torch.Tensor
    parking: torch.Tensor
    facade_kind: torch.Tensor
    facade_colours: torch.Tensor  # (nb, 4, 3): wall, window, trim, shop
    facade_sizes: torch.Tensor  # (nb, 5): floor, window w, window h, spacing, band
    roof_kind: torch.Tensor
    roof_colours: torch.Tensor  # (nb, 2, 3): roof, parapet
    roof_parapet: torch.Tensor  # (nb,)
    salt: int

    @classmethod
    def from_city(cls, city: City) -> "TextureTables":
        lay = city.layout
        nby, nbz = len(lay.lines_y) - 1, len(lay.lines_z) - 1
        park = [[parking_counts(lay.block_bounds(i, j)) for j in range(nbz)] for i in range(nby)]
        bs = city.buildings
        fs = [b.facade for b in bs]
        rs = [b.roof for b in bs]
        f32 = lambda a, shape: torch.tensor(np.asarray(a, np.float64).reshape(shape), dtype=torch.float32)  # noqa: E731
        return cls(
            lines_y=f32(lay.lines_y, -1), lines_z=f32(lay.lines_z, -1), road_half=lay.road_half_width_m,
            sidewalk=lay.sidewalk_width_m, extent=city.extent_m,
            block_kind=torch.tensor(lay.block_kinds, dtype=torch.int64).reshape(nby, nbz),
            parking=torch.tensor(park, dtype=torch.float32).reshape(nby, nbz, 2),
            facade_kind=torch.tensor([int(f.kind) for f in fs], dtype=torch.int64),
            facade_colours=f32([(f.wall, f.window, f.trim, f.shop) for f in fs], (-1, 4, 3)),
            facade_sizes=f32([(f.floor_height_m, f.window_width_m, f.window_height_m, f.window_spacing_m, f.band_height_m) for f in fs], (-1, 5)),
            roof_kind=torch.tensor([int(r.kind) for r in rs], dtype=torch.int64),
            roof_colours=f32([(r.colour, r.parapet) for r in rs], (-1, 2, 3)),
            roof_parapet=f32([r.parapet_width_m for r in rs], -1),
            salt=int(city.seed) * 1009 + 11,
        )


# -- ground --------------------------------------------------------------------------------------
def _nearest_line(x: torch.Tensor, lines: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed offset to the nearest line, and the index of the interval (block) containing x."""
    i = (torch.searchsorted(lines, x) - 1).clamp(0, lines.numel() - 2)
    lo, hi = x - lines[i], x - lines[i + 1]
    return torch.where(lo.abs() < hi.abs(), lo, hi), i


def ground_albedo(tt: TextureTables, y: torch.Tensor, z: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Albedo of the ground plane at map points ``(y, z)`` (N,) metres."""
    sy, bi = _nearest_line(y, tt.lines_y)
    sz, bj = _nearest_line(z, tt.lines_z)
    street_half = tt.road_half + tt.sidewalk
    inside = box_coverage(y, tt.extent, w) * box_coverage(z, tt.extent, w)
    street = torch.maximum(box_coverage(sy, street_half, w), box_coverage(sz, street_half, w))
    road = torch.maximum(box_coverage(sy, tt.road_half, w), box_coverage(sz, tt.road_half, w))
    out = torch.zeros(y.shape[0], 3)

    def fill(mask: torch.Tensor, fn) -> None:
        idx = torch.nonzero(mask).squeeze(1)
        if idx.numel():
            out[idx] = fn(idx)

    fill(inside < _FULL, lambda i: _fields(tt, y[i], z[i], w[i]))
    block = torch.zeros_like(out)
    in_block = (inside > 0) & (street < _FULL)
    for kind, fn in ((BlockKind.BUILDINGS, _courtyard), (BlockKind.PARK, _park), (BlockKind.PLAZA, _plaza), (BlockKind.PARKING, _parking)):
        idx = torch.nonzero(in_block & (tt.block_kind[bi, bj] == kind)).squeeze(1)
        if idx.numel():
            block[idx] = fn(tt, y[idx], z[idx], w[idx], bi[idx], bj[idx])
    sel = torch.nonzero(inside > 0).squeeze(1)
    if sel.numel():
        a = block[sel]
        ss = torch.nonzero(street[sel] > 0).squeeze(1)
        if ss.numel():
            k = sel[ss]
            a[ss] = mix(a[ss], _sidewalk(tt, y[k], z[k], w[k], sy[k], sz[k]), street[k])
        rr = torch.nonzero(road[sel] > 0).squeeze(1)
        if rr.numel():
            k = sel[rr]
            a[rr] = mix(a[rr], _road(tt, y[k], z[k], w[k], sy[k], sz[k]), road[k])
        out[sel] = mix(out[sel], a, inside[sel])
    return out


def _road(tt, y, z, w, sy, sz) -> torch.Tensor:
    p = torch.stack([y, z], -1)
    asphalt = _shade(rgb((0.25, 0.25, 0.26), y).expand(y.shape[0], 3),
                     1 + 0.12 * fbm(p, w, 6.0, 3, tt.salt + 1) + 0.10 * fbm(p, w, 0.4, 3, tt.salt + 2))
    s = tt.road_half + tt.sidewalk
    paint = torch.zeros_like(y)
    for sa, sb, along in ((sy, sz, z), (sz, sy, y)):  # road along z (at a y line), then along y
        on = box_coverage(sa, tt.road_half, w) * step(sb.abs() - tt.road_half, w)
        centre = box_coverage(sa, 0.08, w) * pulses(along, 6.0, 3.0, w) * step(sb.abs() - s - 5.5, w)
        edge = box_coverage(sa.abs() - (tt.road_half - 0.35), 0.06, w)
        zebra = box_coverage(sb.abs() - (s + 2.0), 1.5, w) * pulses(sa + tt.road_half, 1.0, 0.5, w) * box_coverage(sa, tt.road_half - 0.4, w)
        stop = box_coverage(sb.abs() - (s + 4.6), 0.2, w) * box_coverage(sa, tt.road_half - 0.3, w)
        paint = torch.maximum(paint, on * torch.maximum(torch.maximum(centre, edge), torch.maximum(zebra, stop)))
    return mix(asphalt, rgb((0.86, 0.86, 0.82), y), 0.9 * paint)


def _sidewalk(tt, y, z, w, sy, sz) -> torch.Tensor:
    p = torch.stack([y, z], -1)
    tile = hash01(cell_index(y, 0.8), cell_index(z, 0.8), salt=tt.salt + 3)
    fade = (1 - w / 0.4).clamp(0.0, 1.0)
    base = _shade(rgb((0.60, 0.59, 0.56), y).expand(y.shape[0], 3), 1 + fade * 0.12 * (tile - 0.5) + 0.06 * fbm(p, w, 3.0, 3, tt.salt + 4))
    joints = torch.maximum(pulses(y - 0.02, 0.8, 0.04, w), pulses(z - 0.02, 0.8, 0.04, w))
    base = mix(base, rgb((0.40, 0.40, 0.39), y), 0.7 * joints)
    near = torch.minimum(sy.abs(), sz.abs())
    curb = box_coverage(near - tt.road_half - 0.15, 0.15, w)
    return mix(base, rgb((0.74, 0.73, 0.70), y), curb)


def _block_local(tt, y, z, bi, bj):
    s = tt.road_half + tt.sidewalk
    y0, z0 = tt.lines_y[bi] + s, tt.lines_z[bj] + s
    return y - y0, z - z0, tt.lines_y[bi + 1] - s - y0, tt.lines_z[bj + 1] - s - z0


def _courtyard(tt, y, z, w, bi, bj) -> torch.Tensor:
    p = torch.stack([y, z], -1)
    base = _shade(rgb((0.58, 0.56, 0.52), y).expand(y.shape[0], 3),
                  1 + 0.08 * fbm(p, w, 2.0, 4, tt.salt + 5) + 0.12 * spots(y + 0.7, z + 0.7, w, 1.5, 0.3, tt.salt + 18))
    joints = torch.maximum(pulses(y, 1.5, 0.05, w), pulses(z, 1.5, 0.05, w))
    base = mix(base, rgb((0.42, 0.41, 0.39), y), 0.6 * joints)
    lawn = ((fbm(p, torch.zeros_like(w), 18.0, 1, tt.salt + 6) - 0.15) / 0.1).clamp(0.0, 1.0)
    i = torch.nonzero(lawn > 0).squeeze(1)
    if i.numel():
        grass = _shade(rgb((0.30, 0.42, 0.20), y).expand(i.numel(), 3), 1 + 0.2 * fbm(p[i], w[i], 1.0, 4, tt.salt + 7))
        base[i] = mix(base[i], grass, lawn[i])
    return base


def _grass(tt, p, w, salt) -> torch.Tensor:
    tone = fbm(p, w, 9.0, 3, salt)
    blades = fbm(p, w, 1.2, 3, salt + 2)
    dry = ((fbm(p, w, 25.0, 2, salt + 1) + 0.1) * 2).clamp(0.0, 1.0)
    base = mix(rgb((0.26, 0.42, 0.16), p).expand(p.shape[0], 3), rgb((0.45, 0.47, 0.24), p), dry)
    return _shade(base, 1 + 0.3 * tone + 0.25 * blades)


def _park(tt, y, z, w, bi, bj) -> torch.Tensor:
    a, b, wy, wz = _block_local(tt, y, z, bi, bj)
    p = torch.stack([y, z], -1)
    grass = _grass(tt, p, w, tt.salt + 8)
    half = PARK_PATH_WIDTH_M / 2
    path = torch.maximum(box_coverage(a - wy / 2, half, w), box_coverage(b - wz / 2, half, w))
    gravel = _shade(rgb((0.66, 0.60, 0.50), y).expand(y.shape[0], 3), 1 + 0.15 * fbm(p, w, 0.6, 3, tt.salt + 9))
    return mix(grass, gravel, path)


def _plaza(tt, y, z, w, bi, bj) -> torch.Tensor:
    a, b, wy, wz = _block_local(tt, y, z, bi, bj)
    p = torch.stack([y, z], -1)
    tone = hash01(cell_index(a, 2.0), cell_index(b, 2.0), salt=tt.salt + 10)
    fade = (1 - w / 1.0).clamp(0.0, 1.0)
    light, dark = rgb((0.74, 0.70, 0.62), y), rgb((0.56, 0.50, 0.46), y)
    base = mix(light.expand(y.shape[0], 3), dark, 0.5 + fade * (tone - 0.5) * 0.8)
    base = _shade(base, 1 + 0.07 * fbm(p, w, 1.5, 4, tt.salt + 11))
    r = torch.sqrt((a - wy / 2) ** 2 + (b - wz / 2) ** 2)
    rings = pulses(r, 3.0, 0.5, w) * step(r - 5.5, w)
    joints = torch.maximum(pulses(a, 2.0, 0.05, w), pulses(b, 2.0, 0.05, w))
    base = mix(base, rgb((0.36, 0.34, 0.33), y), torch.maximum(0.7 * rings, 0.5 * joints))
    return base


def _parking(tt, y, z, w, bi, bj) -> torch.Tensor:
    a, b, _, _ = _block_local(tt, y, z, bi, bj)
    p = torch.stack([y, z], -1)
    base = _shade(rgb((0.31, 0.31, 0.31), y).expand(y.shape[0], 3),
                  1 + 0.12 * fbm(p, w, 4.0, 3, tt.salt + 12) + 0.08 * fbm(p, w, 0.3, 2, tt.salt + 13))
    counts = tt.parking[bi, bj]
    a = a - PARKING_MARGIN_M
    b = b - PARKING_MARGIN_M
    period = 2 * PARKING_BAY_DEPTH_M + PARKING_AISLE_M
    bays_a = counts[:, 0] * PARKING_BAY_WIDTH_M
    rows = box_coverage(a - bays_a / 2, bays_a / 2 + 0.06, w) * box_coverage(b - counts[:, 1] * period / 2, counts[:, 1] * period / 2, w)
    in_row = pulses(b, period, 2 * PARKING_BAY_DEPTH_M, w)
    lines = torch.maximum(pulses(a + 0.06, PARKING_BAY_WIDTH_M, 0.12, w) * in_row,
                          pulses(b - PARKING_BAY_DEPTH_M + 0.06, period, 0.12, w))
    stain = ((fbm(p, w, 1.2, 3, tt.salt + 14) - 0.3) * 3).clamp(0.0, 1.0) * in_row
    base = _shade(base, 1 - 0.25 * stain * rows)
    return mix(base, rgb((0.88, 0.88, 0.86), y), 0.9 * lines * rows)


def _fields(tt, y, z, w) -> torch.Tensor:
    p = torch.stack([y, z], -1)
    iy, iz = cell_index(y + 13.0, 47.0), cell_index(z - 7.0, 38.0)
    h = hash01(iy, iz, salt=tt.salt + 15)
    crops = torch.tensor([(0.30, 0.45, 0.18), (0.55, 0.52, 0.28), (0.42, 0.33, 0.22), (0.36, 0.50, 0.20), (0.62, 0.55, 0.34)])
    base = crops[(h * len(crops)).long().clamp(max=len(crops) - 1)]
    across = torch.where(hash01(iy, iz, salt=tt.salt + 16) < 0.5, y, z)
    furrows = pulses(across, 1.1, 0.5, w)
    base = _shade(base, 1 + 0.22 * (furrows - 0.5) + 0.15 * fbm(p, w, 5.0, 5, tt.salt + 17))
    hedge = torch.maximum(box_coverage((y + 13.0) - torch.round((y + 13.0) / 47.0) * 47.0, 0.8, w),
                          box_coverage((z - 7.0) - torch.round((z - 7.0) / 38.0) * 38.0, 0.8, w))
    return mix(base, rgb((0.16, 0.27, 0.10), y), hedge)


# -- buildings -----------------------------------------------------------------------------------
def facade_albedo(tt: TextureTables, owner: torch.Tensor, face: torch.Tensor, u: torch.Tensor, length: torch.Tensor,
                  alt: torch.Tensor, top: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Wall albedo of buildings ``owner`` (N,) on box face ``face`` (N,) (0-3, for variation) at
    ``u`` metres along a face of ``length`` and altitude ``alt`` (metres above ground) below
    the box top ``top``."""
    col = tt.facade_colours[owner]
    wall, glass, trim, shop = col[:, 0], col[:, 1], col[:, 2], col[:, 3]
    fl, ww, wh, sp, bh = tt.facade_sizes[owner].unbind(-1)
    kind = tt.facade_kind[owner]
    ground = 1.25 * fl
    n_cols = torch.floor((length - 1.0) / sp).clamp_min(1)
    uc = u - (length - n_cols * sp) / 2  # window grid centred on the face
    col_in = box_coverage(uc - n_cols * sp / 2, n_cols * sp / 2, w)
    win_u = pulses(uc - (sp - ww) / 2, sp, ww, w) * col_in
    sill = (fl - wh) * 0.55
    win_v = pulses(alt - sill, fl, wh, w) * step(alt - ground, w) * step(top - 0.9 - alt, w)
    bands = pulses(alt + bh / 2, fl, bh, w) * step(alt - ground + bh, w)
    cornice = step(alt - (top - 0.6), w)
    idx_u, idx_v = cell_index(uc, sp), cell_index(alt, fl)
    pane = hash01(owner, face, idx_u, idx_v, salt=tt.salt + 20)
    fade = (1 - w / sp).clamp(0.0, 1.0)
    lit = fade * (pane > 0.8).float()
    window = mix(_shade(glass, 1 + fade * 0.5 * (pane - 0.5)), rgb((0.78, 0.74, 0.62), u), 0.6 * lit)
    p = torch.stack([u, alt], -1)
    stucco = _shade(wall, 1 + 0.06 * fbm(p, w, 2.5, 4, tt.salt + 21))
    brick = _shade(stucco, 1 - 0.25 * torch.maximum(pulses(alt, 0.075, 0.012, w), pulses(u + 0.125 * (cell_index(alt, 0.075) % 2), 0.25, 0.012, w)))
    base = torch.where((kind == FacadeKind.BRICK)[:, None], brick, stucco)
    # Punched / brick: framed windows and floor bands.
    frame = pulses(uc - (sp - ww) / 2 + 0.08, sp, ww + 0.16, w) * col_in * pulses(alt - sill + 0.08, fl, wh + 0.16, w) * step(alt - ground, w) * step(top - 0.9 - alt, w)
    punched = mix(mix(mix(base, trim, frame), window, win_u * win_v), trim, torch.maximum(0.8 * bands, cornice))
    # Ribbon: window strips across the face, thin mullions.
    strip = win_v * box_coverage(u - length / 2, length / 2 - 0.6, w)
    mullion = pulses(uc, sp, 0.12, w)
    ribbon = mix(mix(base, window, strip * (1 - mullion)), trim, torch.maximum(bands, cornice))
    # Curtain wall: glass panels with mullions at every column and floor.
    panel = _shade(glass, 1 + fade * 0.35 * (pane - 0.5) + 0.1 * (alt / top.clamp_min(1.0) - 0.5))
    grid = torch.maximum(pulses(uc - 0.05, sp, 0.1, w), pulses(alt - 0.1, fl, 0.2, w))
    curtain = mix(panel, trim, torch.maximum(0.85 * grid, cornice))
    out = torch.where((kind == FacadeKind.RIBBON)[:, None], ribbon, punched)
    out = torch.where((kind == FacadeKind.CURTAIN)[:, None], curtain, out)
    # Ground floor: shop windows under an awning band, on every kind.
    shop_u = pulses(uc - 0.15 * sp, sp, 0.85 * sp, w) * col_in
    shop_win = shop_u * box_coverage(alt - 0.35 - 0.35 * ground, 0.35 * ground, w)
    awning = box_coverage(alt - 0.86 * ground, 0.1 * ground, w)
    gf = mix(mix(_shade(wall, torch.full_like(u, 0.85)), _shade(glass, torch.full_like(u, 0.7)), shop_win), shop, awning)
    return mix(out, gf, 1 - step(alt - ground, w)).clamp(0.0, 1.0)


def _by_kind(kind: torch.Tensor, builders: dict, n: int) -> torch.Tensor:
    """Rows (n, 3): ``builders[k](idx)`` evaluated only on the rows ``idx`` whose kind is k."""
    out = torch.zeros(n, 3)
    for k, build in builders.items():
        idx = torch.nonzero(kind == k).squeeze(1)
        if idx.numel():
            out[idx] = build(idx)
    return out


def roof_albedo(tt: TextureTables, owner: torch.Tensor, ly: torch.Tensor, lz: torch.Tensor, hy: torch.Tensor,
                hz: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Roof albedo of buildings ``owner`` (N,) at box-local ``(ly, lz)`` (metres from the box
    centre) on a box of half sizes ``(hy, hz)``."""
    col = tt.roof_colours[owner]
    roof, parapet = col[:, 0], col[:, 1]
    p = torch.stack([ly, lz], -1)

    def gravel(i):
        return _shade(roof[i], 1 + 0.22 * fbm(p[i], w[i], 1.0, 5, tt.salt + 30) + patches(i, 4.1, 0.15))

    def membrane(i):
        base = _shade(roof[i], 1 + 0.08 * fbm(p[i], w[i], 7.0, 4, tt.salt + 31) + patches(i, 3.3, 0.2))
        return mix(base, _shade(roof[i], torch.full_like(w[i], 0.8)), pulses(ly[i] + hy[i], 1.5, 0.1, w[i]))

    def patches(i, size, contrast):
        return contrast * spots(ly[i] + 100.0, lz[i] + 100.0, w[i], size, 0.55, tt.salt + 34)

    def green(i):
        dry = ((fbm(p[i], w[i], 7.0, 2, tt.salt + 32) + 0.2) * 1.5).clamp(0.0, 1.0)
        return mix(_shade(roof[i], 1 + 0.3 * fbm(p[i], w[i], 1.0, 5, tt.salt + 33)), rgb((0.45, 0.40, 0.25), ly), dry)

    def solar(i):
        a, b, wi = ly[i], lz[i], w[i]
        rows = pulses(b + hz[i] - 1.6, 2.6, 1.7, wi) * pulses(a + hy[i] - 1.6, 1.05, 1.0, wi)
        margin = box_coverage(a, hy[i] - 1.6, wi) * box_coverage(b, hz[i] - 1.6, wi)
        cells = torch.maximum(pulses(a, 0.33, 0.02, wi), pulses(b, 0.28, 0.02, wi))
        panel = mix(rgb((0.10, 0.14, 0.26), a).expand(a.shape[0], 3), rgb((0.55, 0.57, 0.60), a), 0.5 * cells)
        return mix(membrane(i), panel, rows * margin)

    out = _by_kind(tt.roof_kind[owner], {RoofKind.GRAVEL: gravel, RoofKind.MEMBRANE: membrane, RoofKind.GREEN: green,
                                         RoofKind.SOLAR: solar}, owner.shape[0])
    edge = torch.minimum(hy - ly.abs(), hz - lz.abs())
    pw = tt.roof_parapet[owner]
    gutter = box_coverage(edge - pw - 0.1, 0.1, w)
    out = mix(out, _shade(roof, torch.full_like(ly, 0.6)), 0.7 * gutter)
    return mix(out, parapet, 1 - step(edge - pw, w))


# -- small things --------------------------------------------------------------------------------
def unit_albedo(colour: torch.Tensor, top: torch.Tensor, ly: torch.Tensor, lz: torch.Tensor, hy: torch.Tensor,
                hz: torch.Tensor, alt: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Rooftop AC unit: a fan and grille on top (``top`` (N,) bool), louvres on the sides."""
    r = torch.sqrt(ly**2 + lz**2)
    fan = box_coverage(r, 0.7 * torch.minimum(hy, hz), w)
    grille = pulses(ly, 0.12, 0.04, w)
    top_c = mix(mix(colour, _shade(colour, torch.full_like(ly, 0.75)), grille), rgb((0.18, 0.18, 0.19), ly), 0.8 * fan)
    side_c = mix(colour, _shade(colour, torch.full_like(ly, 0.7)), pulses(alt, 0.15, 0.05, w))
    return torch.where(top[:, None], top_c, side_c)


def housing_albedo(colour: torch.Tensor, top: torch.Tensor, door_face: torch.Tensor, u: torch.Tensor,
                   length: torch.Tensor, alt: torch.Tensor, bottom: torch.Tensor, w: torch.Tensor, salt: int) -> torch.Tensor:
    """Stair housing: plaster walls with a door on ``door_face`` (N,) bool, membrane top."""
    p = torch.stack([u, alt], -1)
    wall = _shade(colour, 1 + 0.08 * fbm(p, w, 1.5, 4, salt + 40))
    door = box_coverage(u - length / 2, 0.5, w) * (1 - step(alt - bottom - 2.1, w)) * door_face.float()
    side = mix(wall, rgb((0.30, 0.24, 0.20), u), door)
    return torch.where(top[:, None], _shade(colour, torch.full_like(u, 0.85)), side)


def car_albedo(colour: torch.Tensor, top: torch.Tensor, cabin: torch.Tensor, alt: torch.Tensor, bottom: torch.Tensor,
               w: torch.Tensor) -> torch.Tensor:
    """Cars: body colour; cabin sides are windows; dark tyres band at the bottom of the body."""
    glass = rgb((0.10, 0.12, 0.14), alt)
    tyres = 1 - step(alt - bottom - 0.35, w)
    body = mix(colour, rgb((0.08, 0.08, 0.08), alt), tyres * 0.9)
    side = torch.where(cabin[:, None], mix(glass.expand_as(colour), colour, step(alt - 1.38, w)), body)
    return torch.where(top[:, None], colour, side)


def bark_albedo(p: torch.Tensor, w: torch.Tensor, salt: int) -> torch.Tensor:
    """Tree trunks at DRB points ``p`` (N, 3)."""
    return _shade(rgb((0.33, 0.24, 0.16), p).expand(p.shape[0], 3), 1 + 0.2 * fbm(p * torch.tensor([0.3, 1.0, 1.0]), w, 0.5, 3, salt + 50))


def plain_albedo(colour: torch.Tensor, p: torch.Tensor, w: torch.Tensor, salt: int) -> torch.Tensor:
    """Props: their colour with a little grain, at DRB points ``p`` (N, 3)."""
    return _shade(colour, 1 + 0.1 * fbm(p, w, 0.8, 3, salt + 60))


def foliage_normal(normal: torch.Tensor, p: torch.Tensor, w: torch.Tensor, salt: int) -> torch.Tensor:
    """Crown normals (N, 3) bent by 3-D noise at DRB points ``p`` so leaf clumps shade unevenly."""
    bend = torch.stack([fbm(p, w, 1.4, 2, salt + 80 + 13 * k) for k in range(3)], -1)
    n = normal + 0.6 * bend
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6)


def foliage_albedo(colour: torch.Tensor, p: torch.Tensor, up: torch.Tensor, w: torch.Tensor, salt: int) -> torch.Tensor:
    """Tree crowns: leaf clumps as 3-D noise at DRB points ``p`` (N, 3); ``up`` (N,) the
    normal's upward component (crowns are darker underneath)."""
    clumps = fbm(p, w, 1.6, 4, salt + 70)
    light = mix(colour, rgb((0.48, 0.58, 0.22), p), ((clumps - 0.2) * 2).clamp(0.0, 1.0))
    return _shade(light, (1 + 0.45 * clumps) * (0.72 + 0.28 * up))
