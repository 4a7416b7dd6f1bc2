"""Flight planning over the synthetic city: survey (map-building) and test flights.

Frames and units: metric DRB map frame (x down, y right = east, z back = south; ground at
x = 0, so a camera at altitude a has x = -a), metres and radians unless a name says ``_deg``.
Altitudes are above the ground plane; a camera whose layer altitude leaves less than
``CLEARANCE_M`` above the buildings within ``CLEARANCE_RADIUS_M`` climbs to that clearance.
Poses are c2w (3, 4) ``[R | t]`` with camera axes (right, up, back), looking along -z.
Headings are compass bearings (0 = north = -z, pi/2 = east = +y); tilt is the angle of the
optical axis off nadir.

The survey flies serpentine ("lawnmower") lines at several altitude layers, crossing the
line direction between layers, with nadir and oblique cameras of random heading and small
roll/pitch jitter. A test flight flies other lines (diagonal, at altitudes between the survey
layers) with the camera heading along the track and test-kind lighting. A video is a stretch of
a simulated mission (:mod:`latitude_edge.sim.mission`, flown by
:func:`latitude_edge.sim.vehicle.fly`) filmed at a fixed rate through the vehicle's camera
mount. Everything is deterministic from the seed (or the mission).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.config import MountSection
from latitude_edge.dataset.layout import SIZE_DIVISOR
from latitude_edge.frames import GeoReference
from latitude_edge.geometry import so3_exp
from latitude_edge.sim.camera_publisher import camera_c2w
from latitude_edge.sim.city import City
from latitude_edge.sim.lighting import Lighting
from latitude_edge.sim.mission import mission
from latitude_edge.sim.vehicle import fly

#: Horizontal clearance between the outermost flight lines and the city's edge (fraction).
EDGE_MARGIN = 0.12
#: Least height of a camera above any structure within ``CLEARANCE_RADIUS_M`` (metres).
CLEARANCE_M = 8.0
CLEARANCE_RADIUS_M = 6.0
#: Roll/pitch jitter: standard deviation and clip (radians).
JITTER_SIGMA = math.radians(1.5)
JITTER_CLIP = math.radians(4.0)
#: Position jitter (metres, per axis).
POSITION_SIGMA_M = 1.0
#: A video's default start: this long after the mission's start hover ends (the demo mission
#: cruises at 5 m/s on its first straight leg by then), seconds.
VIDEO_LEAD_S = 8.0


@dataclass(frozen=True)
class FlightPreset:
    """Image size and flight pattern of one preset.

    ``altitudes_m``: survey layers above ground; ``lines`` x ``shots_per_line`` images per
    layer; every image at ``hfov_deg`` horizontal field of view with the principal point at
    the centre; ``nadir_fraction`` of survey images look straight down, the rest are oblique
    with tilt in ``oblique_tilt_deg``. ``val_count`` survey images (spread along the flight)
    go to val. The test flight: ``test_altitudes_m`` layers of ``test_lines`` x
    ``test_shots_per_line`` images with tilt in ``test_tilt_deg``.
    """

    name: str
    width: int
    height: int
    hfov_deg: float
    altitudes_m: tuple[float, ...]
    lines: int
    shots_per_line: int
    val_count: int
    nadir_fraction: float
    oblique_tilt_deg: tuple[float, float]
    test_altitudes_m: tuple[float, ...]
    test_lines: int
    test_shots_per_line: int
    test_tilt_deg: tuple[float, float]

    def __post_init__(self) -> None:
        if self.width % SIZE_DIVISOR or self.height % SIZE_DIVISOR:
            raise ValueError(f"preset {self.name}: image size {self.width}x{self.height} must be divisible by {SIZE_DIVISOR}")
        if not 0 < self.val_count < self.survey_count:
            raise ValueError(f"preset {self.name}: val_count must be in 1..{self.survey_count - 1}")

    @property
    def survey_count(self) -> int:
        """Images in a survey (train + val)."""
        return len(self.altitudes_m) * self.lines * self.shots_per_line

    @property
    def test_count(self) -> int:
        """Images in a test flight."""
        return len(self.test_altitudes_m) * self.test_lines * self.test_shots_per_line

    def camera(self) -> PinholeCamera:
        """The undistorted pinhole camera of every image (square pixels, centred principal point)."""
        f = self.width / 2 / math.tan(math.radians(self.hfov_deg) / 2)
        return PinholeCamera(self.width, self.height, f, f, self.width / 2, self.height / 2)


PRESETS: dict[str, FlightPreset] = {
    # 3 x 6 x 18 = 324 images: 300 train + 24 val at 480x240 (the paper's regressor size).
    "default": FlightPreset("default", 480, 240, 70.0, (45.0, 65.0, 85.0), 6, 18, 24, 0.4, (30.0, 45.0),
                            (55.0, 75.0), 3, 8, (0.0, 40.0)),
    # 2 x 4 x 6 = 48 images: 42 train + 6 val at 160x80, for tests (layers clear the ~50 m towers).
    "small": FlightPreset("small", 160, 80, 70.0, (60.0, 85.0), 4, 6, 6, 0.4, (30.0, 45.0),
                          (72.0,), 2, 4, (0.0, 40.0)),
}


@dataclass(frozen=True, eq=False)
class Shot:
    """One planned image: file ``name`` (stem), ``split``, metric DRB ``c2w`` (3, 4),
    ``lighting``, ``tilt_deg`` off nadir, a descriptive ``original_name`` and the
    ``capture_group`` it was taken in (the flight line, which shares one lighting; ``None``
    for a video)."""

    name: str
    split: str
    c2w: np.ndarray
    lighting: Lighting
    tilt_deg: float
    original_name: str
    capture_group: str | None = None


@dataclass(frozen=True)
class VideoSpec:
    """A video of mission preset ``mission``: ``duration_s`` seconds from flight time
    ``start_s`` (seconds since the start of the mission's initial hover; ``None``: the hover's
    end + :data:`VIDEO_LEAD_S`) at ``rate_hz`` frames per second."""

    mission: str = "demo"
    start_s: float | None = None
    duration_s: float = 15.0
    rate_hz: float = 10.0


def tilt_deg(c2w: np.ndarray) -> float:
    """Angle (deg) of the optical axis (-z of the camera) of a DRB c2w (3, 4) off the down axis."""
    return math.degrees(math.acos(float(np.clip(-c2w[0, 2], -1.0, 1.0))))


def camera_rotation(heading: float, tilt: float) -> np.ndarray:
    """c2w rotation (3, 3) in DRB of a camera looking ``tilt`` off nadir toward compass
    ``heading`` (radians), image top toward the heading (for nadir: the heading is "up")."""
    h = np.array([0.0, math.sin(heading), -math.cos(heading)])
    down = np.array([1.0, 0.0, 0.0])
    view = math.cos(tilt) * down + math.sin(tilt) * h
    up = -math.sin(tilt) * down + math.cos(tilt) * h
    right = np.cross(view, up)
    return np.stack([right, up, -view], axis=1)


def altitude_range_m(max_height_m: float) -> tuple[float, float]:
    """Suggested ``ray_altitude_range`` (metric DRB down ``[top, ground]``): 5 m above the
    tallest building to 2 m below the ground plane x = 0."""
    return (-(float(max_height_m) + 5.0), 2.0)


def plan_survey(city: City, preset: FlightPreset, seed: int) -> list[Shot]:
    """Survey over ``city`` (footprint y, z in [-extent_m, extent_m]).

    Layer k flies ``preset.lines`` serpentine lines along z (k even) or y (k odd); each image
    is nadir (random yaw) or oblique (random heading, turned by a multiple of 90 deg where its
    ground target would fall outside the city). Lighting ("survey" kind) is sampled per line. Every
    ``~N / val_count``-th image goes to val.
    """
    rng = np.random.default_rng([seed, 1])
    tracks = [(alt, k * math.pi / 2) for k, alt in enumerate(preset.altitudes_m)]
    n = preset.survey_count
    val = set(np.round(np.linspace(0, n - 1, preset.val_count + 2)[1:-1]).astype(int).tolist())
    shots = []
    for i, (alt, line, k, pos, _) in enumerate(_lawnmower(city.extent_m, tracks, preset.lines, preset.shots_per_line)):
        if k == 0:
            lighting = Lighting.sample(rng, "survey")
        if rng.random() < preset.nadir_fraction:
            tilt, heading, mode = 0.0, rng.uniform(0, 2 * math.pi), "nadir"
        else:
            tilt, mode = math.radians(rng.uniform(*preset.oblique_tilt_deg)), "oblique"
            heading = _toward_city(pos, alt, tilt, rng.uniform(0, 2 * math.pi), city.extent_m)
        group = _line_group(alt, line)
        shots.append(Shot(f"{i:06d}", "val" if i in val else "train", _pose(rng, pos, alt, heading, tilt), lighting,
                          math.degrees(tilt), f"survey_{group}_shot{k:03d}_{mode}.png", group))
    return _lifted(city, shots)


def plan_test_flight(city: City, preset: FlightPreset, seed: int) -> list[Shot]:
    """A test flight (split ``test``) that the survey did not fly: diagonal serpentine lines
    (about 30-60 deg to the survey's) at ``preset.test_altitudes_m``, camera heading along the
    track (+-20 deg; turned where it would look out of the city), tilt uniform in
    ``preset.test_tilt_deg``, "test"-kind lighting per line."""
    rng = np.random.default_rng([seed, 2])
    tracks = [(alt, rng.uniform(math.radians(30), math.radians(60)) + k * math.pi / 2) for k, alt in enumerate(preset.test_altitudes_m)]
    shots = []
    for i, (alt, line, k, pos, travel) in enumerate(_lawnmower(city.extent_m, tracks, preset.test_lines, preset.test_shots_per_line)):
        if k == 0:
            lighting = Lighting.sample(rng, "test")
        tilt = math.radians(rng.uniform(*preset.test_tilt_deg))
        heading = _toward_city(pos, alt, tilt, travel + math.radians(rng.normal(0.0, 20.0)), city.extent_m)
        group = _line_group(alt, line)
        shots.append(Shot(f"{i:06d}", "test", _pose(rng, pos, alt, heading, tilt), lighting, math.degrees(tilt),
                          f"test_{group}_shot{k:03d}.png", group))
    return _lifted(city, shots)


def plan_video(spec: VideoSpec, mount: MountSection, geo: GeoReference, lighting: Lighting) -> list[Shot]:
    """Consecutive frames (split ``test``) of the vehicle flying ``spec.mission``: frame ``k``
    at flight time ``start_s + k / rate_hz`` (``round(duration_s * rate_hz)`` frames, at least
    2), its c2w the camera of ``mount`` on the vehicle's true state
    (:func:`latitude_edge.sim.camera_publisher.camera_c2w`, NED -> DRB by ``geo``), all under
    ``lighting``. ``original_name`` records the mission and the frame's flight time (ms).
    Raises ``ValueError`` naming the field when the stretch does not fit the mission."""
    try:
        trajectory = fly(mission(spec.mission))
    except ValueError as e:
        raise ValueError(f"video mission: {e}") from None
    start_s = trajectory.flight_start_us * 1e-6 + VIDEO_LEAD_S if spec.start_s is None else float(spec.start_s)
    count = round(spec.duration_s * spec.rate_hz) if spec.rate_hz > 0 else 0
    end_s = trajectory.duration_us * 1e-6
    if not (math.isfinite(start_s) and start_s >= 0):
        raise ValueError(f"video start_s: expected seconds >= 0, got {spec.start_s!r}")
    if not (0 < spec.rate_hz <= 1000 and count >= 2):
        raise ValueError(f"video rate_hz / duration_s: expected a positive rate and at least 2 frames, got "
                         f"{spec.rate_hz!r} Hz for {spec.duration_s!r} s")
    t_us = np.round((start_s + np.arange(count) / spec.rate_hz) * 1e6).astype(np.int64)
    if t_us[-1] > trajectory.duration_us:
        raise ValueError(f"video start_s + duration_s: the stretch {start_s:g}-{t_us[-1] * 1e-6:g} s runs past the end "
                         f"of mission {spec.mission!r} ({end_s:g} s)")
    states = trajectory.sample(t_us)
    shots = []
    for k, (t, p, r) in enumerate(zip(t_us, states["position_ned_m"], states["r_ned_body"])):
        c2w = camera_c2w(p, r, mount, geo)
        shots.append(Shot(f"{k:06d}", "test", c2w, lighting, tilt_deg(c2w), f"video_{spec.mission}_t{t // 1000:07d}ms.png"))
    return shots


def ground_reach_m(shots: list[Shot], camera: PinholeCamera) -> float:
    """Longest distance (metres) from a camera to the ground plane x = 0 along any of its image
    corner rays (an upper bound of every pixel's depth below the horizon: structures only
    shorten rays); rays at or above the horizon are ignored."""
    corners = torch.tensor([[0.0, 0.0], [camera.width, 0.0], [0.0, camera.height], [camera.width, camera.height]],
                           dtype=torch.float64)
    reach = 0.0
    for s in shots:
        o, d = camera.rays(torch.tensor(s.c2w), corners)
        down = d[:, 0] > 1e-3
        if down.any():
            reach = max(reach, float((-o[down, 0] / d[down, 0]).max()))
    return reach


def _lawnmower(extent_m: float, tracks: list[tuple[float, float]], lines: int, shots: int):
    """Yield ``(altitude, line, shot, (y, z), travel heading)`` for serpentine lines.

    Each track ``(altitude, angle)`` covers the largest square at ``angle`` (compass bearing of
    the lines) that fits inside the footprint shrunk by ``EDGE_MARGIN``; consecutive lines run
    in opposite directions.
    """
    reach = extent_m * (1 - EDGE_MARGIN)
    for alt, angle in tracks:
        half = reach / (abs(math.cos(angle)) + abs(math.sin(angle)))
        along = np.array([math.sin(angle), -math.cos(angle)])  # (y, z) of the bearing
        across = np.array([along[1], -along[0]])
        for j, offset in enumerate(np.linspace(-half, half, lines)):
            sign = 1.0 if j % 2 == 0 else -1.0
            for k, s in enumerate(np.linspace(-half, half, shots)):
                yield alt, j, k, offset * across + sign * s * along, angle if sign > 0 else angle + math.pi


def _toward_city(pos: np.ndarray, alt: float, tilt: float, heading: float, extent_m: float) -> float:
    """``heading`` turned by the first of 0, 180, 90, 270 deg that makes the optical axis meet
    the ground inside the city; if none does, the one whose ground point is nearest to it."""
    turns = [heading + k * math.pi / 2 for k in (0, 2, 1, 3)]
    reach = alt * math.tan(tilt)
    off = [float(np.abs(pos + reach * np.array([math.sin(h), -math.cos(h)])).max()) for h in turns]
    inside = [h for h, o in zip(turns, off) if o <= extent_m]
    return inside[0] if inside else turns[int(np.argmin(off))]


def _pose(rng: np.random.Generator, pos: np.ndarray, alt: float, heading: float, tilt: float) -> np.ndarray:
    """c2w (3, 4) near ``pos`` (y, z) and ``alt`` with position and roll/pitch jitter."""
    w = np.clip(rng.normal(0.0, JITTER_SIGMA, 2), -JITTER_CLIP, JITTER_CLIP)
    jitter = so3_exp(torch.tensor([0.0, w[0], w[1]], dtype=torch.float64)).numpy()  # about horizontal world axes
    t = np.array([-alt, pos[0], pos[1]]) + rng.normal(0.0, POSITION_SIGMA_M, 3)
    return np.concatenate([jitter @ camera_rotation(heading, tilt), t[:, None]], axis=1)


def _line_group(altitude_m: float, line: int) -> str:
    """Capture-group name of flight line ``line`` of the layer at ``altitude_m``."""
    return f"alt{altitude_m:03.0f}_line{line:02d}"


def _lifted(city: City, shots: list[Shot]) -> list[Shot]:
    """``shots`` with each camera raised to ``CLEARANCE_M`` above the highest structure within
    ``CLEARANCE_RADIUS_M`` (a 5 x 5 grid of height samples) where it is lower."""
    ring = np.linspace(-CLEARANCE_RADIUS_M, CLEARANCE_RADIUS_M, 5)
    t = np.stack([s.c2w[:, 3] for s in shots])
    below = city.height_at(t[:, 1, None, None] + ring[:, None], t[:, 2, None, None] + ring[None, :]).max(axis=(1, 2))
    out = []
    for shot, floor in zip(shots, below):
        c2w = shot.c2w.copy()
        c2w[0, 3] = min(c2w[0, 3], -(floor + CLEARANCE_M))
        out.append(dataclasses.replace(shot, c2w=c2w))
    return out
