"""The daemon's TOML configuration (``latitude-edge serve --config FILE``).

One frozen dataclass per TOML table; every key has a default except where a deployment must
choose (the geo-reference, the localiser factory). :func:`load_config` rejects unknown keys and
wrong types with a :class:`ConfigError` naming the file, the table and the key. Every key is
documented in ``deploy/latitude-edge.toml`` and ``docs/daemon.md``.

Units follow the key names: ``_m`` metres, ``_s`` seconds, ``_ms`` milliseconds, ``_deg``
degrees, ``_rad`` radians, ``_hz`` hertz. Frames: the map is metric DRB, the autopilot side is
local NED with body FRD (see :mod:`latitude_edge.frames`).
"""

from __future__ import annotations

import math
import tomllib
import typing
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .camera import PinholeCamera
from .frames import R_NED_DRB_SOUTH_BACK, GeoReference
from .links.mavlink_transport import parse_connection

#: Camera axes (x right, y up, z back) -> body FRD for a nadir camera whose image top points
#: at the nose: camera x = body right, camera y = body forward, camera z = body up.
R_BODY_CAMERA_NADIR = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))

#: The most VISION_POSITION_ESTIMATE messages per second EKF3 fuses (one per 20 ms).
MAX_POSE_RATE_HZ = 50.0

FRAME_FORMATS = ("latitude", "ros_image", "ros_compressed_image")
CLOCKS = ("unix", "monotonic")


class ConfigError(ValueError):
    """A config file that cannot be used; the message names the file, table and key."""


