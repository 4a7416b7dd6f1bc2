"""Ray casting against a :class:`~latitude_edge.sim.city.City`: boxes, ellipsoids, a 2-D grid.

Frames and units: metric DRB map frame (x down, y right, z back), metres; directions are unit
vectors, so ray parameters ``t`` are metric distances along the ray. Tensors are torch float32
on the CPU.

All solids stand in the slab ``x in [-H, 0]`` (``H`` = the city's top). A uniform grid of
``GRID_CELL_M`` cells over the horizontal plane lists, per cell, every box and ellipsoid whose
footprint overlaps it (CSR arrays). :func:`cast` walks all rays through the grid at once (2-D
DDA, Amanatides & Woo): in each step every active ray is tested against the items of its current
cell, unless it passes above the cell's highest item, and a ray stops as soon as its nearest hit
so far lies before the exit of its current cell. There is no per-pixel Python loop; the loop runs
over grid steps (at most ``ny + nz``), on ever fewer rays.

A ray that starts inside a box does not hit that box (there are no interiors to see). Public
entry points run torch single-threaded (:data:`RENDER_THREADS`, :func:`render_threads`).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch

from .city import GRID_CELL_M, City

KIND_NONE, KIND_BOX, KIND_ELLIPSOID = 0, 1, 2
_PAD_M = 0.05  # footprints are padded this much when listed in grid cells
_EPS_T = 1e-3  # a hit this far past a cell's exit still ends the walk (metres)
_TINY = 1e-12
T = TypeVar("T")
#: Torch threads while casting/rendering. The work is many small element-wise ops; on the
#: shared 2-core machine two intra-op threads made them 10-100x slower under load (spinning
#: OpenMP barriers), one thread is never much slower.
RENDER_THREADS = 1


@contextmanager
def render_threads() -> Iterator[None]:
    """Run the enclosed torch work with :data:`RENDER_THREADS` intra-op threads, then restore."""
    before = torch.get_num_threads()
    torch.set_num_threads(RENDER_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class PackedCity:
    """A city's solids as tensors plus the grid.

    Boxes (B): ``box_table`` (8, B) rows ``[cy, cz, hy, hz, cos, sin, xc, hx]``: centre and
    half sizes (metres) in the box's yaw frame (local y' = cos * dy + sin * dz), DRB x centre
    and half height; ``box_material`` / ``box_owner`` (B,) int64, ``box_colour`` (B, 3).
    Ellipsoids (E, tree crowns): ``ell_table`` (6, E) rows ``[x, y, z, 1/rx, 1/ry, 1/rz]``
    (DRB centre, inverse radii), ``ell_colour`` (E, 3). Tables are stored one row per
    quantity (structure of arrays) because column-wise torch ops on (N, K) are slow. Grid: ``origin`` (y0, z0), ``cell``
    metres, ``ny`` x ``nz`` cells (cell id ``iy * nz + iz``), CSR ``*_start`` (cells + 1,) /
    ``*_items``, ``cell_top`` (cells,) highest altitude in each cell; ``top`` = H.
    """

    box_table: torch.Tensor
    box_material: torch.Tensor
    box_owner: torch.Tensor
    box_colour: torch.Tensor
    ell_table: torch.Tensor
    ell_colour: torch.Tensor
    origin: tuple[float, float]
    cell: float
    ny: int
    nz: int
    box_start: torch.Tensor
    box_items: torch.Tensor
    ell_start: torch.Tensor
    ell_items: torch.Tensor
    cell_top: torch.Tensor
    top: float

    @classmethod
    def from_city(cls, city: City, cell: float = GRID_CELL_M) -> "PackedCity":
        """Pack ``city`` (every :attr:`City.boxes` entry and every tree crown)."""
        boxes, trees = city.boxes, city.trees
        f32 = lambda rows, width: torch.tensor(np.asarray(rows, np.float64).reshape(-1, width), dtype=torch.float32)  # noqa: E731
        box_aabb = np.array([b.aabb_yz() for b in boxes]).reshape(-1, 4)
        ell_aabb = np.array([(t.y - t.crown_radius_m, t.y + t.crown_radius_m, t.z - t.crown_radius_m, t.z + t.crown_radius_m)
                             for t in trees]).reshape(-1, 4)
        tops = np.array([b.top_m for b in boxes] + [t.height_m for t in trees])
        aabb = np.concatenate([box_aabb, ell_aabb])
        lo = (aabb[:, [0, 2]].min(0) - 1.0) if len(aabb) else np.zeros(2)
        hi = (aabb[:, [1, 3]].max(0) + 1.0) if len(aabb) else np.ones(2)
        ny, nz = (int(v) for v in np.maximum(np.ceil((hi - lo) / cell), 1))
        box_start, box_items, box_top = _bin(box_aabb, tops[: len(boxes)], lo, cell, ny, nz)
        ell_start, ell_items, ell_top = _bin(ell_aabb, tops[len(boxes):], lo, cell, ny, nz)
        return cls(
            box_table=f32([(b.center_y, b.center_z, b.half_y, b.half_z, np.cos(b.yaw_rad), np.sin(b.yaw_rad),
                            -(b.top_m + b.bottom_m) / 2, (b.top_m - b.bottom_m) / 2) for b in boxes], 8).T.contiguous(),
            box_material=torch.tensor([int(b.material) for b in boxes], dtype=torch.int64),
            box_owner=torch.tensor([b.owner for b in boxes], dtype=torch.int64),
            box_colour=f32([b.colour for b in boxes], 3),
            ell_table=f32([(-t.crown_center_m, t.y, t.z, 1 / t.crown_half_height_m, 1 / t.crown_radius_m, 1 / t.crown_radius_m)
                           for t in trees], 6).T.contiguous(),
            ell_colour=f32([t.colour for t in trees], 3),
            origin=(float(lo[0]), float(lo[1])), cell=float(cell), ny=ny, nz=nz,
            box_start=box_start, box_items=box_items, ell_start=ell_start, ell_items=ell_items,
            cell_top=torch.maximum(box_top, ell_top), top=float(tops.max(initial=0.0)) + 0.01,
        )


def _bin(aabb: np.ndarray, tops: np.ndarray, lo: np.ndarray, cell: float, ny: int, nz: int):
    """CSR lists of the items whose padded footprint ``aabb`` (K, 4) overlaps each grid cell."""
    iy0 = np.clip(np.floor((aabb[:, 0] - _PAD_M - lo[0]) / cell), 0, ny - 1).astype(np.int64)
    iy1 = np.clip(np.floor((aabb[:, 1] + _PAD_M - lo[0]) / cell), 0, ny - 1).astype(np.int64)
    iz0 = np.clip(np.floor((aabb[:, 2] - _PAD_M - lo[1]) / cell), 0, nz - 1).astype(np.int64)
    iz1 = np.clip(np.floor((aabb[:, 3] + _PAD_M - lo[1]) / cell), 0, nz - 1).astype(np.int64)
    cells, items = [], []
    for k in range(len(aabb)):
        gy, gz = np.meshgrid(np.arange(iy0[k], iy1[k] + 1), np.arange(iz0[k], iz1[k] + 1), indexing="ij")
        cells.append((gy * nz + gz).ravel())
        items.append(np.full(gy.size, k))
    cells_a = np.concatenate(cells) if cells else np.zeros(0, np.int64)
    items_a = np.concatenate(items) if items else np.zeros(0, np.int64)
    order = np.argsort(cells_a, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(cells_a, minlength=ny * nz))])
    top = np.zeros(ny * nz)
    np.maximum.at(top, cells_a, tops[items_a] if len(items_a) else np.zeros(0))
    return (torch.from_numpy(start.astype(np.int64)), torch.from_numpy(items_a[order].astype(np.int64)),
            torch.tensor(top, dtype=torch.float32))


_CACHE: dict[tuple[int, object], tuple[weakref.ref, object]] = {}


def per_city(city: City, build: Callable[[City], T]) -> T:
    """``build(city)``, computed once per (city object, builder) and dropped with the city."""
    key = (id(city), build)
    hit = _CACHE.get(key)
    if hit is None or hit[0]() is not city:
        hit = (weakref.ref(city, lambda _, k=key: _CACHE.pop(k, None)), build(city))
        _CACHE[key] = hit
    return hit[1]


def packed(city: City) -> PackedCity:
    """The :class:`PackedCity` of ``city``, built once per city object and cached."""
    return per_city(city, PackedCity.from_city)


def _safe_inv(v: torch.Tensor) -> torch.Tensor:
    return 1.0 / torch.where(v.abs() < _TINY, _TINY, v)


def box_slabs(pc: PackedCity, idx: torch.Tensor, o: torch.Tensor, d: torch.Tensor):
    """Slab test of rays ``o, d`` (3, N) (one row per DRB axis) against boxes ``idx`` (N,).

    Returns ``t_near`` (N,) (``inf`` where missed or behind the origin), the entry axis (N,)
    (0: top/bottom, 1: a face of constant local y', 2: of constant local z'), and the ray's
    direction in the box's horizontal frame ``(ey, ez)`` (2, N).
    """
    cy, cz, hy, hz, cos, sin, xc, hx = pc.box_table.index_select(1, idx)
    dy, dz = o[1] - cy, o[2] - cz
    ey, ez = cos * d[1] + sin * d[2], cos * d[2] - sin * d[1]
    near, far = [], []
    for offset, v, half in ((o[0] - xc, d[0], hx), (cos * dy + sin * dz, ey, hy), (cos * dz - sin * dy, ez, hz)):
        inv = _safe_inv(v)
        mid = -offset * inv
        spread = half * inv.abs()
        near.append(mid - spread)
        far.append(mid + spread)
    tn = torch.maximum(torch.maximum(near[0], near[1]), near[2])
    tf = torch.minimum(torch.minimum(far[0], far[1]), far[2])
    axis = (tn == near[2]).long() * 2
    axis = torch.where(tn == near[1], 1, axis)
    axis = torch.where(tn == near[0], 0, axis)
    return tn.masked_fill_((tn > tf) | (tn <= 0), torch.inf), axis, torch.stack([ey, ez])


def ellipsoid_t(pc: PackedCity, idx: torch.Tensor, o: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Entry distance (N,) of rays ``o, d`` (3, N) into ellipsoids ``idx`` (N,); ``inf`` if missed."""
    e = pc.ell_table.index_select(1, idx)
    oc = (o - e[:3]) * e[3:]
    dd = d * e[3:]
    a = (dd * dd).sum(0)
    b = (oc * dd).sum(0)
    disc = b * b - a * ((oc * oc).sum(0) - 1.0)
    t = (-b - disc.clamp_min(0.0).sqrt()) / a
    return t.masked_fill_((disc < 0) | (t <= 0), torch.inf)


