"""``latitude.json``: side data that upstream datasets lack (optional; our synthetic city writes it).

JSON object, format version 1::

    {
      "format": "latitude-dataset", "version": 1,
      "kind": "survey" | "test-flight",
      "geo_reference": GeoReference.to_dict() | null,   # WGS84 origin at metric DRB 0
      "city": {"seed": int, "preset": str} | null,      # the synthetic city it shows
      "ray_altitude_range_m": [top, ground] | null,     # metric DRB down-coordinates, top < ground
      "depth": {...DEPTH_DEFINITION...} | null,         # present: every image has a depth file
      "lighting": {stem: Lighting.to_dict(), ...},      # per image, may be empty
      "capture_groups": {stem: str, ...}                # optional: the flight line (or other
    }                                                   #   capture under one lighting) per image
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..frames import GeoReference
from .layout import DEPTH_DIR, DatasetError

FORMAT_NAME = "latitude-dataset"
FORMAT_VERSION = 1
KINDS = ("survey", "test-flight")

#: What a depth file holds; written verbatim into the side file.
DEPTH_DEFINITION: dict[str, str] = {
    "path": f"<split>/{DEPTH_DIR}/<stem>.npy",
    "dtype": "float32",
    "shape": "(H, W)",
    "unit": "m",
    "definition": "distance along the ray from the camera centre through the pixel centre (+0.5) "
    "to the first surface; +inf where the ray hits nothing (sky)",
}


def capture_groups(value: Any, where: str) -> dict[str, str]:
    """``value`` checked as capture groups {image stem: non-empty group name}; ``ValueError`` naming ``where``."""
    if not isinstance(value, dict) or not all(isinstance(v, str) and v for v in value.values()):
        raise ValueError(f"{where}: expected an object {{image stem: non-empty group name}}")
    return dict(value)


@dataclass(frozen=True)
class SideInfo:
    """Contents of ``latitude.json``; see the module docstring for units and frames."""

    kind: str = "survey"
    geo_reference: GeoReference | None = None
    city_seed: int | None = None
    city_preset: str | None = None
    ray_altitude_range_m: tuple[float, float] | None = None
    has_depth: bool = False
    lighting: dict[str, dict[str, Any]] = field(default_factory=dict)
    capture_groups: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {list(KINDS)}, got {self.kind!r}")
        if self.ray_altitude_range_m is not None:
            values = [float(x) for x in self.ray_altitude_range_m]
            if len(values) != 2 or not values[0] < values[1]:
                raise ValueError(f"ray_altitude_range_m: expected [top, ground] with top < ground (DRB down), got {values}")
            object.__setattr__(self, "ray_altitude_range_m", (values[0], values[1]))
        if (self.city_seed is None) != (self.city_preset is None):
            raise ValueError("city: seed and preset must be given together")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (format version 1)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "kind": self.kind,
            "geo_reference": None if self.geo_reference is None else self.geo_reference.to_dict(),
            "city": None if self.city_seed is None else {"seed": self.city_seed, "preset": self.city_preset},
            "ray_altitude_range_m": None if self.ray_altitude_range_m is None else list(self.ray_altitude_range_m),
            "depth": dict(DEPTH_DEFINITION) if self.has_depth else None,
            "lighting": {k: self.lighting[k] for k in sorted(self.lighting)},
            "capture_groups": {k: self.capture_groups[k] for k in sorted(self.capture_groups)},
        }

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "SideInfo":
        """Parse :meth:`to_dict` output; errors (:class:`DatasetError`) name ``where`` and the key."""
        if not isinstance(d, dict):
            raise DatasetError(f"{where}: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != FORMAT_NAME or d.get("version") != FORMAT_VERSION:
            raise DatasetError(f"{where}: keys 'format'/'version': expected {FORMAT_NAME!r} version {FORMAT_VERSION}, "
                               f"got {d.get('format')!r} version {d.get('version')!r}")
        try:
            geo = d.get("geo_reference")
            city = d.get("city")
            lighting = d.get("lighting") or {}
            if not isinstance(lighting, dict) or not all(isinstance(v, dict) for v in lighting.values()):
                raise ValueError("lighting: expected an object {stem: {...}}")
            groups = capture_groups(d.get("capture_groups") or {}, "capture_groups")
            if city is not None and not isinstance(city, dict):
                raise ValueError("city: expected an object {seed, preset} or null")
            return cls(
                kind=d.get("kind", "survey"),
                geo_reference=None if geo is None else GeoReference.from_dict(geo, "geo_reference"),
                city_seed=None if city is None else int(city["seed"]),
                city_preset=None if city is None else str(city["preset"]),
                ray_altitude_range_m=d.get("ray_altitude_range_m"),
                has_depth=d.get("depth") is not None,
                lighting=dict(lighting),
                capture_groups=groups,
            )
        except KeyError as e:
            raise DatasetError(f"{where}: missing key {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: {e}") from None

    def write(self, path: Path) -> None:
        """Write as indented JSON."""
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def read(cls, path: Path) -> "SideInfo":
        """Read and check ``path``."""
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(d, str(path))
