"""The ``[localiser.options]`` table of the daemon config, validated.

Every key, its default and its unit (see also ``deploy/latitude-edge.toml`` and ``docs/daemon.md``):

- ``map`` (required): the tile-pack directory; ``regressor`` (required): the pose-prior ONNX
  file. Relative paths resolve from the directory of the config file.
- ``tile_cache_mb`` (512.0): memory budget of the tile cache, MiB of tensor bytes.
- ``prior_threads`` (1): onnxruntime intra-op threads; ``torch_threads`` (1): torch intra-op
  threads (process-wide, and the render process's). On two cores keep both at 1: the prior and
  the refinement run one after the other on the daemon thread, and keyframes render in the
  render process while the daemon thread tracks (numpy).
- ``prior_uncertainty_m`` (30.0): metres added to the camera footprint radius when choosing
  tiles around a prior; ``max_footprint_m`` (400.0): cap of the footprint radius (rays near
  the horizon never meet the ground).
- ``refine_preset`` (``"edge"``) and the table ``[localiser.options.refine]``: overrides of
  :class:`~latitude_edge.refine.RefineConfig` (e.g. ``steps``, ``rays_per_step``, ``appearance``).
- ``[localiser.options.tracker]`` (with ``[...tracker.keyframe]`` and ``[...tracker.align]``):
  overrides of :class:`~latitude_edge.tracking.TrackerConfig`, :class:`~latitude_edge.tracking.KeyframeConfig`
  and :class:`~latitude_edge.tracking.AlignConfig`; the ``renew_*`` keys are the keyframe
  renewal thresholds. Keyframes are always renewed on the worker thread. ``keyframe.precision``
  may also be ``"auto"`` (bfloat16 where the CPU has it natively, else float32); an explicit
  ``"bfloat16"`` on a CPU without it is refused (:mod:`latitude_edge.nerf.precision`).
- ``failures_before_relocalise`` (2): consecutive tracking failures after which the track is
  relocked (below) or dropped, and the next frame gets a global fix.
- ``relock_attempts`` (2): after such a streak, how many times in a row the next frame is
  relocated from the last verified pose carried by the autopilot's delta odometry (a keyframe
  rendered there, a grid of starts: the catch-up), one frame each, before the track is
  dropped; 0 drops it at once. A relock needs a verified pose and the odometry.
- ``keyframe_appearance`` (``"refined"``): the appearance keyframes are rendered with, the one
  the global fix found, or an integer embedding row.
- ``keyframe_render_budget_ms`` (0: off): each keyframe render gets as many patches as fit this
  wall-clock budget at the recent cost per patch (:mod:`.render_budget`), at least
  ``keyframe_min_patches`` (16) and at most ``tracker.keyframe.patches``.
- ``keyframe_samples`` (``[]``): ``[coarse, fine]`` samples per keyframe ray; empty = those of
  the refinement. ``keyframe_chunk_rays`` (256): rays per render call between cancellation checks.
- ``keyframe_render_process`` (true): render keyframe renewals in a separate process
  (:mod:`.render_process`, with its own tile cache of ``tile_cache_mb``) instead of on the worker
  thread, which shares the interpreter lock with the daemon thread's tracking (one alignment
  took twice as long while a render ran on a thread).
- ``[localiser.options.smoothing]``: :class:`~latitude_edge.tracking.smoothing.SmoothingConfig`,
  the causal smoothing of the sent positions with the autopilot's increments
  (``time_constant_s``, 0 = off, the default; ``max_gap_s``, ``max_innovation_m``).
- ``[localiser.options.trace]`` (absent): ``path``, a file the per-frame trace is appended to
  (:mod:`.trace`; relative to the config's directory; its directory must exist), and ``max_mb``
  (256): writing stops there.
- ``use_autopilot`` (true): feed the autopilot's ATTITUDE / LOCAL_POSITION_NED into the motion model.
- ``anchor_max_age_s`` (120.0): how long after a track was dropped its last verified pose, carried
  by the autopilot's delta odometry, is the next global fix's start instead of the regressor.
- ``[localiser.options.launch]`` (absent): where the vehicle starts, ``position_ned_m`` (north,
  east, down metres in the local NED frame at the map origin) and ``yaw_deg`` (heading, level
  attitude): the start of the process's first global fix instead of the regressor (a launch
  pad's surveyed position, as GPS-denied operations start from). Once a fix was made it is
  never used again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..nerf.precision import require_native
from ..refine import PRESETS, RefineConfig, preset
from ..tracking import AlignConfig, KeyframeConfig, TrackerConfig
from ..tracking.smoothing import SmoothingConfig

WHERE = "[localiser.options]"
APPEARANCE_REFINED = "refined"
_MIB = 1024 * 1024


@dataclass(frozen=True)
class PipelineOptions:
    """The validated options (see the module docstring); paths are absolute."""

    map_dir: Path
    regressor: Path
    tile_cache_bytes: int = 512 * _MIB
    prior_threads: int = 1
    torch_threads: int = 1
    prior_uncertainty_m: float = 30.0
    max_footprint_m: float = 400.0
    refine: RefineConfig = dataclasses.field(default_factory=lambda: preset("edge"))
    tracker: TrackerConfig = dataclasses.field(default_factory=lambda: TrackerConfig(renew_inline=False))
    failures_before_relocalise: int = 2
    relock_attempts: int = 2
    keyframe_appearance: str | int = APPEARANCE_REFINED
    keyframe_samples: tuple[int, int] | None = None
    keyframe_chunk_rays: int = 256
    keyframe_render_process: bool = True
    keyframe_render_budget_ms: float = 0.0
    keyframe_min_patches: int = 16
    use_autopilot: bool = True
    anchor_max_age_s: float = 120.0
    launch: tuple[tuple[float, float, float], float] | None = None
    smoothing: SmoothingConfig = SmoothingConfig()
    trace: tuple[Path, float] | None = None


_SCALARS = {  # key -> (kind, check, expectation)
    "tile_cache_mb": (float, lambda v: math.isfinite(v) and v > 0, "a positive number of MiB"),
    "prior_threads": (int, lambda v: v >= 1, "an integer >= 1"),
    "torch_threads": (int, lambda v: v >= 1, "an integer >= 1"),
    "prior_uncertainty_m": (float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number of metres"),
    "max_footprint_m": (float, lambda v: math.isfinite(v) and v > 0, "a positive number of metres"),
    "failures_before_relocalise": (int, lambda v: v >= 1, "an integer >= 1"),
    "relock_attempts": (int, lambda v: v >= 0, "an integer >= 0"),
    "keyframe_chunk_rays": (int, lambda v: v >= 1, "an integer >= 1"),
    "keyframe_render_process": (bool, lambda v: True, "true or false"),
    "keyframe_render_budget_ms": (float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number of ms (0: off)"),
    "keyframe_min_patches": (int, lambda v: v >= 1, "an integer >= 1"),
    "use_autopilot": (bool, lambda v: True, "true or false"),
    "anchor_max_age_s": (float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number of seconds"),
}
#: Every key of the table (nested tables included by name).
OPTION_KEYS = {"map", "regressor", "refine_preset", "refine", "tracker", "keyframe_appearance", "keyframe_samples", "launch",
               "smoothing", "trace", *_SCALARS}


def _scalar(key: str, value: Any) -> Any:
    kind, ok, expected = _SCALARS[key]
    if kind is bool:
        valid = isinstance(value, bool)
    elif kind is int:
        valid = isinstance(value, int) and not isinstance(value, bool)
    else:
        valid = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not valid or not ok(value):
        raise ValueError(f"{WHERE} {key}: expected {expected}, got {value!r}")
    return float(value) if kind is float else value


def _path(table: dict[str, Any], key: str, base_dir: Path, want_dir: bool) -> Path:
    if key not in table:
        raise ValueError(f"{WHERE} {key}: required (the {'tile-pack directory' if want_dir else 'pose-prior ONNX file'})")
    value = table[key]
    if not isinstance(value, str) or not value:
        raise ValueError(f"{WHERE} {key}: expected a path string, got {value!r}")
    path = (base_dir / value).resolve()
    if want_dir and not path.is_dir():
        raise ValueError(f"{WHERE} {key}: {path} is not a directory (expected a tile pack)")
    if not want_dir and not path.is_file():
        raise ValueError(f"{WHERE} {key}: {path} is not a file (expected the regressor's ONNX export)")
    return path


def _trace(table: Any, base_dir: Path) -> tuple[Path, float] | None:
    """``(path, max_mb)`` of the ``trace`` sub-table, or ``None`` without one."""
    where = f"{WHERE} trace"
    if table is None:
        return None
    if not isinstance(table, dict) or "path" not in table or set(table) - {"path", "max_mb"}:
        raise ValueError(f"{where}: expected a table with path = \"FILE\" and optionally max_mb, got {table!r}")
    value, max_mb = table["path"], table.get("max_mb", 256.0)
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where}.path: expected a path string, got {value!r}")
    path = (base_dir / value).resolve()
    if not path.parent.is_dir():
        raise ValueError(f"{where}.path: {path.parent} is not a directory (the trace file's directory must exist)")
    if path.is_dir():
        raise ValueError(f"{where}.path: {path} is a directory (expected a file to append the trace to)")
    if not (isinstance(max_mb, (int, float)) and not isinstance(max_mb, bool) and math.isfinite(max_mb) and max_mb > 0):
        raise ValueError(f"{where}.max_mb: expected a positive number of MiB, got {max_mb!r}")
    return path, float(max_mb)


def _override(base: Any, table: Any, where: str, nested: dict[str, Any] | None = None) -> Any:
    """``base`` (a frozen dataclass) with the keys of TOML ``table`` replaced (arrays -> tuples);
    ``nested`` maps a key to its own default dataclass (a sub-table). Errors name ``where``."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table, got {table!r}")
    nested = nested or {}
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}")
    changes = {}
    for key, value in table.items():
        if key in nested:
            changes[key] = _override(nested[key], value, f"{where}.{key}")
        else:
            changes[key] = tuple(value) if isinstance(value, list) else value
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def _tracker(table: Any) -> TrackerConfig:
    where = f"{WHERE} tracker"
    if isinstance(table, dict) and "renew_inline" in table:
        raise ValueError(f"{where}.renew_inline: not an option (keyframes are always renewed on the worker thread)")
    keyframe = table.get("keyframe") if isinstance(table, dict) else None
    if isinstance(keyframe, dict) and "precision" in keyframe:
        # "auto" becomes what this CPU runs fastest; a bfloat16 that it would emulate is refused
        precision = require_native(keyframe["precision"], f"{where}.keyframe.precision")
        table = {**table, "keyframe": {**keyframe, "precision": precision}}
    return _override(TrackerConfig(renew_inline=False), table, where, {"keyframe": KeyframeConfig(), "align": AlignConfig()})


