"""Upstream training options: the config file, ``hparams.txt`` and ``image_indices.txt``
(``docs/upstream.md`` §1.6, §2.4).

- The training config (``--config_file``, e.g. LATITUDE ``config/high_simple.yaml``) is read as
  YAML when it parses as a YAML mapping, else in configargparse's default ``key: value`` form
  (``key = value``, ``key value``, a bare ``key`` meaning true, ``[a, b]`` lists, ``#``/``;``
  comments), which LATITUDE uses after removing the YAML parser. Keys are option names;
  ``no_<x>: True`` sets option ``<x>`` false (``--no_bg_nerf`` has dest ``bg_nerf``).
- ``hparams.txt`` (the experiment folder) holds ``dest: value`` lines with Python reprs of
  every option the run used, so it wins over the config file; disagreements warn.
- ``image_indices.txt``: ``index,filename`` lines naming the appearance-embedding rows.

:func:`training_settings` merges them over upstream's defaults into :class:`TrainingSettings`.
"""

from __future__ import annotations

import ast
import json
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import UpstreamImportError, UpstreamImportWarning

_LINE = re.compile(r"^(?P<key>[^:=;#\s]+?)(?:\s*[:=\s]\s*(?P<value>.+?))?(?:\s+[;#].*)?$")
_TRUE, _FALSE = ("true", "yes", "1"), ("false", "no", "0")


def read_config_file(path: Path) -> dict[str, Any]:
    """The training config as ``{dest: raw value}`` (values as written: str, number, bool, list)."""
    text = _read_text(path)
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError:
        document = None
    if isinstance(document, dict) and all(isinstance(k, str) for k in document):
        items = document
    else:
        items = {k: _configargparse_value(v) for k, v in _key_value_lines(text, path)}
    return _dests(items, str(path))


def read_hparams(path: Path) -> dict[str, Any]:
    """``hparams.txt`` as ``{dest: value}``; Python-literal values (lists, None, bools, numbers) are evaluated."""
    return {k: _python_value(v) for k, v in _key_value_lines(_read_text(path), path)}


def read_image_indices(path: Path) -> list[str]:
    """``image_indices.txt`` -> image file names ordered by index (which must run 0..N-1 once each)."""
    names: dict[int, str] = {}
    for number, line in enumerate(_read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        index, sep, name = line.partition(",")
        if not sep or not index.strip().isdigit() or not name.strip():
            raise UpstreamImportError(f"{path}: line {number}: expected 'index,filename', got {line!r}")
        if int(index) in names:
            raise UpstreamImportError(f"{path}: line {number}: index {int(index)} appears twice")
        names[int(index)] = name.strip()
    if sorted(names) != list(range(len(names))):
        missing = sorted(set(range(max(names, default=-1) + 1)) - set(names))
        raise UpstreamImportError(f"{path}: expected indices 0..{len(names) - 1}, missing {missing[:10]}")
    return [names[i] for i in range(len(names))]


def _read_text(path: Path) -> str:
    try:
        return Path(path).read_text()
    except OSError as e:
        raise UpstreamImportError(f"{path}: cannot read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise UpstreamImportError(f"{path}: expected a text file") from None


def _key_value_lines(text: str, path: Path) -> list[tuple[str, str | None]]:
    items = []
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";", "[")) or line == "---":
            continue
        m = _LINE.match(line)
        if m is None:
            raise UpstreamImportError(f"{path}: line {number}: expected 'key: value', got {raw!r}")
        items.append((m.group("key"), m.group("value")))
    return items


def _configargparse_value(value: str | None) -> Any:
    if value is None:  # a bare key is a set flag
        return True
    if value.startswith("[") and value.endswith("]"):
        try:
            return json.loads(value)
        except ValueError:
            return [v.strip() for v in value[1:-1].split(",") if v.strip()]
    return value


def _python_value(value: str | None) -> Any:
    if value is None:
        return None
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value


def _dests(items: dict[str, Any], where: str) -> dict[str, Any]:
    """Option names -> dests: ``no_<x>: <flag>`` becomes ``<x>: not <flag>``."""
    out = {}
    for key, value in items.items():
        if key.startswith("no_"):
            out[key[3:]] = not _bool(value, where, key)
        else:
            out[key] = value
    return out


def _bool(value: Any, where: str, key: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (str, int)) and str(value).lower() in _TRUE + _FALSE:
        return str(value).lower() in _TRUE
    raise UpstreamImportError(f"{where}: {key}: expected true or false, got {value!r}")


