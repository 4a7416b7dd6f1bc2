"""The map frame and its relation to the autopilot's local NED / ENU frames.

Map frame: the upstream Mega-NeRF "DRB" world (x down, y right, z back). Two scalings exist:

- *metric* DRB, metres: what every public API takes and returns;
- *normalised* DRB: ``(metric - origin_drb) / pose_scale_factor``, used only inside the
  field and renderer (upstream ``coordinates.pt``).

A :class:`GeoReference` ties the map frame to the world: a WGS84 origin (latitude, longitude in
degrees, altitude in metres, at the metric map origin ``p_drb = 0``) and the fixed rotation
``R_ned_drb`` that maps DRB vectors to local NED at that origin.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

#: DRB -> NED for the synthetic city's convention: back = south, right = east, down = down.
R_NED_DRB_SOUTH_BACK = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])

#: NED -> ENU (a fixed axis swap: E = N_y, N = N_x, U = -D).
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Normalisation:
    """Upstream ``coordinates.pt``: ``normalised = (metric - origin_drb) / pose_scale_factor``.

    ``origin_drb`` is (3,) metres in DRB; ``pose_scale_factor`` is metres per normalised unit.
    """

    origin_drb: np.ndarray
    pose_scale_factor: float

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin_drb, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_drb: expected 3 finite numbers, got {self.origin_drb!r}")
        if not (np.isfinite(self.pose_scale_factor) and self.pose_scale_factor > 0):
            raise ValueError(f"pose_scale_factor: expected a positive number, got {self.pose_scale_factor!r}")
        object.__setattr__(self, "origin_drb", origin)
        object.__setattr__(self, "pose_scale_factor", float(self.pose_scale_factor))

    def points_to_normalised(self, p: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Metric DRB points (..., 3) -> normalised DRB points (..., 3)."""
        return (p - _like(self.origin_drb, p)) / self.pose_scale_factor

    def points_to_metric(self, p: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Normalised DRB points (..., 3) -> metric DRB points (..., 3)."""
        return p * self.pose_scale_factor + _like(self.origin_drb, p)

    def pose_to_normalised(self, c2w: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Metric c2w (..., 3, 4) -> normalised c2w (rotation unchanged)."""
        out = c2w.clone() if isinstance(c2w, torch.Tensor) else np.array(c2w, dtype=np.float64, copy=True)
        out[..., :3, 3] = self.points_to_normalised(c2w[..., :3, 3])
        return out

    def pose_to_metric(self, c2w: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Normalised c2w (..., 3, 4) -> metric c2w (rotation unchanged)."""
        out = c2w.clone() if isinstance(c2w, torch.Tensor) else np.array(c2w, dtype=np.float64, copy=True)
        out[..., :3, 3] = self.points_to_metric(c2w[..., :3, 3])
        return out

    def altitude_to_normalised(self, down_metric: float) -> float:
        """A metric DRB 'down' coordinate (e.g. a ray_altitude_range entry) -> normalised."""
        return (down_metric - self.origin_drb[0]) / self.pose_scale_factor

    def altitude_to_metric(self, down_normalised: float) -> float:
        """A normalised DRB 'down' coordinate -> metric (inverse of :meth:`altitude_to_normalised`)."""
        return down_normalised * self.pose_scale_factor + float(self.origin_drb[0])

    def to_dict(self) -> dict:
        """JSON-ready form (map checkpoints and the tile-pack manifest use it)."""
        return {"origin_drb": self.origin_drb.tolist(), "pose_scale_factor": self.pose_scale_factor}

    @classmethod
    def from_dict(cls, d: dict, where: str = "normalisation") -> "Normalisation":
        """Parse :meth:`to_dict` output; errors name ``where`` and the missing key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        try:
            return cls(np.asarray(d["origin_drb"], dtype=np.float64), float(d["pose_scale_factor"]))
        except KeyError as e:
            raise ValueError(f"{where}: missing key {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None


@dataclass(frozen=True)
class GeoReference:
    """WGS84 origin of the metric map frame and the rotation DRB -> local NED there.

    ``latitude_deg``/``longitude_deg`` in degrees, ``altitude_m`` metres above the WGS84
    ellipsoid (AMSL for MAVLink's SET_GPS_GLOBAL_ORIGIN), ``r_ned_drb`` (3, 3) orthonormal.
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    r_ned_drb: np.ndarray = field(default_factory=lambda: R_NED_DRB_SOUTH_BACK.copy())

    def __post_init__(self) -> None:
        r = np.asarray(self.r_ned_drb, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError(f"r_ned_drb: expected a proper 3x3 rotation, got {self.r_ned_drb!r}")
        for name, bound in (("latitude_deg", 90.0), ("longitude_deg", 180.0)):
            if not -bound <= getattr(self, name) <= bound:
                raise ValueError(f"{name}: expected degrees in [-{bound:g}, {bound:g}], got {getattr(self, name)!r}")
        if not np.isfinite(self.altitude_m):
            raise ValueError(f"altitude_m: expected a finite number of metres, got {self.altitude_m!r}")
        object.__setattr__(self, "r_ned_drb", r)

    def to_dict(self) -> dict:
        """JSON-ready form (the tile-pack manifest and the survey side file use it)."""
        return {
            "latitude_deg": self.latitude_deg,
            "longitude_deg": self.longitude_deg,
            "altitude_m": self.altitude_m,
            "r_ned_drb": self.r_ned_drb.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "geo_reference") -> "GeoReference":
        """Parse :meth:`to_dict` output; errors name ``where`` and the missing or bad key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        missing = [k for k in ("latitude_deg", "longitude_deg", "altitude_m", "r_ned_drb") if k not in d]
        if missing:
            raise ValueError(f"{where}: missing key {missing[0]!r}")
        values = {}
        for key in ("latitude_deg", "longitude_deg", "altitude_m"):
            try:
                values[key] = float(d[key])
            except (TypeError, ValueError):
                raise ValueError(f"{where}: {key}: expected a number, got {d[key]!r}") from None
        try:
            return cls(**values, r_ned_drb=np.asarray(d["r_ned_drb"], dtype=np.float64))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def read_json(cls, path: str | Path) -> "GeoReference":
        """Read a JSON file holding :meth:`to_dict` output.

        Raises ``OSError`` when the file cannot be read, ``ValueError`` naming the file when it is
        not valid JSON or a key is missing or malformed.
        """
        text = Path(path).read_text()
        try:
            document = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(document, str(path))

    def points_drb_to_ned(self, p: np.ndarray) -> np.ndarray:
        """Metric DRB points (..., 3) -> local NED metres (..., 3) at the origin."""
        return np.asarray(p) @ self.r_ned_drb.T

    def points_ned_to_drb(self, p: np.ndarray) -> np.ndarray:
        """Local NED metres (..., 3) -> metric DRB points (..., 3)."""
        return np.asarray(p) @ self.r_ned_drb

    def points_drb_to_enu(self, p: np.ndarray) -> np.ndarray:
        """Metric DRB points (..., 3) -> local ENU metres (..., 3)."""
        return self.points_drb_to_ned(p) @ R_ENU_NED.T

    def rotation_drb_to_ned(self, r_drb: np.ndarray) -> np.ndarray:
        """A rotation whose output axes are DRB (e.g. c2w's R) -> the same with NED output axes."""
        return self.r_ned_drb @ np.asarray(r_drb)


def _like(a: np.ndarray, ref: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    if isinstance(ref, torch.Tensor):
        return torch.as_tensor(a, dtype=ref.dtype, device=ref.device)
    return a
