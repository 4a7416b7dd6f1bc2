"""What a Mega-NeRF map is, apart from its weights: frames, sampling, cell layout, architectures.

A :class:`MapDescription` is written into map checkpoints (``model.json``) and is rebuilt from
tile-pack manifests. Coordinates follow :mod:`latitude_edge.frames`: the layout and sampling are
in *normalised* DRB units, ``normalisation`` converts to metric DRB, ``geo`` (optional) ties
metric DRB to local NED / WGS84.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from ..frames import GeoReference, Normalisation
from ..nerf.config import CellLayout, FieldConfig, SamplingConfig

_KEYS = ("normalisation", "geo_reference", "sampling", "layout", "fields", "appearance_names")


@dataclass(frozen=True)
class MapDescription:
    """Everything needed to rebuild and render a map except the cell weights.

    ``fields[i]`` is the architecture of cell ``i`` (centroid ``layout.centroids[i]``);
    ``appearance_names[k]`` names appearance-embedding row ``k``, so every cell's
    ``appearance_count`` equals ``len(appearance_names)``. Without ``appearance_groups`` a row is
    one image (upstream: the name-sorted union of train and val image stems); with it (training
    image stem -> capture group) a row is one capture group, and ``appearance_names`` are the
    sorted group names.
    """

    normalisation: Normalisation
    geo: GeoReference | None
    sampling: SamplingConfig
    layout: CellLayout
    fields: list[FieldConfig] = field(default_factory=list)
    appearance_names: list[str] = field(default_factory=list)
    appearance_groups: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "fields", list(self.fields))
        object.__setattr__(self, "appearance_names", list(self.appearance_names))
        object.__setattr__(self, "appearance_groups", dict(self.appearance_groups))
        if len(self.fields) != self.layout.cell_count:
            raise ValueError(f"fields: expected one field config per cell ({self.layout.cell_count}), got {len(self.fields)}")
        if not all(isinstance(n, str) for n in self.appearance_names):
            raise ValueError("appearance_names: expected a list of strings")
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in self.appearance_groups.items()):
            raise ValueError("appearance_groups: expected an object {image stem: group name}")
        if self.appearance_groups and sorted(set(self.appearance_groups.values())) != self.appearance_names:
            raise ValueError(f"appearance_groups: its {len(set(self.appearance_groups.values()))} groups are not the "
                             f"{len(self.appearance_names)} sorted appearance_names")
        for i, f in enumerate(self.fields):
            if f.appearance_count != len(self.appearance_names):
                raise ValueError(
                    f"fields[{i}].appearance_count: {f.appearance_count} does not match the {len(self.appearance_names)} appearance_names"
                )

    @property
    def cell_count(self) -> int:
        """Number of cells C."""
        return self.layout.cell_count

    def subset(self, cells: Sequence[int]) -> "MapDescription":
        """The same map restricted to ``cells`` (global indices, kept in the given order).

        Local cell ``k`` of the result is global cell ``cells[k]``. The layout becomes a
        ``(1, len(cells))`` grid of the selected centroids with the same boundary margin and
        ``cluster_2d``, so routing among those cells is unchanged.
        """
        ids = [int(c) for c in cells]
        if not ids or len(set(ids)) != len(ids) or not all(0 <= c < self.cell_count for c in ids):
            raise ValueError(f"cells: expected distinct indices in 0..{self.cell_count - 1}, got {list(cells)}")
        layout = CellLayout(self.layout.centroids[ids], (1, len(ids)), self.layout.boundary_margin, self.layout.cluster_2d)
        return MapDescription(self.normalisation, self.geo, self.sampling, layout, [self.fields[c] for c in ids],
                              self.appearance_names, self.appearance_groups)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "normalisation": self.normalisation.to_dict(),
            "geo_reference": None if self.geo is None else self.geo.to_dict(),
            "sampling": self.sampling.to_dict(),
            "layout": self.layout.to_dict(),
            "fields": [f.to_dict() for f in self.fields],
            "appearance_names": list(self.appearance_names),
            "appearance_groups": {k: self.appearance_groups[k] for k in sorted(self.appearance_groups)},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "map") -> "MapDescription":
        """Inverse of :meth:`to_dict` (``appearance_groups`` may be absent: one row per image);
        raises ``ValueError`` naming ``where`` and the bad key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        missing = [k for k in _KEYS if k not in d]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        if not isinstance(d["fields"], list):
            raise ValueError(f"{where}.fields: expected a list of field configs")
        if not isinstance(d["appearance_names"], list):
            raise ValueError(f"{where}.appearance_names: expected a list of strings")
        groups = d.get("appearance_groups", {})
        if not isinstance(groups, dict):
            raise ValueError(f"{where}.appearance_groups: expected an object {{image stem: group name}}")
        geo = d["geo_reference"]
        try:
            return cls(
                Normalisation.from_dict(d["normalisation"], f"{where}.normalisation"),
                None if geo is None else GeoReference.from_dict(geo, f"{where}.geo_reference"),
                SamplingConfig.from_dict(d["sampling"], f"{where}.sampling"),
                CellLayout.from_dict(d["layout"], f"{where}.layout"),
                [FieldConfig.from_dict(f, f"{where}.fields[{i}]") for i, f in enumerate(d["fields"])],
                d["appearance_names"],
                groups,
            )
        except (TypeError, ValueError) as e:
            message = str(e)
            raise ValueError(message if message.startswith(where) else f"{where}: {message}") from None
