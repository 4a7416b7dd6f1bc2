"""Reading the merged TorchScript container of upstream Mega-NeRF / LATITUDE (``docs/upstream.md`` §1.3, §1.4).

The file is ``torch.jit.save(torch.jit.script(MegaNeRFContainer(...)))``. It is loaded with
``torch.jit.load(map_location="cpu")`` and only its ``state_dict()`` and plain attributes are
read: ``forward`` is never called (LATITUDE's compiled ``Embedding.forward`` calls ``.cuda()``).
State-dict keys are ``sub_module_<i>.<NeRF key>`` and ``bg_sub_module_<i>.<NeRF key>``;
attributes ``centroids`` float32 (C, 3) normalised DRB, ``grid_dim`` int32 (2),
``min_position``/``max_position`` (3), ``need_viewdir``, ``need_appearance_embedding``,
``cluster_2d``. Class names are not relied upon.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .archive import TORCHSCRIPT, probe
from .errors import UpstreamImportError
from .source import UpstreamCells

_KEY = re.compile(r"^(bg_)?sub_module_(\d+)\.(.+)$")
_ENCODINGS = ("embedding_xyz", "embedding_dir")


def read_container(path: Path) -> UpstreamCells:
    """The cells and layout attributes of the container at ``path``.

    Raises :class:`UpstreamImportError` naming the file when it is not a TorchScript container,
    lacks the container attributes, or its sub-modules do not match its centroids and grid.
    """
    path = Path(path)
    info = probe(path)
    if info.kind != TORCHSCRIPT:
        if info.is_training_checkpoint:
            hint = "import it as a raw training checkpoint instead (--checkpoint, which needs --trust-pickle)"
        else:
            hint = "expected the output of merge_submodules.py (or convert_to_container.py for one cell)"
        raise UpstreamImportError(f"{path}: not a TorchScript container: it is {info.describe()}; {hint}")
    try:
        with warnings.catch_warnings():  # torch >= 2.10 deprecates TorchScript; reading upstream's files is the point
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu")
    except Exception as e:  # TorchScript raises RuntimeError and others for archives it cannot read
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise UpstreamImportError(f"{path}: torch.jit.load could not read the TorchScript archive ({type(e).__name__}: {first})") from None
    where = str(path)
    centroids = _tensor_attribute(module, "centroids", where)
    if centroids.ndim != 2 or centroids.shape[1] != 3:
        raise UpstreamImportError(f"{where}: attribute 'centroids': expected shape (C, 3), got {tuple(centroids.shape)}")
    grid = _tensor_attribute(module, "grid_dim", where).reshape(-1)
    if grid.numel() != 2 or grid.is_floating_point():
        raise UpstreamImportError(f"{where}: attribute 'grid_dim': expected 2 integers, got {grid.tolist()}")
    grid_dim = (int(grid[0]), int(grid[1]))
    count = centroids.shape[0]
    if grid_dim[0] * grid_dim[1] != count:
        raise UpstreamImportError(f"{where}: attribute 'grid_dim' {list(grid_dim)} does not match the {count} centroids")
    foreground, background = _split_cells(module.state_dict(), where)
    for label, cells in (("sub_module", foreground), ("bg_sub_module", background)):
        if cells and sorted(cells) != list(range(count)):
            raise UpstreamImportError(
                f"{where}: the container has {count} centroids (grid_dim {list(grid_dim)}) but {label}_<i> "
                f"for i in {sorted(cells)}; expected one per centroid, i = 0..{count - 1}"
            )
    if not foreground:
        raise UpstreamImportError(f"{where}: no sub_module_<i> parameters; expected one foreground NeRF per centroid")
    return UpstreamCells(
        source=where,
        foreground=[foreground[i] for i in range(count)],
        cell_names=[f"{where}: sub_module_{i}" for i in range(count)],
        background=[background[i] for i in sorted(background)],
        centroids=centroids.double().numpy(),
        grid_dim=grid_dim,
        cluster_2d=_bool_attribute(module, "cluster_2d", where),
        need_viewdir=_bool_attribute(module, "need_viewdir", where),
        need_appearance_embedding=_bool_attribute(module, "need_appearance_embedding", where),
        freq_bands=_freq_bands(module, count),
        placeholder_layout=_is_placeholder(module, centroids),
    )


def _split_cells(state: dict[str, torch.Tensor], where: str) -> tuple[dict[int, dict], dict[int, dict]]:
    foreground: dict[int, dict[str, torch.Tensor]] = {}
    background: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        m = _KEY.match(key)
        if m is None:
            raise UpstreamImportError(f"{where}: unexpected state-dict key {key!r}; a container holds only sub_module_<i>.* and bg_sub_module_<i>.*")
        (background if m.group(1) else foreground).setdefault(int(m.group(2)), {})[m.group(3)] = value.detach()
    return foreground, background


def _attribute(module: Any, name: str, where: str) -> Any:
    if not hasattr(module, name):
        raise UpstreamImportError(f"{where}: no attribute {name!r}; not a Mega-NeRF container (merge_submodules.py writes it)")
    return getattr(module, name)


def _tensor_attribute(module: Any, name: str, where: str) -> torch.Tensor:
    value = _attribute(module, name, where)
    try:
        return torch.as_tensor(value).detach().cpu()
    except (TypeError, ValueError, RuntimeError):
        raise UpstreamImportError(f"{where}: attribute {name!r}: expected a tensor, got {type(value).__name__}") from None


def _bool_attribute(module: Any, name: str, where: str) -> bool:
    value = _attribute(module, name, where)
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        value = bool(value.item())
    if not isinstance(value, bool):
        raise UpstreamImportError(f"{where}: attribute {name!r}: expected a bool, got {value!r}")
    return value


def _freq_bands(module: Any, count: int) -> dict[str, torch.Tensor]:
    bands = {}
    for i in range(count):
        for prefix in ("", "bg_"):
            cell = getattr(module, f"{prefix}sub_module_{i}", None)
            for name in _ENCODINGS:
                value = getattr(getattr(cell, name, None), "freq_bands", None)
                if isinstance(value, torch.Tensor):
                    bands[f"{prefix}sub_module_{i}.{name}"] = value.detach().cpu()
    return bands


def _is_placeholder(module: Any, centroids: torch.Tensor) -> bool:
    """``convert_to_container.py``'s one-cell layout: zero centroid, min 0 and max 1 positions."""
    if centroids.shape[0] != 1 or bool(centroids.any()):
        return False
    lo, hi = (getattr(module, n, None) for n in ("min_position", "max_position"))
    return (isinstance(lo, torch.Tensor) and isinstance(hi, torch.Tensor)
            and np.array_equal(lo.cpu().numpy().reshape(-1), np.zeros(3)) and np.array_equal(hi.cpu().numpy().reshape(-1), np.ones(3)))
