"""Lighting of the synthetic city: a sun, a sky and a simple camera response.

Frames and units: directions are unit vectors in the metric DRB map frame (x down, y right =
east, z back = south, :data:`latitude_edge.frames.R_NED_DRB_SOUTH_BACK`). The sun's azimuth is a
compass bearing in degrees (0 = north, 90 = east), its elevation in degrees above the horizon.

Shading model (Lambert): ``colour = exposure * white_balance * albedo * E`` with irradiance
``E = SUN_STRENGTH * max(0, n . l) * visible + ambient * (0.6 + 0.4 * n . up)`` (a hemispherical
sky term, so roofs get more sky light than walls), clipped to [0, 1]. Rays that hit nothing see
:meth:`Lighting.sky`, a horizon-to-zenith gradient with a sun glow, under the same exposure and
white balance.

Cast shadows (``shadows=True``) cost a secondary ray toward the sun per lit pixel. Survey images
for NeRF training should be rendered **without** shadows (the default of :meth:`Lighting.sample`):
a static field cannot model shadows that move with the sun between survey images, and
Mega-NeRF's per-image appearance embedding only absorbs global colour changes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import torch

from latitude_edge.frames import R_NED_DRB_SOUTH_BACK

#: Irradiance of the sun on a surface facing it (before exposure).
SUN_STRENGTH = 1.0
#: "Up" in the DRB map frame.
UP_DRB = (-1.0, 0.0, 0.0)

_SKY_ZENITH = (0.32, 0.52, 0.86)
_SKY_HORIZON = (0.78, 0.84, 0.90)

# kind -> (sun elevation deg, exposure, white-balance half-range, ambient) sampling ranges.
_SAMPLE_RANGES = {
    "survey": ((35.0, 70.0), (0.8, 1.2), 0.10, (0.28, 0.42)),
    "test": ((25.0, 80.0), (0.7, 1.3), 0.15, (0.22, 0.48)),
}


@dataclass(frozen=True)
class Lighting:
    """Sun position (degrees), camera ``exposure`` (gain), per-channel ``white_balance`` gains
    (R, G, B), ``ambient`` sky irradiance and whether cast ``shadows`` are rendered."""

    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 50.0
    exposure: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.35
    shadows: bool = False

    def __post_init__(self) -> None:
        wb = tuple(float(x) for x in np.asarray(self.white_balance, dtype=np.float64).reshape(-1))
        if len(wb) != 3 or not all(np.isfinite(wb)) or min(wb) <= 0:
            raise ValueError(f"lighting.white_balance: expected 3 positive gains, got {self.white_balance!r}")
        if not -90.0 <= float(self.sun_elevation_deg) <= 90.0:
            raise ValueError(f"lighting.sun_elevation_deg: expected a value in [-90, 90], got {self.sun_elevation_deg!r}")
        if not np.isfinite(self.sun_azimuth_deg):
            raise ValueError(f"lighting.sun_azimuth_deg: expected a finite number, got {self.sun_azimuth_deg!r}")
        if not (np.isfinite(self.exposure) and self.exposure > 0):
            raise ValueError(f"lighting.exposure: expected a positive number, got {self.exposure!r}")
        if not (np.isfinite(self.ambient) and self.ambient >= 0):
            raise ValueError(f"lighting.ambient: expected a non-negative number, got {self.ambient!r}")
        for name in ("sun_azimuth_deg", "sun_elevation_deg", "exposure", "ambient"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "white_balance", wb)
        object.__setattr__(self, "shadows", bool(self.shadows))

    def to_dict(self) -> dict:
        """JSON-ready form (the survey writes one per image)."""
        d = asdict(self)
        d["white_balance"] = list(self.white_balance)
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "lighting") -> "Lighting":
        """Parse :meth:`to_dict` output; errors name ``where`` and the offending key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(names))
        missing = [n for n in names if n not in d]
        if unknown or missing:
            raise ValueError(f"{where}: unknown key(s) {unknown}, missing key(s) {missing}")
        if not isinstance(d["shadows"], bool):
            raise ValueError(f"{where}.shadows: expected true or false, got {d['shadows']!r}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def sample(cls, rng: np.random.Generator, kind: str = "survey", shadows: bool = False) -> "Lighting":
        """Random plausible daylight.

        ``survey``: sun elevation 35-70 deg, any azimuth, exposure 0.8-1.2, white balance +-10 %
        per channel, ambient 0.28-0.42. ``test``: a wider spread (elevation 25-80 deg, exposure
        0.7-1.3, white balance +-15 %, ambient 0.22-0.48) for query images. ``shadows`` defaults
        to off (see the module notes).
        """
        if kind not in _SAMPLE_RANGES:
            raise ValueError(f"lighting kind: expected one of {sorted(_SAMPLE_RANGES)}, got {kind!r}")
        (e0, e1), (x0, x1), wb, (a0, a1) = _SAMPLE_RANGES[kind]
        return cls(
            sun_azimuth_deg=float(rng.uniform(0.0, 360.0)),
            sun_elevation_deg=float(rng.uniform(e0, e1)),
            exposure=float(rng.uniform(x0, x1)),
            white_balance=tuple(float(g) for g in rng.uniform(1.0 - wb, 1.0 + wb, 3)),
            ambient=float(rng.uniform(a0, a1)),
            shadows=shadows,
        )

    def sun_direction(self) -> np.ndarray:
        """Unit vector (3,) in DRB pointing from the scene toward the sun."""
        az, el = np.radians(self.sun_azimuth_deg), np.radians(self.sun_elevation_deg)
        ned = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        return R_NED_DRB_SOUTH_BACK.T @ ned

    def _gain(self, like: torch.Tensor) -> torch.Tensor:
        return self.exposure * torch.tensor(self.white_balance, dtype=like.dtype, device=like.device)

    def shade(self, albedo: torch.Tensor, normal: torch.Tensor, sun_visible: torch.Tensor | None = None) -> torch.Tensor:
        """Lambert shading: ``albedo`` (N, 3) in [0, 1], unit DRB ``normal`` (N, 3), optional
        ``sun_visible`` (N,) in [0, 1] (1 = lit) -> RGB (N, 3) in [0, 1]."""
        sun = torch.tensor(self.sun_direction(), dtype=normal.dtype, device=normal.device)
        up = torch.tensor(UP_DRB, dtype=normal.dtype, device=normal.device)
        direct = SUN_STRENGTH * (normal @ sun).clamp_min(0.0)
        if sun_visible is not None:
            direct = direct * sun_visible
        irradiance = direct + self.ambient * (0.6 + 0.4 * (normal @ up))
        return (albedo * irradiance[:, None] * self._gain(albedo)).clamp(0.0, 1.0)

    def sky(self, directions: torch.Tensor) -> torch.Tensor:
        """Sky colour (N, 3) in [0, 1] seen along unit DRB ``directions`` (N, 3)."""
        up = torch.tensor(UP_DRB, dtype=directions.dtype, device=directions.device)
        sun = torch.tensor(self.sun_direction(), dtype=directions.dtype, device=directions.device)
        k = (directions @ up).clamp(0.0, 1.0).sqrt()[:, None]
        zenith = torch.tensor(_SKY_ZENITH, dtype=directions.dtype)
        horizon = torch.tensor(_SKY_HORIZON, dtype=directions.dtype)
        glow = 0.6 * (directions @ sun).clamp_min(0.0).pow(48)[:, None]
        return ((horizon + (zenith - horizon) * k + glow) * self._gain(directions)).clamp(0.0, 1.0)