def _box_t(pc: PackedCity, idx: torch.Tensor, o: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    return box_slabs(pc, idx, o, d)[0]


@dataclass(frozen=True)
class Hits:
    """Nearest hits of N rays: distance ``t`` (N,) (``inf``: no solid), ``kind`` (N,) int64
    (``KIND_NONE``/``KIND_BOX``/``KIND_ELLIPSOID``) and ``index`` (N,) into the boxes or
    ellipsoids of the :class:`PackedCity`."""

    t: torch.Tensor
    kind: torch.Tensor
    index: torch.Tensor


def _cell_hits(pc: PackedCity, start, items, cells, rays, test_fn):
    """Nearest item among those listed in ``cells`` (M,) for rays ``rays`` (6, M) = (o; d):
    ``(t, item)`` (M,), ``t = inf`` where none is hit."""
    first = start.index_select(0, cells)
    count = start.index_select(0, cells + 1) - first
    m = cells.shape[0]
    best = torch.full((m,), torch.inf)
    total = int(count.sum())
    if total == 0:
        return best, torch.zeros(m, dtype=torch.int64)
    ray = torch.repeat_interleave(torch.arange(m), count, output_size=total)
    offset = torch.arange(total) - torch.repeat_interleave(torch.cumsum(count, 0) - count, count, output_size=total)
    item = items.index_select(0, first.index_select(0, ray) + offset)
    r = rays.index_select(1, ray)
    t = test_fn(pc, item, r[:3], r[3:])
    best = best.scatter_reduce(0, ray, t, "amin")
    is_best = torch.nonzero(torch.isfinite(t) & (t == best.index_select(0, ray))).squeeze(1)
    winner = torch.zeros(m, dtype=torch.int64).scatter_reduce(0, ray.index_select(0, is_best), item.index_select(0, is_best),
                                                              "amin", include_self=False)
    return best, winner


class _Walk:
    """Rays stepping together through a grid of square cells (2-D DDA, Amanatides & Woo).

    State is kept one row per quantity (floats: o (3), d (3), t_cur, t_end, tmax_y, tmax_z,
    tdel_y, tdel_z; ints: ray index, iy, iz, step y, step z) and compacted with :meth:`keep`.
    """

    def __init__(self, o, d, inv, t_cur, t_end, ridx, origin: tuple[float, float], cell: float, ny: int, nz: int) -> None:
        y0, z0 = origin
        self.ny, self.nz = ny, nz
        iy = ((o[1] + d[1] * t_cur - y0) / cell).floor().int().clamp(0, ny - 1)
        iz = ((o[2] + d[2] * t_cur - z0) / cell).floor().int().clamp(0, nz - 1)
        sy, sz = (d[1] >= 0).int() * 2 - 1, (d[2] >= 0).int() * 2 - 1
        tmax_y = (y0 + (iy + (sy > 0).int()) * cell - o[1]) * inv[1]
        tmax_z = (z0 + (iz + (sz > 0).int()) * cell - o[2]) * inv[2]
        self.f = torch.cat([o, d, torch.stack([t_cur, t_end, tmax_y, tmax_z, cell * inv[1].abs(), cell * inv[2].abs()])])
        self.i = torch.stack([ridx.int(), iy, iz, sy, sz])  # int32: twice as fast as int64 here

    @property
    def size(self) -> int:
        return self.i.shape[1]

    def segment(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(cell id, t_exit, lowest)`` (M,): the current cell, where the ray leaves it, and the
        largest DRB x (lowest point) of the ray inside it."""
        t_cur, t_end, tmax_y, tmax_z = self.f[6:10]
        t_exit = torch.minimum(torch.minimum(tmax_y, tmax_z), t_end)
        lowest = self.f[0] + torch.maximum(self.f[3] * t_cur, self.f[3] * t_exit)
        return self.i[1] * self.nz + self.i[2], t_exit, lowest

    def advance(self) -> torch.Tensor:
        """Step every ray into its next cell; returns the rays (M,) bool that left the grid."""
        tmax_y, tmax_z, tdel_y, tdel_z = self.f[8:12]
        step_y = tmax_y < tmax_z
        self.f[6] = torch.minimum(tmax_y, tmax_z)
        adv = step_y.float()
        self.f[8] += adv * tdel_y
        self.f[9] += (1 - adv) * tdel_z
        adv_i = step_y.int()
        self.i[1] += adv_i * self.i[3]
        self.i[2] += (1 - adv_i) * self.i[4]
        return (self.i[1] < 0) | (self.i[1] >= self.ny) | (self.i[2] < 0) | (self.i[2] >= self.nz)

    def keep(self, done: torch.Tensor) -> None:
        """Drop the rays where ``done`` (M,) is true."""
        if bool(done.any()):
            idx = torch.nonzero(~done).squeeze(1)
            self.f, self.i = self.f.index_select(1, idx), self.i.index_select(1, idx)


def cast(pc: PackedCity, o: torch.Tensor, d: torch.Tensor, t_max: torch.Tensor | None = None) -> Hits:
    """Nearest solid along rays ``o`` (N, 3), unit ``d`` (N, 3) within ``(0, t_max]`` (N,)."""
    n = o.shape[0]
    best_t = torch.full((n,), torch.inf)
    best_kind = torch.zeros(n, dtype=torch.int64)
    best_idx = torch.zeros(n, dtype=torch.int64)
    if n == 0 or (pc.box_items.numel() == 0 and pc.ell_items.numel() == 0):
        return Hits(best_t, best_kind, best_idx)
    o, d = o.T.contiguous(), d.T.contiguous()
    inv = _safe_inv(d)
    y0, z0 = pc.origin
    t_cur = torch.zeros(n)
    t_end = torch.full((n,), torch.inf) if t_max is None else t_max.clone()
    for k, (lo, hi) in enumerate(((-pc.top, 0.0), (y0, y0 + pc.ny * pc.cell), (z0, z0 + pc.nz * pc.cell))):
        t1, t2 = (lo - o[k]) * inv[k], (hi - o[k]) * inv[k]
        t_cur = torch.maximum(t_cur, torch.minimum(t1, t2))
        t_end = torch.minimum(t_end, torch.maximum(t1, t2))
    ridx = torch.nonzero(t_cur < t_end).squeeze(1)
    walk = _Walk(o[:, ridx], d[:, ridx], inv[:, ridx], t_cur[ridx], t_end[ridx], ridx, pc.origin, pc.cell, pc.ny, pc.nz)
    while walk.size:
        cell, t_exit, lowest = walk.segment()
        ridx = walk.i[0]
        sel = torch.nonzero(lowest >= -pc.cell_top.index_select(0, cell)).squeeze(1)
        if sel.numel():
            rays, cells, g = walk.f[:6].index_select(1, sel), cell.index_select(0, sel), ridx.index_select(0, sel)
            for start, items, fn, kind in ((pc.box_start, pc.box_items, _box_t, KIND_BOX),
                                           (pc.ell_start, pc.ell_items, ellipsoid_t, KIND_ELLIPSOID)):
                t, item = _cell_hits(pc, start, items, cells, rays, fn)
                better = torch.nonzero(t < best_t.index_select(0, g)).squeeze(1)
                if better.numel():
                    gb = g.index_select(0, better)
                    best_t[gb] = t.index_select(0, better)
                    best_kind[gb] = kind
                    best_idx[gb] = item.index_select(0, better)
        hit = best_t.index_select(0, ridx) <= t_exit + _EPS_T
        walk.keep(hit | (t_exit >= walk.f[7]) | walk.advance())
    if t_max is not None:  # a cell's items may lie beyond t_max
        beyond = best_t > t_max
        best_t[beyond], best_kind[beyond] = torch.inf, KIND_NONE
    return Hits(best_t, best_kind, best_idx)


def surface_altitude(city: City, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Altitude (metres) of the highest surface above map points ``(y, z)`` (equal shapes);
    0 where only ground is below. Float64 array of the same shape."""
    y, z = np.broadcast_arrays(y, z)
    pc = packed(city)
    o = torch.tensor(np.stack([np.full(y.size, -pc.top - 1.0), y.ravel(), z.ravel()], -1), dtype=torch.float32)
    d = torch.tensor([[1.0, 0.0, 0.0]]).expand(y.size, 3).contiguous()
    with torch.inference_mode(), render_threads():
        hits = cast(pc, o, d)
    alt = torch.where(torch.isfinite(hits.t), pc.top + 1.0 - hits.t, torch.zeros_like(hits.t))
    return alt.double().numpy().reshape(y.shape)