def _positive(where: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{where}: expected a positive number, got {value!r}")


def _choice(where: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{where}: expected one of {list(allowed)}, got {value!r}")


@dataclass(frozen=True)
class DaemonSection:
    """``[daemon]``: process-wide behaviour.

    ``clock``: the clock of frame capture stamps, of MAVLink ``usec`` and of TIMESYNC ``tc1``
    (``unix`` = CLOCK_REALTIME, which ROS stamps use; ``monotonic`` = CLOCK_MONOTONIC).
    ``watchdog_timeout_s``: heartbeats stop when the pipeline made no progress for this long.
    """

    name: str = "latitude-edge"
    log_level: str = "info"
    log_format: str = "text"
    log_rate_limit_s: float = 5.0
    status_log_period_s: float = 10.0
    clock: str = "unix"
    watchdog_timeout_s: float = 5.0
    cv2_threads: int = 1

    def __post_init__(self) -> None:
        _choice("[daemon] log_level", self.log_level, ("debug", "info", "warning", "error"))
        _choice("[daemon] log_format", self.log_format, ("text", "json"))
        _choice("[daemon] clock", self.clock, CLOCKS)
        for key in ("log_rate_limit_s", "status_log_period_s", "watchdog_timeout_s"):
            _positive(f"[daemon] {key}", getattr(self, key))
        if self.cv2_threads < 0:
            raise ValueError(f"[daemon] cv2_threads: expected >= 0 (0 = OpenCV default), got {self.cv2_threads}")


@dataclass(frozen=True)
class CameraSection:
    """``[camera]``: calibration of the raw camera image (pixels, OpenCV ``k1 k2 p1 p2``).

    Required for ROS frames, which carry no intrinsics; frames in the latitude format carry
    their own. ``width = 0`` means the table is absent.
    """

    width: int = 0
    height: int = 0
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.configured:
            try:
                self.to_camera()
            except ValueError as e:
                raise ValueError(f"[camera] {e}") from None

    @property
    def configured(self) -> bool:
        """Whether the table was given."""
        return self.width > 0

    def to_camera(self) -> PinholeCamera:
        """The calibration as a :class:`PinholeCamera`."""
        return PinholeCamera(self.width, self.height, self.fx, self.fy, self.cx, self.cy, tuple(self.distortion))


@dataclass(frozen=True)
class MountSection:
    """``[mount]``: camera-to-body extrinsics.

    ``r_body_camera`` (3x3, rows) maps camera axes (x right, y up, z back) to body FRD;
    ``t_body_camera_m`` is the camera position in body FRD, metres. ``report_point``:
    ``vehicle`` (the body origin; set VISO_POS_* / EKF2_EV_POS_* to 0) or ``camera`` (the
    camera position; set VISO_POS_* to ``t_body_camera_m``). Never both.
    """

    r_body_camera: tuple[tuple[float, ...], ...] = R_BODY_CAMERA_NADIR
    t_body_camera_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    report_point: str = "vehicle"

    def __post_init__(self) -> None:
        r = np.asarray(self.r_body_camera, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError(f"[mount] r_body_camera: expected a proper 3x3 rotation (rows), got {self.r_body_camera!r}")
        t = np.asarray(self.t_body_camera_m, dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"[mount] t_body_camera_m: expected 3 finite numbers, got {self.t_body_camera_m!r}")
        _choice("[mount] report_point", self.report_point, ("vehicle", "camera"))


@dataclass(frozen=True)
class FramesSection:
    """``[frames]``: the camera stream on Zenoh and what the daemon accepts from it.

    ``format``: ``latitude`` (our payload, :mod:`latitude_edge.links.frame_codec`),
    ``ros_image`` / ``ros_compressed_image`` (sensor_msgs CDR as zenoh-bridge-ros2dds or
    rmw_zenoh carry it). ``width``/``height``: the image size the map expects (0 = any).
    Frames older than ``max_age_ms`` or more than ``max_future_ms`` ahead of the daemon clock
    are rejected; payloads over ``max_payload_bytes`` are rejected before they are copied.
    """

    format: str = "latitude"
    key: str = "latitude/camera/frame"
    max_payload_bytes: int = 8 * 1024 * 1024
    width: int = 0
    height: int = 0
    max_age_ms: float = 500.0
    max_future_ms: float = 50.0
    require_rmw_attachment: bool = False

    def __post_init__(self) -> None:
        _choice("[frames] format", self.format, FRAME_FORMATS)
        if not self.key:
            raise ValueError("[frames] key: expected a Zenoh key expression, got ''")
        if self.max_payload_bytes <= 0:
            raise ValueError(f"[frames] max_payload_bytes: expected > 0, got {self.max_payload_bytes}")
        if self.width < 0 or self.height < 0 or (self.width == 0) != (self.height == 0):
            raise ValueError(f"[frames] width/height: expected both 0 (any) or both > 0, got {self.width}x{self.height}")
        _positive("[frames] max_age_ms", self.max_age_ms)
        if not (math.isfinite(self.max_future_ms) and self.max_future_ms >= 0):
            raise ValueError(f"[frames] max_future_ms: expected >= 0, got {self.max_future_ms}")


@dataclass(frozen=True)
class ZenohSection:
    """``[zenoh]``: the session and the keys the daemon declares.

    ``config_file``: an optional Zenoh json5 file, loaded first; ``mode``, ``listen``,
    ``connect`` and ``multicast_scouting`` are applied on top of it.
    """

    config_file: str = ""
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    pose_key: str = "latitude/pose"
    status_key: str = "latitude/status"
    liveliness_key: str = "latitude/alive"

    def __post_init__(self) -> None:
        _choice("[zenoh] mode", self.mode, ("peer", "client"))
        for key in ("pose_key", "status_key", "liveliness_key"):
            if not getattr(self, key):
                raise ValueError(f"[zenoh] {key}: expected a Zenoh key expression, got ''")


@dataclass(frozen=True)
class MavlinkSection:
    """``[mavlink]``: the autopilot link (MAVLink 2 only).

    ``connection``: ``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``tcp:HOST:PORT`` or
    ``serial:DEVICE[:BAUD]`` (``baud`` otherwise). Our ids are ``source_system`` (the
    autopilot's sysid) / ``source_component`` (197, VISUAL_INERTIAL_ODOMETRY); the autopilot is
    ``target_system`` / ``target_component``. Poses older than ``max_pose_age_ms`` at send time
    are dropped; covariance diagonals are floored at ``position_sigma_floor_m`` and
    ``angle_sigma_floor_rad`` squared.
    """

    enabled: bool = True
    connection: str = "udpout:127.0.0.1:14550"
    baud: int = 921600
    source_system: int = 1
    source_component: int = 197
    target_system: int = 1
    target_component: int = 1
    max_rate_hz: float = 30.0
    link_timeout_s: float = 3.0
    send_origin: bool = True
    answer_timesync: bool = True
    max_pose_age_ms: float = 400.0
    position_sigma_floor_m: float = 0.05
    angle_sigma_floor_rad: float = 0.005

    def __post_init__(self) -> None:
        if not (0 < self.max_rate_hz <= MAX_POSE_RATE_HZ):
            raise ValueError(f"[mavlink] max_rate_hz: expected 0 < rate <= {MAX_POSE_RATE_HZ:g} (EKF3 fuses one pose per 20 ms), got {self.max_rate_hz}")
        if not 1 <= self.source_system <= 254:
            raise ValueError(f"[mavlink] source_system: expected 1..254 (255 is the GCS id), got {self.source_system}")
        if not 2 <= self.source_component <= 255:
            raise ValueError(f"[mavlink] source_component: expected 2..255 (0 is broadcast, 1 the autopilot), got {self.source_component}")
        if not 1 <= self.target_system <= 255 or not 0 <= self.target_component <= 255:
            raise ValueError(f"[mavlink] target_system/target_component: out of range ({self.target_system}, {self.target_component})")
        if self.baud <= 0:
            raise ValueError(f"[mavlink] baud: expected > 0, got {self.baud}")
        for key in ("link_timeout_s", "max_pose_age_ms", "position_sigma_floor_m", "angle_sigma_floor_rad"):
            _positive(f"[mavlink] {key}", getattr(self, key))
        if self.enabled:
            parse_connection(self.connection, self.baud)


@dataclass(frozen=True)
class GateSection:
    """``[gate]``: the quality gate and the state machine.

    A result passes when its photometric residual is at most ``max_residual``, it agrees with
    the regressor prior (``max_prior_position_m``, ``max_prior_angle_deg``) and, for a track
    result while tracking, with the motion bound ``motion_slack_m + max_speed_m_s * dt`` (and the
    angular analogue); a global fix skips the motion bound (it is a re-acquisition), and one
    beyond it increments ``reset_counter``. ``lost_after`` consecutive failures, or no result
    from the localiser for ``frame_timeout_s``, make the daemon LOST.
    ``bounds_min_drb_m``/``bounds_max_drb_m``: optional map box (metric DRB), empty = none.
    """

    max_residual: float = 0.02
    max_prior_position_m: float = 30.0
    max_prior_angle_deg: float = 20.0
    max_speed_m_s: float = 20.0
    max_angular_rate_deg_s: float = 180.0
    motion_slack_m: float = 2.0
    motion_slack_deg: float = 5.0
    lost_after: int = 5
    frame_timeout_s: float = 1.0
    bounds_min_drb_m: tuple[float, ...] = ()
    bounds_max_drb_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for key in ("max_residual", "max_prior_position_m", "max_prior_angle_deg", "max_speed_m_s",
                    "max_angular_rate_deg_s", "motion_slack_m", "motion_slack_deg", "frame_timeout_s"):
            _positive(f"[gate] {key}", getattr(self, key))
        if self.lost_after < 1:
            raise ValueError(f"[gate] lost_after: expected >= 1, got {self.lost_after}")
        lo, hi = self.bounds_min_drb_m, self.bounds_max_drb_m
        if (len(lo), len(hi)) not in ((0, 0), (3, 3)) or any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(f"[gate] bounds_min_drb_m/bounds_max_drb_m: expected both empty or 3 numbers each with min < max, got {list(lo)}, {list(hi)}")


@dataclass(frozen=True)
class GeoReferenceSection:
    """``[geo_reference]``: WGS84 origin of the metric map frame and ``r_ned_drb`` (3x3 rows).

    Sent to the autopilot as SET_GPS_GLOBAL_ORIGIN; local NED positions are relative to it.
    ``altitude_m`` is metres AMSL. Required (``latitude_deg``/``longitude_deg`` have no default).
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0
    r_ned_drb: tuple[tuple[float, ...], ...] = tuple(tuple(r) for r in R_NED_DRB_SOUTH_BACK.tolist())

    def __post_init__(self) -> None:
        try:
            self.to_geo_reference()
        except ValueError as e:
            raise ValueError(f"[geo_reference] {e}") from None

    def to_geo_reference(self) -> GeoReference:
        """As :class:`latitude_edge.frames.GeoReference`."""
        return GeoReference(self.latitude_deg, self.longitude_deg, self.altitude_m, np.asarray(self.r_ned_drb, dtype=np.float64))


@dataclass(frozen=True)
class LocaliserSection:
    """``[localiser]``: ``factory = "package.module:function"``, called as
    ``function(config: DaemonConfig) -> Localiser``; ``[localiser.options]`` is passed through
    untouched for the pipeline to read.
    """

    factory: str
    options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        module, _, attr = self.factory.partition(":")
        if not module or not attr:
            raise ValueError(f"[localiser] factory: expected 'package.module:function', got {self.factory!r}")


@dataclass(frozen=True)
class DaemonConfig:
    """The whole file: one attribute per table; ``source`` is the path it was read from."""

    geo_reference: GeoReferenceSection
    localiser: LocaliserSection
    daemon: DaemonSection = field(default_factory=DaemonSection)
    camera: CameraSection = field(default_factory=CameraSection)
    mount: MountSection = field(default_factory=MountSection)
    frames: FramesSection = field(default_factory=FramesSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    mavlink: MavlinkSection = field(default_factory=MavlinkSection)
    gate: GateSection = field(default_factory=GateSection)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        if self.frames.format != "latitude":
            if not self.camera.configured:
                raise ValueError(f"[camera]: required when [frames] format = {self.frames.format!r} (ROS images carry no intrinsics)")
            size, want = (self.camera.width, self.camera.height), (self.frames.width, self.frames.height)
            if self.frames.width and size != want:
                raise ValueError(f"[camera] width/height {size} differ from [frames] width/height {want}")


def load_config(path: str | Path) -> DaemonConfig:
    """Read and validate a daemon TOML file; raises :class:`ConfigError` naming file and key."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    return config_from_dict(data, str(path))


def config_from_dict(data: dict[str, Any], source: str = "<memory>") -> DaemonConfig:
    """Build a :class:`DaemonConfig` from parsed TOML tables (``source`` names it in errors)."""
    data = dict(data)
    if "source" in data:
        raise ConfigError(f"{source}: unknown table or key 'source'")
    data["source"] = source
    try:
        return _build(DaemonConfig, data, "")
    except ValueError as e:
        raise ConfigError(f"{source}: {e}") from None


def _build(cls: type, table: Any, where: str):
    """Instantiate dataclass ``cls`` from a TOML table, checking keys and value types."""
    if not isinstance(table, dict):
        raise ValueError(f"{where or 'top level'}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"{where or 'top level'}: unknown key(s) {unknown}")
    missing = [n for n, f in known.items() if n not in table and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise ValueError(f"{where or 'top level'}: missing key(s) {missing}")
    kwargs = {}
    for name, value in table.items():
        key = f"[{name}]" if not where else f"{where} {name}"
        kwargs[name] = _coerce(value, hints[name], key)
    return cls(**kwargs)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against annotation ``tp`` (int, float, bool, str, dict, tuples, dataclasses)."""
    if is_dataclass(tp):
        return _build(tp, value, where)
    origin = typing.get_origin(tp)
    if origin is tuple:
        (item_tp, _) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ValueError(f"{where}: expected an array, got {value!r}")
        return tuple(_coerce(v, item_tp, where) for v in value)
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported annotation {tp!r}")