def _refine(table: dict[str, Any]) -> RefineConfig:
    name = table.get("refine_preset", "edge")
    try:
        base = preset(name)
    except (TypeError, ValueError):
        raise ValueError(f"{WHERE} refine_preset: expected one of {sorted(PRESETS)}, got {name!r}") from None
    return _override(base, table.get("refine", {}), f"{WHERE} refine")


def _appearance(value: Any) -> str | int:
    if value == APPEARANCE_REFINED or (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
        return value
    raise ValueError(f"{WHERE} keyframe_appearance: expected {APPEARANCE_REFINED!r} or an embedding row index >= 0, got {value!r}")


def _samples(value: Any) -> tuple[int, int] | None:
    if value == []:
        return None
    ok = (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
          and value[0] >= 2 and value[1] >= 0)
    if not ok:
        raise ValueError(f"{WHERE} keyframe_samples: expected [] or [coarse >= 2, fine >= 0], got {value!r}")
    return int(value[0]), int(value[1])


def _launch(table: Any) -> tuple[tuple[float, float, float], float] | None:
    where = f"{WHERE} launch"
    if table is None:
        return None
    if not isinstance(table, dict) or set(table) != {"position_ned_m", "yaw_deg"}:
        raise ValueError(f"{where}: expected a table with exactly position_ned_m = [north, east, down] and yaw_deg, got {table!r}")
    pos, yaw = table["position_ned_m"], table["yaw_deg"]
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
    if not (isinstance(pos, list) and len(pos) == 3 and all(number(v) for v in pos)):
        raise ValueError(f"{where}.position_ned_m: expected [north, east, down] finite metres, got {pos!r}")
    if not number(yaw):
        raise ValueError(f"{where}.yaw_deg: expected a finite heading in degrees, got {yaw!r}")
    return (float(pos[0]), float(pos[1]), float(pos[2])), float(yaw)


def parse_options(table: dict[str, Any], base_dir: Path) -> PipelineOptions:
    """Validate the ``[localiser.options]`` table; relative paths resolve from ``base_dir``.

    Raises ``ValueError`` naming ``[localiser.options]``, the key and what was expected.
    """
    if not isinstance(table, dict):
        raise ValueError(f"{WHERE}: expected a table, got {table!r}")
    unknown = sorted(set(table) - OPTION_KEYS)
    if unknown:
        raise ValueError(f"{WHERE}: unknown key(s) {unknown} (known: {sorted(OPTION_KEYS)})")
    scalars = {key: _scalar(key, table[key]) for key in _SCALARS if key in table}
    cache_mb = scalars.pop("tile_cache_mb", None)
    return PipelineOptions(
        map_dir=_path(table, "map", base_dir, want_dir=True),
        regressor=_path(table, "regressor", base_dir, want_dir=False),
        **({"tile_cache_bytes": int(cache_mb * _MIB)} if cache_mb is not None else {}),
        refine=_refine(table),
        tracker=_tracker(table.get("tracker", {})),
        keyframe_appearance=_appearance(table.get("keyframe_appearance", APPEARANCE_REFINED)),
        keyframe_samples=_samples(table.get("keyframe_samples", [])),
        launch=_launch(table.get("launch")),
        smoothing=_override(SmoothingConfig(), table.get("smoothing", {}), f"{WHERE} smoothing"),
        trace=_trace(table.get("trace"), base_dir),
        **scalars,
    )
