"""The demo assets' ``manifest``: which files make a complete set, and their SHA-256.

The demo (``latitude-edge demo``) flies on an assets directory (default
``latitude_edge/assets/demo/``): the daemon config ``latitude-edge.toml`` and what its
``[localiser.options]`` names (the tile pack ``map`` directory and the ``regressor`` ONNX file),
paths relative to the directory. The ``manifest`` file marks the set as complete::

    {"format": "latitude-edge-demo-assets", "version": 1,
     "files": {"latitude-edge.toml": "<sha256 hex>", "map/manifest.json": "...", "regressor.onnx": "...", ...}}

Paths are relative POSIX paths inside the directory, sorted. :func:`write_manifest` writes it
for :func:`asset_files`; :func:`check_manifest` verifies every listed file (the demo refuses a
set whose files are missing or were replaced, naming the file).

:func:`run_config` writes the config one flight's daemon runs on: the assets' config with the
map and regressor paths made absolute and, optionally, the launch point of the flight
(``[localiser.options.launch]``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from ..maps.files import MapFileError, read_versioned_json, sha256_hex, write_json

MARKER = "manifest"
CONFIG = "latitude-edge.toml"
FORMAT = "latitude-edge-demo-assets"
VERSION = 1


class AssetsError(ValueError):
    """The demo assets are incomplete or do not match their manifest (the message names the file)."""


def asset_files(assets: Path, options: dict) -> list[str]:
    """The files of a set: the config, every file under the ``map`` directory and the
    ``regressor`` named by the ``[localiser.options]`` table ``options`` (relative paths; both
    must lie inside ``assets``, an absolute path)."""
    assets = Path(os.path.normpath(assets))
    files = [CONFIG]
    for key in ("map", "regressor"):
        value = options.get(key)
        if not isinstance(value, str) or not value:
            raise AssetsError(f"{assets / CONFIG}: [localiser.options] {key}: expected a path inside {assets}, got {value!r}")
        path = Path(os.path.normpath(assets / value))
        if not path.is_relative_to(assets):
            raise AssetsError(f"{assets / CONFIG}: [localiser.options] {key}: {path} is outside the assets directory {assets}")
        if not path.exists():
            raise AssetsError(f"{path}: missing ([localiser.options] {key} of {assets / CONFIG})")
        found = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        files += [p.relative_to(assets).as_posix() for p in found]
    return sorted(set(files))


def write_manifest(assets: Path, files: list[str]) -> Path:
    """Write ``assets/manifest`` listing ``files`` (relative paths) with their SHA-256; returns its path."""
    path = assets / MARKER
    write_json(path, {"format": FORMAT, "version": VERSION,
                      "files": {name: sha256_hex((assets / name).read_bytes()) for name in sorted(files)}})
    return path


def check_manifest(assets: Path) -> list[str]:
    """Verify ``assets/manifest``: every file it lists exists with its SHA-256. Returns the files;
    raises :class:`AssetsError` naming the manifest or the first bad file."""
    path = assets / MARKER
    try:
        document = read_versioned_json(path, FORMAT, (VERSION,))
    except MapFileError as e:
        raise AssetsError(str(e)) from None
    files = document.get("files")
    if not isinstance(files, dict) or not files or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        raise AssetsError(f"{path}: key 'files': expected an object of relative path -> SHA-256 hex, got {files!r}")
    for name, expected in sorted(files.items()):
        file = assets / name
        if not file.is_file():
            raise AssetsError(f"{file}: listed in {path} but missing")
        actual = sha256_hex(file.read_bytes())
        if actual != expected:
            raise AssetsError(f"{file}: SHA-256 {actual} differs from {expected} in {path} (the file was replaced: "
                              f"rebuild the assets or rewrite the manifest with `latitude-edge demo --write-manifest`)")
    return sorted(files)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"TOML: cannot write the non-finite number {v!r}")
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"TOML: cannot write a {type(v).__name__}")


def toml_text(table: dict[str, Any]) -> str:
    """``table`` (plain TOML data: booleans, strings, finite numbers, lists, nested tables) as TOML
    text; ``ValueError`` for anything else."""
    return "\n".join(_toml_lines(table)).lstrip("\n") + "\n"


def _toml_lines(table: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[str]:
    lines = [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", "[" + ".".join((*prefix, k)) + "]", *_toml_lines(v, (*prefix, k))]
    return lines


def run_config(assets: Path, config: dict[str, Any], out: Path,
               launch: tuple[tuple[float, float, float], float] | None, trace: Path | None = None) -> Path:
    """Write ``out``: the parsed assets config ``config`` with ``[localiser.options]`` ``map`` and
    ``regressor`` resolved against ``assets``, when given, ``launch`` (``(north, east, down)``
    metres, heading degrees) as ``[localiser.options.launch]`` and ``trace`` as its per-frame
    trace file. Returns ``out``."""
    table = json.loads(json.dumps(config))  # a deep copy of plain TOML data
    options = table.setdefault("localiser", {}).setdefault("options", {})
    for key in ("map", "regressor"):
        if isinstance(options.get(key), str):
            options[key] = str((assets / options[key]).resolve())
    if launch is not None:
        options["launch"] = {"position_ned_m": [float(x) for x in launch[0]], "yaw_deg": float(launch[1])}
    if trace is not None:
        options["trace"] = {"path": str(trace.resolve())}
    out.write_text("# Written by `latitude-edge demo` for one flight (the assets' config, absolute paths).\n"
                   + toml_text(table))
    return out
