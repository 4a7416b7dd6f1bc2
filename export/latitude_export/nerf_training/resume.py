"""Resumable training state without pickle: Adam moments as safetensors, counters as JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

STATE_FILE = "train_state.json"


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
    path = directory / STATE_FILE
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); delete it to restart training") from None


def write_state(directory: Path, state: dict[str, Any]) -> None:
    """Atomically replace the training state JSON of ``directory``."""
    tmp = directory / (STATE_FILE + ".tmp")
    tmp.write_text(json.dumps(state, indent=1))
    tmp.replace(directory / STATE_FILE)
