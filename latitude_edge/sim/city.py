"""A procedural city, generated deterministically from a seed.

Frame and units: the metric DRB map frame (x down, y right = east, z back = south), metres. The
ground is the plane ``x = 0`` (altitude = ``-x``); the city's footprint, streets and sidewalks
included, spans ``y, z in [-extent_m, +extent_m]``; outside it lies open farmland.

Layout: a grid of streets (carriageway with lane markings and zebra crossings, sidewalks) around
blocks; each block is built up (1-4 lots with one building each), a park (grass, paths, trees),
a plaza (paving, fountain, benches, trees) or a parking lot (marked bays, cars). Buildings are
one box, an L (two boxes), a tower on a podium, or a box rotated about the vertical; each has a
facade style (window grid, floor bands, materials) and a roof style with rooftop units. Every
solid is an oriented box (:class:`Box`) except tree crowns (ellipsoids, :class:`Tree`).

The renderer (:mod:`latitude_edge.sim.city_renderer`) draws it; this module only describes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

import numpy as np

RGB = tuple[float, float, float]


class Material(IntEnum):
    """How a box is textured."""

    BUILDING = 1  # walls: facade style; top: roof style (of the owning building)
    ROOF_UNIT = 2  # air-conditioning unit: grille on top
    ROOF_HOUSING = 3  # stair / lift housing on a roof
    CAR = 4
    TRUNK = 5
    PROP = 6  # fountain basin, bench, kiosk: plain material


class BlockKind(IntEnum):
    """What fills a block between streets."""

    BUILDINGS = 0
    PARK = 1
    PLAZA = 2
    PARKING = 3


class FacadeKind(IntEnum):
    PUNCHED = 0  # plaster wall with a grid of windows
    BRICK = 1  # brick wall with a grid of windows
    CURTAIN = 2  # glass curtain wall with mullions
    RIBBON = 3  # horizontal window strips per floor


class RoofKind(IntEnum):
    GRAVEL = 0
    MEMBRANE = 1  # seams every ~1.5 m
    GREEN = 2
    SOLAR = 3  # membrane with rows of panels


#: Parking lots (metres): bay width and depth, aisle width, margin to the block edge.
PARKING_BAY_WIDTH_M = 2.5
PARKING_BAY_DEPTH_M = 5.0
PARKING_AISLE_M = 6.0
PARKING_MARGIN_M = 2.0
#: Parks: width of the two crossing paths (metres).
PARK_PATH_WIDTH_M = 2.5
#: Grid cell used by the ray caster (metres); part of the city's description for reproducibility.
GRID_CELL_M = 8.0


@dataclass(frozen=True)
class Box:
    """A box standing between altitudes ``bottom_m`` and ``top_m`` (metres above ground).

    Centre ``(center_y, center_z)`` and half sizes ``(half_y, half_z)`` in metres, rotated by
    ``yaw_rad`` about the down axis (local y' = cos * dy + sin * dz). ``owner`` is the index of
    the building (in ``City.buildings``) the box belongs to, or -1; ``colour`` the base albedo.
    """

    center_y: float
    center_z: float
    half_y: float
    half_z: float
    bottom_m: float
    top_m: float
    material: Material
    colour: RGB
    yaw_rad: float = 0.0
    owner: int = -1

    def aabb_yz(self) -> tuple[float, float, float, float]:
        """Axis-aligned footprint ``(y_min, y_max, z_min, z_max)`` in metres."""
        c, s = abs(np.cos(self.yaw_rad)), abs(np.sin(self.yaw_rad))
        ey, ez = self.half_y * c + self.half_z * s, self.half_y * s + self.half_z * c
        return self.center_y - ey, self.center_y + ey, self.center_z - ez, self.center_z + ez

    def local_to_world(self, u: float, v: float) -> tuple[float, float]:
        """Box-local horizontal offsets ``(u, v)`` (along half_y, half_z) -> world ``(y, z)``."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return self.center_y + c * u - s * v, self.center_z + s * u + c * v


@dataclass(frozen=True)
class FacadeStyle:
    """Walls of a building: colours (albedo RGB in [0, 1]) and window-grid sizes in metres."""

    kind: FacadeKind
    wall: RGB
    window: RGB
    trim: RGB  # floor bands, mullions, window frames
    shop: RGB  # ground-floor shop fronts
    floor_height_m: float
    window_width_m: float
    window_height_m: float
    window_spacing_m: float
    band_height_m: float


@dataclass(frozen=True)
class RoofStyle:
    """Roof material and the parapet band along its edges (width in metres)."""

    kind: RoofKind
    colour: RGB
    parapet: RGB
    parapet_width_m: float


@dataclass(frozen=True)
class Building:
    """One or two :class:`Box` es (``BUILDING``) plus rooftop boxes, and their styles."""

    boxes: tuple[Box, ...]
    rooftop: tuple[Box, ...]
    facade: FacadeStyle
    roof: RoofStyle

    @property
    def height_m(self) -> float:
        """Highest point, rooftop units included (metres above ground)."""
        return max(b.top_m for b in self.boxes + self.rooftop)

    @property
    def footprint_m2(self) -> float:
        """Ground area of the boxes standing on the ground (square metres)."""
        return float(sum(4 * b.half_y * b.half_z for b in self.boxes if b.bottom_m == 0.0))


@dataclass(frozen=True)
class Tree:
    """A trunk at ``(y, z)`` up to ``crown_center_m`` and an ellipsoidal crown around that
    point (horizontal radius ``crown_radius_m``, vertical half-height ``crown_half_height_m``)."""

    y: float
    z: float
    crown_center_m: float
    crown_radius_m: float
    crown_half_height_m: float
    colour: RGB

    TRUNK_HALF_M: ClassVar[float] = 0.18  # trunks are square posts of this half width

    @property
    def height_m(self) -> float:
        return self.crown_center_m + self.crown_half_height_m


@dataclass(frozen=True)
class StreetLayout:
    """Street centre lines and what fills each block.

    ``lines_y``: y of the streets running along z; ``lines_z``: z of the streets running along
    y (both ascending, metres). ``block_kinds[i][j]`` is the :class:`BlockKind` of the block
    between ``lines_y[i], lines_y[i+1]`` and ``lines_z[j], lines_z[j+1]``.
    """

    lines_y: tuple[float, ...]
    lines_z: tuple[float, ...]
    road_half_width_m: float
    sidewalk_width_m: float
    block_kinds: tuple[tuple[int, ...], ...]

    @property
    def street_half_width_m(self) -> float:
        """Half width of a street, sidewalks included."""
        return self.road_half_width_m + self.sidewalk_width_m

    def block_bounds(self, i: int, j: int) -> tuple[float, float, float, float]:
        """Interior ``(y0, y1, z0, z1)`` of block ``(i, j)`` (inside the sidewalks), metres."""
        s = self.street_half_width_m
        return self.lines_y[i] + s, self.lines_y[i + 1] - s, self.lines_z[j] + s, self.lines_z[j + 1] - s


@dataclass(frozen=True)
class _Preset:
    extent_m: float
    blocks: int  # per side
    pitch_jitter_m: float
    road_half_width_m: float
    sidewalk_width_m: float
    special: dict  # BlockKind -> count
    lots: tuple[tuple[int, int], ...]  # lot splits (along y, along z) to choose from
    street_tree_fraction: float
    setback_m: tuple[float, float]  # building setback from its lot edges


PRESETS: dict[str, _Preset] = {
    "default": _Preset(180.0, 6, 6.0, 4.5, 3.0, {BlockKind.PARK: 3, BlockKind.PLAZA: 2, BlockKind.PARKING: 3},
                       ((1, 2), (2, 1), (2, 2), (2, 2), (3, 1), (1, 3)), 0.35, (1.5, 4.0)),
    "small": _Preset(60.0, 3, 3.0, 3.5, 2.0, {BlockKind.PARK: 1, BlockKind.PLAZA: 1, BlockKind.PARKING: 1},
                     ((1, 2), (2, 1), (2, 2), (1, 1)), 0.35, (0.8, 2.0)),
}

_WALLS = ((0.86, 0.82, 0.74), (0.93, 0.91, 0.86), (0.78, 0.72, 0.62), (0.70, 0.70, 0.70), (0.85, 0.73, 0.58),
          (0.90, 0.84, 0.62), (0.64, 0.60, 0.56), (0.80, 0.62, 0.52))
_BRICKS = ((0.62, 0.32, 0.24), (0.55, 0.28, 0.22), (0.70, 0.45, 0.32), (0.48, 0.36, 0.30))
_GLASS = ((0.28, 0.40, 0.50), (0.22, 0.36, 0.36), (0.40, 0.36, 0.30), (0.30, 0.34, 0.42))
_ROOFS = {
    RoofKind.GRAVEL: ((0.55, 0.53, 0.50), (0.62, 0.58, 0.52), (0.47, 0.47, 0.48)),
    RoofKind.MEMBRANE: ((0.80, 0.80, 0.78), (0.42, 0.42, 0.44), (0.66, 0.62, 0.58)),
    RoofKind.GREEN: ((0.32, 0.45, 0.22), (0.40, 0.48, 0.26)),
    RoofKind.SOLAR: ((0.78, 0.78, 0.76), (0.60, 0.60, 0.60)),
}
_CARS = ((0.85, 0.85, 0.85), (0.10, 0.10, 0.12), (0.60, 0.10, 0.10), (0.15, 0.25, 0.55), (0.55, 0.56, 0.58),
         (0.80, 0.70, 0.20), (0.20, 0.40, 0.25), (0.95, 0.95, 0.95))


@dataclass(frozen=True)
class City:
    """A generated city: layout, buildings, trees and small props (cars, benches, ...)."""

    seed: int
    preset: str
    extent_m: float
    layout: StreetLayout
    buildings: tuple[Building, ...]
    trees: tuple[Tree, ...]
    props: tuple[Box, ...]

    @classmethod
    def generate(cls, seed: int, preset: str = "default") -> "City":
        """Build the city of ``preset`` ("default": 360 m x 360 m, >= 50 buildings; "small":
        120 m x 120 m, ~12 buildings) from ``seed``; the same arguments give the same city."""
        if preset not in PRESETS:
            raise ValueError(f"city preset: expected one of {sorted(PRESETS)}, got {preset!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"city seed: expected a non-negative integer, got {seed!r}")
        return _Generator(int(seed), preset, PRESETS[preset]).city()

    @property
    def boxes(self) -> tuple[Box, ...]:
        """Every solid box: building boxes, rooftop boxes, tree trunks and props."""
        out = [b for bd in self.buildings for b in bd.boxes + bd.rooftop]
        out += [Box(t.y, t.z, Tree.TRUNK_HALF_M, Tree.TRUNK_HALF_M, 0.0, t.crown_center_m, Material.TRUNK,
                    (0.33, 0.24, 0.16)) for t in self.trees]
        return tuple(out) + self.props

    @property
    def max_height_m(self) -> float:
        """Highest point of any structure (metres above ground)."""
        heights = [b.top_m for b in self.boxes] + [t.height_m for t in self.trees]
        return float(max(heights, default=0.0))

    def to_summary(self) -> dict:
        """JSON-ready counts and sizes (metres, square metres)."""
        heights = [b.height_m for b in self.buildings]
        kinds = [k for row in self.layout.block_kinds for k in row]
        props = [p.material for p in self.props]
        return {
            "seed": self.seed,
            "preset": self.preset,
            "extent_m": self.extent_m,
            "footprint_m": 2 * self.extent_m,
            "blocks": {k.name.lower(): kinds.count(int(k)) for k in BlockKind},
            "buildings": len(self.buildings),
            "building_boxes": sum(len(b.boxes) for b in self.buildings),
            "rooftop_boxes": sum(len(b.rooftop) for b in self.buildings),
            "rotated_buildings": sum(any(x.yaw_rad != 0 for x in b.boxes) for b in self.buildings),
            "trees": len(self.trees),
            "cars": props.count(Material.CAR) // 2,
            "props": len(self.props),
            "building_height_m": {"min": min(heights, default=0.0), "max": max(heights, default=0.0),
                                  "mean": float(np.mean(heights)) if heights else 0.0},
            "built_area_m2": float(sum(b.footprint_m2 for b in self.buildings)),
            "max_height_m": self.max_height_m,
        }

    def top_view(self, resolution_m: float) -> np.ndarray:
        """Orthographic nadir RGB image (H, W, 3) float32 in [0, 1] of ``[-extent, extent]^2``.

        Pixels are ``resolution_m`` square; row 0 is the north edge (z = -extent), column 0 the
        west edge (y = -extent), so the image reads like a map with north up. Lit by an overhead
        sun without shadows.
        """
        from .city_renderer import render_top_view  # the renderer imports this module

        return render_top_view(self, resolution_m)

    def height_at(self, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Altitude (metres above ground) of the highest surface at map points ``(y, z)``
        (any equal shapes, metres); 0 on open ground."""
        from .city_raycast import surface_altitude

        return surface_altitude(self, np.asarray(y, dtype=np.float64), np.asarray(z, dtype=np.float64))


class _Generator:
    """One pass of city generation; all randomness comes from one ``np.random.Generator``."""

    def __init__(self, seed: int, preset_name: str, preset: _Preset) -> None:
        self.seed, self.name, self.p = seed, preset_name, preset
        self.rng = np.random.default_rng([seed, sorted(PRESETS).index(preset_name)])
        self.buildings: list[Building] = []
        self.trees: list[Tree] = []
        self.props: list[Box] = []

    # -- helpers -------------------------------------------------------------------------------
    def _u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def _pick(self, options):
        return options[int(self.rng.integers(len(options)))]

    def _jitter(self, rgb: RGB, amount: float = 0.05) -> RGB:
        return tuple(float(np.clip(c + self.rng.uniform(-amount, amount), 0.02, 0.98)) for c in rgb)

    # -- layout --------------------------------------------------------------------------------
    def city(self) -> City:
        p = self.p
        edge = p.extent_m - p.road_half_width_m - p.sidewalk_width_m
        lines = []
        for _ in range(2):
            pos = np.linspace(-edge, edge, p.blocks + 1)
            pos[1:-1] += self.rng.uniform(-p.pitch_jitter_m, p.pitch_jitter_m, p.blocks - 1)
            lines.append(tuple(float(v) for v in pos))
        kinds = [int(BlockKind.BUILDINGS)] * (p.blocks * p.blocks)
        special = [k for k, n in p.special.items() for _ in range(n)]
        for k, idx in zip(special, self.rng.permutation(len(kinds))[: len(special)]):
            kinds[idx] = int(k)
        block_kinds = tuple(tuple(kinds[i * p.blocks:(i + 1) * p.blocks]) for i in range(p.blocks))
        layout = StreetLayout(lines[0], lines[1], p.road_half_width_m, p.sidewalk_width_m, block_kinds)
        fill = {BlockKind.BUILDINGS: self._built_block, BlockKind.PARK: self._park,
                BlockKind.PLAZA: self._plaza, BlockKind.PARKING: self._parking}
        for i in range(p.blocks):
            for j in range(p.blocks):
                fill[BlockKind(block_kinds[i][j])](layout.block_bounds(i, j))
        self._street_trees(layout)
        return City(self.seed, self.name, p.extent_m, layout, tuple(self.buildings), tuple(self.trees), tuple(self.props))

    # -- buildings -----------------------------------------------------------------------------
    def _built_block(self, bounds) -> None:
        y0, y1, z0, z1 = bounds
        ny, nz = self._pick(self.p.lots)
        ys = self._splits(y0, y1, ny)
        zs = self._splits(z0, z1, nz)
        for a in range(ny):
            for b in range(nz):
                self._building((ys[a], ys[a + 1], zs[b], zs[b + 1]))
        self._scatter_trees(bounds, count=int(self.rng.integers(0, 3)), avoid=self._footprints(bounds))

    def _splits(self, lo: float, hi: float, n: int) -> list[float]:
        cuts = np.linspace(lo, hi, n + 1)
        cuts[1:-1] += self.rng.uniform(-0.12, 0.12, n - 1) * (hi - lo) / n
        return [float(c) for c in cuts]

    def _height(self, lo: float = 6.0, hi: float = 52.0) -> float:
        return float(np.clip(np.exp(self.rng.uniform(np.log(lo), np.log(hi))), 5.0, 56.0))

    def _building(self, lot) -> None:
        y0, y1, z0, z1 = lot
        sb = [self._u(*self.p.setback_m) for _ in range(4)]
        y0, y1, z0, z1 = y0 + sb[0], y1 - sb[1], z0 + sb[2], z1 - sb[3]
        if y1 - y0 < 6.0 or z1 - z0 < 6.0:
            return
        owner = len(self.buildings)
        cy, cz, hy, hz = (y0 + y1) / 2, (z0 + z1) / 2, (y1 - y0) / 2, (z1 - z0) / 2
        shape = self.rng.choice(4, p=[0.4, 0.25, 0.2, 0.15])
        mk = lambda cy_, cz_, hy_, hz_, bot, top, yaw=0.0: Box(  # noqa: E731
            cy_, cz_, hy_, hz_, bot, top, Material.BUILDING, (1.0, 1.0, 1.0), yaw, owner)
        if shape == 0:  # one box, not necessarily filling the lot
            fy, fz = self._u(0.7, 1.0), self._u(0.7, 1.0)
            boxes = [mk(cy, cz, hy * fy, hz * fz, 0.0, self._height())]
        elif shape == 1:  # L: a full-length bar plus a wing in one corner
            h = self._height()
            sy, sz = self._pick((-1, 1)), self._pick((-1, 1))
            bar = self._u(0.35, 0.55) * hz
            wing = self._u(0.35, 0.6) * hy
            boxes = [mk(cy, cz + sz * (hz - bar), hy, bar, 0.0, h),
                     mk(cy + sy * (hy - wing), cz - sz * bar, wing, hz - bar, 0.0, float(np.clip(h * self._u(0.5, 1.0), 5.0, 56.0)))]
        elif shape == 2:  # tower on a podium
            podium = self._u(5.0, 11.0)
            fy, fz = self._u(0.4, 0.7), self._u(0.4, 0.7)
            ty = cy + self._u(-1, 1) * hy * (1 - fy)
            tz = cz + self._u(-1, 1) * hz * (1 - fz)
            boxes = [mk(cy, cz, hy, hz, 0.0, podium), mk(ty, tz, hy * fy, hz * fz, podium, self._height(max(podium + 8, 18.0), 56.0))]
        else:  # rotated box fitted inside the lot
            yaw = np.radians(self._u(12.0, 35.0) * self._pick((-1, 1)))
            c, s = np.cos(yaw), abs(np.sin(yaw))
            ratio = self._u(0.5, 1.0)
            # Half sizes (a, a * ratio) whose rotated extent fits (hy, hz).
            a = min(hy / (c + ratio * s), hz / (s + ratio * c))
            boxes = [mk(cy, cz, a, a * ratio, 0.0, self._height(), float(yaw))]
        boxes = [b for b in boxes if b.half_y > 1.5 and b.half_z > 1.5]
        if not boxes:
            return
        self.buildings.append(Building(tuple(boxes), self._rooftop(max(boxes, key=lambda b: b.top_m), owner),
                                       self._facade(), self._roof()))

    def _rooftop(self, top: Box, owner: int) -> tuple[Box, ...]:
        placed: list[tuple[float, float, float, float]] = []
        out: list[Box] = []
        wanted = ["housing"] if self.rng.random() < 0.6 else []
        wanted += ["unit"] * int(self.rng.integers(1, 7))
        for kind in wanted:
            if kind == "housing":
                hu, hv, height, mat, col = self._u(1.5, 2.5), self._u(1.5, 2.2), self._u(2.4, 3.0), Material.ROOF_HOUSING, self._jitter((0.72, 0.70, 0.66))
            else:
                hu, hv, height, mat, col = self._u(0.5, 1.4), self._u(0.5, 1.0), self._u(0.8, 2.0), Material.ROOF_UNIT, self._jitter((0.78, 0.79, 0.80), 0.06)
            for _ in range(8):
                mu, mv = top.half_y - hu - 1.0, top.half_z - hv - 1.0
                if mu <= 0 or mv <= 0:
                    break
                u, v = self._u(-mu, mu), self._u(-mv, mv)
                if all(abs(u - pu) > hu + pu_h + 0.5 or abs(v - pv) > hv + pv_h + 0.5 for pu, pv, pu_h, pv_h in placed):
                    placed.append((u, v, hu, hv))
                    wy, wz = top.local_to_world(u, v)
                    out.append(Box(wy, wz, hu, hv, top.top_m, top.top_m + height, mat, col, top.yaw_rad, owner))
                    break
        return tuple(out)

    def _facade(self) -> FacadeStyle:
        kind = FacadeKind(int(self.rng.choice(4, p=[0.4, 0.2, 0.2, 0.2])))
        wall = self._jitter(self._pick(_BRICKS if kind == FacadeKind.BRICK else _WALLS))
        glass = self._jitter(self._pick(_GLASS), 0.04)
        if kind == FacadeKind.CURTAIN:
            wall, glass = glass, self._jitter(glass, 0.03)
        trim = self._jitter((0.9, 0.9, 0.88) if self.rng.random() < 0.5 else (0.35, 0.35, 0.36), 0.04)
        floor = self._u(3.0, 4.0)
        spacing = self._u(1.6, 3.6) if kind != FacadeKind.CURTAIN else self._u(1.2, 1.8)
        return FacadeStyle(kind, wall, glass, trim, self._jitter(self._pick(_CARS)), floor,
                           spacing * self._u(0.45, 0.7), floor * self._u(0.4, 0.6), spacing, self._u(0.2, 0.5))

    def _roof(self) -> RoofStyle:
        kind = RoofKind(int(self.rng.choice(4, p=[0.35, 0.3, 0.15, 0.2])))
        return RoofStyle(kind, self._jitter(self._pick(_ROOFS[kind])), self._jitter((0.72, 0.70, 0.66)), self._u(0.3, 0.6))

    def _footprints(self, bounds) -> list[tuple[float, float, float, float]]:
        y0, y1, z0, z1 = bounds
        return [b.aabb_yz() for bd in self.buildings for b in bd.boxes
                if y0 <= b.center_y <= y1 and z0 <= b.center_z <= z1]

    # -- open blocks ---------------------------------------------------------------------------
    def _park(self, bounds) -> None:
        y0, y1, z0, z1 = bounds
        cy, cz, w = (y0 + y1) / 2, (z0 + z1) / 2, PARK_PATH_WIDTH_M / 2
        paths = [(y0, y1, cz - w, cz + w), (cy - w, cy + w, z0, z1)]
        self._scatter_trees(bounds, count=int((y1 - y0) * (z1 - z0) / 55), avoid=paths)
        for k in range(int(self.rng.integers(2, 5))):
            by, bz = (cy + self._u(-0.4, 0.4) * (y1 - y0), cz + 1.9) if k % 2 else (cy + 1.9, cz + self._u(-0.4, 0.4) * (z1 - z0))
            self.props.append(Box(by, bz, 0.9 if k % 2 else 0.3, 0.3 if k % 2 else 0.9, 0.0, 0.5, Material.PROP, (0.45, 0.30, 0.18)))

    def _plaza(self, bounds) -> None:
        y0, y1, z0, z1 = bounds
        cy, cz = (y0 + y1) / 2, (z0 + z1) / 2
        r = self._u(3.0, 5.0)
        self.props.append(Box(cy, cz, r, r, 0.0, 0.6, Material.PROP, (0.70, 0.68, 0.64)))
        self.props.append(Box(cy, cz, r - 0.5, r - 0.5, 0.0, 0.65, Material.PROP, (0.25, 0.38, 0.45)))
        ring = min(y1 - y0, z1 - z0) * 0.36
        n = int(self.rng.integers(6, 11))
        phase = self._u(0, 2 * np.pi)
        for k in range(n):
            a = phase + 2 * np.pi * k / n
            self._tree(cy + ring * np.cos(a), cz + ring * np.sin(a))
        kiosk = self.rng.random() < 0.6
        if kiosk:
            self.props.append(Box(y0 + 4.0, z1 - 4.0, 1.6, 1.2, 0.0, 2.8, Material.PROP, self._jitter((0.55, 0.22, 0.18))))

    def _parking(self, bounds) -> None:
        for y, z in parking_bays(bounds):
            if self.rng.random() < 0.6:
                self._car(y, z)
        y0, y1, z0, z1 = bounds
        for y in np.arange(y0 + 4.0, y1 - 2.0, 9.0):
            self._tree(float(y), z0 + 0.9, small=True)

    def _car(self, y: float, z: float) -> None:
        col = self._jitter(self._pick(_CARS), 0.03)
        dz = self._u(-0.2, 0.2)
        self.props.append(Box(y, z + dz, 0.88, 2.15, 0.15, 0.9, Material.CAR, col))
        self.props.append(Box(y, z + dz + self._u(0.0, 0.3), 0.78, 1.2, 0.9, 1.45, Material.CAR, col))

    # -- trees ---------------------------------------------------------------------------------
    def _tree(self, y: float, z: float, small: bool = False) -> None:
        r = self._u(1.2, 2.0) if small else self._u(1.6, 3.6)
        hh = r * self._u(0.8, 1.3)
        trunk = self._u(1.8, 4.0)
        col = self._jitter((0.22, 0.38, 0.14) if self.rng.random() < 0.7 else (0.30, 0.42, 0.16), 0.05)
        self.trees.append(Tree(float(y), float(z), trunk + hh * 0.7, r, hh, col))

    def _scatter_trees(self, bounds, count: int, avoid) -> None:
        y0, y1, z0, z1 = bounds
        pts: list[tuple[float, float]] = []
        for _ in range(count * 6):
            if len(pts) >= count:
                break
            y, z = self._u(y0 + 2.5, y1 - 2.5), self._u(z0 + 2.5, z1 - 2.5)
            if any(a - 3.0 < y < b + 3.0 and c - 3.0 < z < d + 3.0 for a, b, c, d in avoid):
                continue
            if all((y - py) ** 2 + (z - pz) ** 2 > 25.0 for py, pz in pts):
                pts.append((y, z))
                self._tree(y, z)

    def _street_trees(self, layout: StreetLayout) -> None:
        s = layout.street_half_width_m
        offset = layout.road_half_width_m + 1.0
        for along, across in ((layout.lines_y, layout.lines_z), (layout.lines_z, layout.lines_y)):
            for line in across:
                for side in (-1.0, 1.0):
                    if abs(line + side * offset) > self.p.extent_m - 1.0:
                        continue
                    for a, b in zip(along[:-1], along[1:]):
                        if self.rng.random() >= self.p.street_tree_fraction:
                            continue
                        for t in np.arange(a + s + 3.0, b - s - 2.0, self._u(9.0, 13.0)):
                            y, z = (float(t), line + side * offset) if across is layout.lines_z else (line + side * offset, float(t))
                            self._tree(y, z)


def parking_bays(bounds: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    """Bay centres ``(y, z)`` (metres) of a parking lot filling block interior ``bounds``.

    Bays are ``PARKING_BAY_WIDTH_M`` wide along y; along z a period of two bay rows and one
    aisle repeats from ``z0 + PARKING_MARGIN_M``. The ground texture draws the same lines.
    """
    y0, y1, z0, z1 = bounds
    n_y, n_rows = parking_counts(bounds)
    period = 2 * PARKING_BAY_DEPTH_M + PARKING_AISLE_M
    out = []
    for r in range(n_rows):
        for half in (0.5, 1.5):
            z = z0 + PARKING_MARGIN_M + r * period + half * PARKING_BAY_DEPTH_M
            out += [(y0 + PARKING_MARGIN_M + (k + 0.5) * PARKING_BAY_WIDTH_M, z) for k in range(n_y)]
    return out


def parking_counts(bounds: tuple[float, float, float, float]) -> tuple[int, int]:
    """``(bays per row, double rows)`` of a parking lot in block interior ``bounds``."""
    y0, y1, z0, z1 = bounds
    period = 2 * PARKING_BAY_DEPTH_M + PARKING_AISLE_M
    n_y = int((y1 - y0 - 2 * PARKING_MARGIN_M) // PARKING_BAY_WIDTH_M)
    n_rows = int((z1 - z0 - 2 * PARKING_MARGIN_M - 2 * PARKING_BAY_DEPTH_M) // period) + 1
    return max(n_y, 0), max(n_rows, 0)
