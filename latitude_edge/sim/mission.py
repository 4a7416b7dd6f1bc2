"""Waypoint missions over the seed-0 ``default`` city, and their presets.

Frames and units: waypoints are in the local NED frame at the map origin (the geo-reference
origin, on the ground plane), metres: ``north_m``, ``east_m`` and ``altitude_m`` above the
ground (NED down = ``-altitude_m``). Speeds in m/s, headings in degrees (compass: 0 = north,
90 = east). With the synthetic city's ``r_ned_drb`` (back = south) north is DRB ``-z`` and east
is DRB ``y``.

A mission starts hovering at waypoint 0 for ``start_hover_s``, then flies to each following
waypoint at that waypoint's ``speed_m_s``. ``yaw_deg = None`` points the nose along the track;
a number holds that heading on the leg (sideways or backwards flight). The vehicle model
(:mod:`.vehicle`) rounds the corners and ramps speed, altitude and yaw smoothly.

Presets stay inside the survey's altitude band (:data:`ALTITUDE_BAND_M`: the lowest and
highest survey layers of ``latitude-export synth``'s default preset, 45-85 m) and well inside
the city footprint, at least 8 m above every structure (the survey's clearance):

- ``demo``: about 3 minutes at about 5 m/s (3-7 m/s legs), climbs and descents of 8-10 m, one
  sideways leg with a held heading;
- ``ci``: about 1 minute, the same ingredients on fewer legs.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Altitudes (metres above ground) the map was surveyed in: the default survey's lowest and
#: highest layers. A flight outside it sees views the map has never seen.
ALTITUDE_BAND_M = (45.0, 85.0)
#: Speeds a mission may ask for (m/s).
SPEED_RANGE_M_S = (3.0, 8.0)


@dataclass(frozen=True)
class Waypoint:
    """A target point (local NED metres, altitude above ground) reached at ``speed_m_s``.

    ``yaw_deg``: heading held on the leg that ends here (``None``: along the track).
    """

    north_m: float
    east_m: float
    altitude_m: float
    speed_m_s: float = 5.0
    yaw_deg: float | None = None


@dataclass(frozen=True)
class Mission:
    """A named list of waypoints; the first is the start (its speed and yaw are unused)."""

    name: str
    waypoints: tuple[Waypoint, ...]
    start_hover_s: float = 3.0

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise ValueError(f"mission {self.name!r}: expected at least 2 waypoints, got {len(self.waypoints)}")
        if not self.start_hover_s >= 0:
            raise ValueError(f"mission {self.name!r}: start_hover_s must be >= 0, got {self.start_hover_s!r}")
        lo, hi = ALTITUDE_BAND_M
        vmin, vmax = SPEED_RANGE_M_S
        for i, wp in enumerate(self.waypoints):
            if not lo <= wp.altitude_m <= hi:
                raise ValueError(f"mission {self.name!r} waypoint {i}: altitude_m {wp.altitude_m!r} outside the survey band {lo:g}-{hi:g} m")
            if i and not vmin <= wp.speed_m_s <= vmax:
                raise ValueError(f"mission {self.name!r} waypoint {i}: speed_m_s {wp.speed_m_s!r} outside {vmin:g}-{vmax:g} m/s")
        for i, (a, b) in enumerate(zip(self.waypoints, self.waypoints[1:])):
            if (a.north_m, a.east_m, a.altitude_m) == (b.north_m, b.east_m, b.altitude_m):
                raise ValueError(f"mission {self.name!r}: waypoints {i} and {i + 1} coincide")


PRESETS: dict[str, Mission] = {
    "demo": Mission("demo", (
        Waypoint(-95.0, -100.0, 70.0),
        Waypoint(-95.0, 95.0, 70.0, 5.0),
        Waypoint(5.0, 110.0, 80.0, 5.0),
        Waypoint(5.0, -95.0, 80.0, 6.0, yaw_deg=0.0),
        Waypoint(100.0, -85.0, 72.0, 5.0),
        Waypoint(100.0, 90.0, 72.0, 7.0),
        Waypoint(20.0, 20.0, 76.0, 4.0),
    ), start_hover_s=4.0),
    "ci": Mission("ci", (
        Waypoint(-60.0, -40.0, 72.0),
        Waypoint(-60.0, 50.0, 72.0, 5.0),
        Waypoint(20.0, 60.0, 78.0, 6.0),
        Waypoint(20.0, -10.0, 74.0, 4.0, yaw_deg=0.0),
    ), start_hover_s=3.0),
}


def mission(name: str) -> Mission:
    """The preset ``name`` (``demo`` or ``ci``)."""
    if name not in PRESETS:
        raise ValueError(f"mission: expected one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]
