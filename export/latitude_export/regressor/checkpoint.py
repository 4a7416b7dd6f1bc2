"""Regressor checkpoints: ``<stem>.safetensors`` (the state dict) + ``<stem>.json``.

The JSON document is ``{"format": "latitude-regressor", "version": 1, "config":
RegressorConfig.to_dict(), "training": {...free-form facts: epoch, losses...}}``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safetensors.torch import load_file, save_file

from .network import PoseRegressor, RegressorConfig

FORMAT = "latitude-regressor"
VERSION = 1


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``(weights .safetensors, document .json)`` for a checkpoint given by either file or stem."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def save_checkpoint(path: str | Path, model: PoseRegressor, training: dict[str, Any] | None = None) -> Path:
    """Write the two files of ``model`` at ``path`` (stem or either file); returns the weights path."""
    weights, document = checkpoint_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(weights))
    doc = {"format": FORMAT, "version": VERSION, "config": model.config.to_dict(), "training": training or {}}
    document.write_text(json.dumps(doc, indent=2) + "\n")
    return weights


def load_checkpoint(path: str | Path) -> tuple[PoseRegressor, dict[str, Any]]:
    """Rebuild the model (eval mode) and return it with the JSON document; errors name the file."""
    weights, document = checkpoint_paths(path)
    for p in (weights, document):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: regressor checkpoint file not found")
    try:
        doc = json.loads(document.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{document}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise ValueError(f"{document}: expected 'format': {FORMAT!r} and 'version': {VERSION}")
    if "config" not in doc:
        raise ValueError(f"{document}: missing key 'config'")
    model = PoseRegressor(RegressorConfig.from_dict(doc["config"], f"{document}: config"))
    state = load_file(str(weights))
    expected = model.state_dict()
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(f"{weights}: state dict does not match the config (missing {missing[:5]}, unexpected {unexpected[:5]})")
    bad = [k for k in expected if tuple(expected[k].shape) != tuple(state[k].shape)]
    if bad:
        raise ValueError(f"{weights}: tensor {bad[0]!r} has shape {tuple(state[bad[0]].shape)}, expected {tuple(expected[bad[0]].shape)}")
    model.load_state_dict(state)
    return model.eval(), doc
