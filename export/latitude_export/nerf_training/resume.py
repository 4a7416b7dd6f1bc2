"""Resumable training state without pickle: weights and Adam moments as safetensors, counters as JSON.

Layout inside a training output directory::

    train_state.json                 {"format": STATE_FORMAT, "settings": ..., and when done:
                                      "cells": {c: record}, "timing_s": ..., "workers": N}
    resume/cell_<c>.json             cell c's record (step, curves, field SHA-256, Adam scalars)
    resume/cell_<c>_field.safetensors  cell c's weights at that step
    resume/cell_<c>_adam.safetensors   its Adam moments

Each cell's files are written only by the process training it, the record last (atomically),
so cells trained at once in several processes never write the same file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

STATE_FILE = "train_state.json"
#: Training-state layout written by this module (per-cell records).
STATE_FORMAT = "latitude-export-train-state/2"


def cell_record_path(directory: Path, c: int) -> Path:
    """Cell ``c``'s record inside a training output ``directory``."""
    return directory / "resume" / f"cell_{c}.json"


def cell_field_path(directory: Path, c: int) -> Path:
    """Cell ``c``'s checkpointed field weights."""
    return directory / "resume" / f"cell_{c}_field.safetensors"


def cell_adam_path(directory: Path, c: int) -> Path:
    """Cell ``c``'s checkpointed Adam moments."""
    return directory / "resume" / f"cell_{c}_adam.safetensors"


def save_optimizer(path: Path, optimizer: torch.optim.Adam, names: list[str]) -> dict[str, Any]:
    """Write Adam's per-parameter moments to ``path``; return the JSON-able scalar state.

    ``names`` are the parameter names in the optimizer's (single) param group order.
    """
    tensors: dict[str, torch.Tensor] = {}
    steps: dict[str, float] = {}
    params = optimizer.param_groups[0]["params"]
    for name, p in zip(names, params):
        st = optimizer.state.get(p)
        if not st:
            continue
        tensors[f"{name}.exp_avg"] = st["exp_avg"].contiguous()
        tensors[f"{name}.exp_avg_sq"] = st["exp_avg_sq"].contiguous()
        steps[name] = float(st["step"])
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path))
    return {"steps": steps, "lr": optimizer.param_groups[0]["lr"]}


def load_optimizer(path: Path, optimizer: torch.optim.Adam, names: list[str], scalars: dict[str, Any]) -> None:
    """Restore what :func:`save_optimizer` wrote into a freshly built ``optimizer``."""
    tensors = load_file(str(path))
    params = optimizer.param_groups[0]["params"]
    for name, p in zip(names, params):
        if name not in scalars["steps"]:
            continue
        optimizer.state[p] = {
            "step": torch.tensor(scalars["steps"][name]),
            "exp_avg": tensors[f"{name}.exp_avg"],
            "exp_avg_sq": tensors[f"{name}.exp_avg_sq"],
        }
    for group in optimizer.param_groups:
        group["lr"] = scalars["lr"]


def read_state(directory: Path) -> dict[str, Any] | None:
    """The training state JSON of ``directory``, or ``None`` when training has not started."""
    return read_state_file(directory / STATE_FILE)


def read_state_file(path: Path) -> dict[str, Any] | None:
    """One state JSON file, or ``None`` when it does not exist; a clear error when it is not JSON."""
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); delete it to restart training") from None


def write_state(directory: Path, state: dict[str, Any]) -> None:
    """Atomically replace the training state JSON of ``directory``."""
    _write_atomic(directory / STATE_FILE, state)


def _write_atomic(path: Path, document: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=1))
    tmp.replace(path)


def read_cell_record(directory: Path, c: int) -> dict[str, Any] | None:
    """Cell ``c``'s record, or ``None`` when that cell has not reached a checkpoint."""
    return read_state_file(cell_record_path(directory, c))


def write_cell_record(directory: Path, c: int, record: dict[str, Any]) -> None:
    """Atomically replace cell ``c``'s record."""
    _write_atomic(cell_record_path(directory, c), record)