def _float(value: Any, where: str, key: str) -> float:
    try:
        if isinstance(value, bool):
            raise ValueError
        return float(value)
    except (TypeError, ValueError):
        raise UpstreamImportError(f"{where}: {key}: expected a number, got {value!r}") from None


def _integer(value: Any, where: str, key: str) -> int:
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        return int(value)
    except (TypeError, ValueError):
        raise UpstreamImportError(f"{where}: {key}: expected an integer, got {value!r}") from None


def _optional(parse: Callable[[Any, str, str], Any]) -> Callable[[Any, str, str], Any]:
    return lambda value, where, key: None if value is None or value == "None" else parse(value, where, key)


def _sequence(parse_one: Callable[[Any, str, str], Any], count: int | None) -> Callable[[Any, str, str], tuple]:
    def parse(value: Any, where: str, key: str) -> tuple:
        values = value if isinstance(value, (list, tuple)) else str(value).split()
        if count is not None and len(values) != count:
            raise UpstreamImportError(f"{where}: {key}: expected {count} numbers, got {value!r}")
        return tuple(parse_one(v, where, key) for v in values)
    return parse


#: dest -> (parser, upstream default) for the options the importer uses (upstream ``opts.py``).
_OPTIONS: dict[str, tuple[Callable[[Any, str, str], Any], Any]] = {
    "near": (_float, 1.0),
    "far": (_optional(_float), None),
    "ray_altitude_range": (_optional(_sequence(_float, 2)), None),
    "coarse_samples": (_integer, 256),
    "fine_samples": (_integer, 512),
    "boundary_margin": (_float, 1.15),
    "pos_xyz_dim": (_integer, 12),
    "pos_dir_dim": (_integer, 4),
    "layers": (_integer, 8),
    "skip_layers": (_sequence(_integer, None), (4,)),
    "layer_dim": (_integer, 256),
    "bg_layer_dim": (_integer, 256),
    "appearance_dim": (_integer, 48),
    "shifted_softplus": (_bool, True),
    "bg_nerf": (_bool, True),
    "ellipse_bounds": (_bool, True),
    "center_pixels": (_bool, True),
    "cluster_2d": (_bool, False),
    "use_cascade": (_bool, False),
    "affine_appearance": (_bool, False),
    "sh_deg": (_optional(_integer), None),
}


@dataclass(frozen=True)
class TrainingSettings:
    """The upstream options the importer uses, by dest name (units as upstream: ``near``/``far``
    and ``ray_altitude_range`` in metres, the latter ``(top, ground)`` DRB down coordinates).

    ``explicit`` names the dests a file set (others are upstream defaults); ``origin[dest]``
    names the file that set it.
    """

    near: float
    far: float | None
    ray_altitude_range: tuple[float, float] | None
    coarse_samples: int
    fine_samples: int
    boundary_margin: float
    pos_xyz_dim: int
    pos_dir_dim: int
    layers: int
    skip_layers: tuple[int, ...]
    layer_dim: int
    bg_layer_dim: int
    appearance_dim: int
    shifted_softplus: bool
    bg_nerf: bool
    ellipse_bounds: bool
    center_pixels: bool
    cluster_2d: bool
    use_cascade: bool
    affine_appearance: bool
    sh_deg: int | None
    explicit: frozenset[str]
    origin: dict[str, str]

    def where(self, dest: str) -> str:
        """``'<file>: <dest>'`` or ``'upstream default <dest>'`` for messages."""
        return f"{self.origin[dest]}: {dest}" if dest in self.origin else f"upstream default {dest}"


def training_settings(config: dict[str, Any], config_where: str, hparams: dict[str, Any] | None = None,
                      hparams_where: str = "hparams.txt") -> TrainingSettings:
    """Merge ``config`` (:func:`read_config_file`) and ``hparams`` (:func:`read_hparams`, wins)
    over upstream's defaults; warns (:class:`UpstreamImportWarning`) where the two disagree."""
    values = {dest: default for dest, (_, default) in _OPTIONS.items()}
    origin: dict[str, str] = {}
    for source, where in ((config, config_where), (hparams or {}, hparams_where)):
        for dest, (parse, _) in _OPTIONS.items():
            if dest not in source:
                continue
            value = parse(source[dest], where, dest)
            if dest in origin and value != values[dest]:
                warnings.warn(f"{where}: {dest} = {value!r} but {origin[dest]} says {values[dest]!r}; using {where} "
                              "(the values the training run used)", UpstreamImportWarning, stacklevel=2)
            values[dest], origin[dest] = value, where
    return TrainingSettings(**values, explicit=frozenset(origin), origin=origin)
