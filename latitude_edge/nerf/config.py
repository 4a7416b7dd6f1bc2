"""Configuration of a Mega-NeRF map: per-cell field architecture, ray sampling and cell layout.

These dataclasses are the contract shared by training, the upstream importer, tile packs and
the onboard renderer. All lengths are in *normalised* DRB units unless a name says ``_m``.
Every ``from_dict`` raises ``ValueError`` naming the missing or malformed key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Any

import numpy as np


def _from_dict(cls, d: dict[str, Any], where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}")
    missing = [f.name for f in fields(cls) if f.name not in d and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    return cls(**{k: (tuple(v) if isinstance(v, list) and k != "centroids" else v) for k, v in d.items()})


@dataclass(frozen=True)
class FieldConfig:
    """Architecture of one Mega-NeRF cell (an upstream ``NeRF`` sub-module).

    ``xyz_bands``/``dir_bands``: positional-encoding frequencies ``2^k``, k < L (no pi factor).
    ``layers`` x ``layer_dim`` trunk with ``cat([PE_xyz, h])`` before each index in
    ``skip_layers``; ``colour_dim`` wide colour layer; ``appearance_dim``-d embedding table with
    ``appearance_count`` rows (train + val images); ``xyz_dim`` 3 (foreground) or 4 (background,
    ``[p_sphere, 1/r]``). ``shifted_softplus``: sigma = softplus(x - 1), else ReLU.

    ``grid_levels`` > 0 (this code only, not upstream) appends a :class:`~.hash_grid.HashGrid`
    encoding of ``grid_levels`` x 2 features to the xyz encoding wherever the trunk reads
    it: ``2^grid_log2_table`` rows per level, resolutions ``grid_base_resolution`` ..
    ``grid_finest_resolution`` over the box ``grid_min`` .. ``grid_max`` (normalised DRB).
    """

    xyz_bands: int = 12
    dir_bands: int = 4
    layers: int = 8
    layer_dim: int = 256
    skip_layers: tuple[int, ...] = (4,)
    colour_dim: int = 128
    appearance_dim: int = 48
    appearance_count: int = 1
    xyz_dim: int = 3
    shifted_softplus: bool = True
    grid_levels: int = 0
    grid_log2_table: int = 15
    grid_base_resolution: int = 16
    grid_finest_resolution: int = 1024
    grid_min: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    grid_max: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("xyz_bands", "dir_bands", "layers", "layer_dim", "colour_dim", "appearance_dim", "appearance_count", "xyz_dim",
                     "grid_levels", "grid_log2_table", "grid_base_resolution", "grid_finest_resolution"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise ValueError(f"field.{name}: expected a non-negative integer, got {v!r}")
        if self.layers < 1 or self.layer_dim < 1:
            raise ValueError("field.layers and field.layer_dim must be at least 1")
        if any(not 0 < s < self.layers for s in self.skip_layers):
            raise ValueError(f"field.skip_layers: expected indices in 1..{self.layers - 1}, got {self.skip_layers}")
        if self.grid_levels > 0:
            self._check_grid()

    def _check_grid(self) -> None:
        if self.xyz_dim != 3:
            raise ValueError(f"field.grid_levels: a hash grid encodes 3-d positions, got xyz_dim {self.xyz_dim}")
        if not 1 <= self.grid_log2_table <= 24:
            raise ValueError(f"field.grid_log2_table: expected 1..24, got {self.grid_log2_table}")
        if self.grid_levels << self.grid_log2_table >= 1 << 31:  # the encoding indexes rows in int32
            raise ValueError(f"field.grid_levels: {self.grid_levels} levels of 2^{self.grid_log2_table} rows "
                             f"exceed 2^31 table rows")
        if not 1 <= self.grid_base_resolution <= self.grid_finest_resolution:
            raise ValueError(f"field.grid_base_resolution: expected 1 <= base <= grid_finest_resolution, "
                             f"got {self.grid_base_resolution}, {self.grid_finest_resolution}")
        lo, hi = (np.asarray(v, dtype=np.float64) for v in (self.grid_min, self.grid_max))
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"field.grid_min / grid_max: expected finite 3-vectors with min < max, got {self.grid_min}, {self.grid_max}")
        object.__setattr__(self, "grid_min", tuple(float(v) for v in lo))
        object.__setattr__(self, "grid_max", tuple(float(v) for v in hi))

    @classmethod
    def paper(cls, appearance_count: int) -> "FieldConfig":
        """The upstream / paper sizes (8x256, skip at 4, 128 colour, 48-d appearance, 12/4 bands)."""
        return cls(appearance_count=appearance_count)

    @classmethod
    def edge(cls, appearance_count: int) -> "FieldConfig":
        """Sized for two CPU cores (training and refinement); the demo map uses it."""
        # 12 xyz bands like the paper: with pose_scale_factor ~170 m the finest band resolves
        # ~0.5 m, the survey's ground sampling; depth and width are what the CPU cannot afford.
        return cls(xyz_bands=12, dir_bands=4, layers=4, layer_dim=128, skip_layers=(2,), colour_dim=64,
                   appearance_dim=16, appearance_count=appearance_count)

    @classmethod
    def edge_grid(cls, appearance_count: int, box_min: tuple[float, float, float],
                  box_max: tuple[float, float, float]) -> "FieldConfig":
        """A 16-level hash grid over a cell's box (normalised DRB) beside the edge profile's
        encodings, with a 3 x 64 trunk (a 4 x 128 one steps 2.3x slower for little more per
        step). On the seed-0 survey it trains in half the edge recipe's time and ends 0.4 dB
        below it (docs/results/demo-map/hash-grid); the demo map keeps the edge profile."""
        # 2^15 rows x 2 features x 16 levels is 4 MiB of float32 per cell: four cells stay within
        # the demo pack's 20 MB. 1024 over the seed-0 survey's 225 m cell boxes puts the finest vertices
        # 0.22 m apart.
        return cls.edge(appearance_count).replace(layers=3, layer_dim=64, skip_layers=(), colour_dim=64,
                                                  grid_levels=16, grid_log2_table=15, grid_base_resolution=16,
                                                  grid_finest_resolution=1024, grid_min=tuple(box_min),
                                                  grid_max=tuple(box_max))

    def replace(self, **changes: Any) -> "FieldConfig":
        """A copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form; without a grid (``grid_levels`` 0) the ``grid_*`` keys are left out,
        so packs of grid-less maps read as before."""
        d = asdict(self)
        d["skip_layers"] = list(self.skip_layers)
        if self.grid_levels == 0:
            return {k: v for k, v in d.items() if not k.startswith("grid_")}
        d["grid_min"], d["grid_max"] = list(self.grid_min), list(self.grid_max)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "field") -> "FieldConfig":
        """Inverse of :meth:`to_dict`."""
        return _from_dict(cls, d, where)


@dataclass(frozen=True)
class SamplingConfig:
    """Ray sampling (upstream ``rendering.py``), normalised units.

    ``near``/``far``: default ray bounds (upstream: 1 m / scale and 2.0 without background).
    ``altitude_range``: normalised ``[top, ground]`` DRB down-coordinates of the slab that can
    contain geometry (upstream ``ray_altitude_range``), or ``None``. ``coarse_samples`` linear
    samples plus ``fine_samples`` inverse-CDF samples, composited together.
    """

    coarse_samples: int = 256
    fine_samples: int = 512
    near: float = 0.0
    far: float = 2.0
    altitude_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.coarse_samples < 2 or self.fine_samples < 0:
            raise ValueError(f"sampling: expected coarse_samples >= 2 and fine_samples >= 0, got {self.coarse_samples}, {self.fine_samples}")
        if not (np.isfinite(self.near) and np.isfinite(self.far) and 0 <= self.near < self.far):
            raise ValueError(f"sampling: expected 0 <= near < far, got near={self.near}, far={self.far}")
        if self.altitude_range is not None:
            top, ground = (float(x) for x in self.altitude_range)
            if not top < ground:
                raise ValueError(f"sampling.altitude_range: expected [top, ground] with top < ground (DRB down), got {self.altitude_range}")
            object.__setattr__(self, "altitude_range", (top, ground))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        d = asdict(self)
        d["altitude_range"] = None if self.altitude_range is None else list(self.altitude_range)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "sampling") -> "SamplingConfig":
        """Inverse of :meth:`to_dict`."""
        return _from_dict(cls, d, where)


@dataclass(frozen=True)
class CellLayout:
    """Where the cells are (upstream ``params.pt`` / container attributes), normalised DRB.

    ``centroids`` (C, 3) in cell order, the first (down) coordinate 0 as upstream;
    ``grid_dim`` (G0, G1) with C = G0 * G1 (row-major, i outer); ``boundary_margin`` >= 1
    (1.15 upstream: inverse-distance blending over cells within margin x nearest distance);
    ``cluster_2d``: distances ignore the altitude coordinate.
    """

    centroids: np.ndarray
    grid_dim: tuple[int, int]
    boundary_margin: float = 1.15
    cluster_2d: bool = False

    def __post_init__(self) -> None:
        c = np.asarray(self.centroids, dtype=np.float32)
        if c.ndim != 2 or c.shape[1] != 3 or not np.all(np.isfinite(c)):
            raise ValueError(f"layout.centroids: expected a finite (C, 3) array, got shape {c.shape}")
        g = tuple(int(x) for x in self.grid_dim)
        if len(g) != 2 or g[0] * g[1] != c.shape[0]:
            raise ValueError(f"layout.grid_dim: {list(g)} does not match {c.shape[0]} centroids")
        if not self.boundary_margin >= 1.0:
            raise ValueError(f"layout.boundary_margin: expected >= 1, got {self.boundary_margin}")
        object.__setattr__(self, "centroids", c)
        object.__setattr__(self, "grid_dim", g)

    @property
    def cell_count(self) -> int:
        """Number of cells C."""
        return int(self.centroids.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"centroids": self.centroids.tolist(), "grid_dim": list(self.grid_dim),
                "boundary_margin": float(self.boundary_margin), "cluster_2d": bool(self.cluster_2d)}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "layout") -> "CellLayout":
        """Inverse of :meth:`to_dict`."""
        return _from_dict(cls, d, where)
