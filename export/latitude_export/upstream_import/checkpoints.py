"""Raw upstream training checkpoints ``<exp>/<version>/models/<iter>.pt`` (``docs/upstream.md`` §1.1).

Such a file is an ordinary ``torch.save`` pickle whose top-level dict holds
``model_state_dict`` (the foreground NeRF, ``module.``-prefixed after DDP training),
``bg_model_state_dict`` (when the background NeRF was on), optimiser and scaler state, and
numpy / Python RNG state. The RNG state makes ``torch.load(weights_only=True)`` refuse it, so
reading it means full unpickling, which can run arbitrary code: this module refuses unless the
caller passes ``trust_pickle=True``. One file is one cell; a map of C cells takes C files in
centroid order (as ``merge_submodules.py`` finds them), the layout then comes from ``params.pt``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch.nn.modules.utils import consume_prefix_in_state_dict_if_present

from .archive import PICKLE, TORCHSCRIPT, probe
from .errors import UpstreamImportError
from .source import UpstreamCells

DDP_PREFIX = "module."


def read_training_checkpoints(paths: Sequence[Path], trust_pickle: bool) -> UpstreamCells:
    """The cells of training checkpoints ``paths`` (one per cell, centroid order).

    Every file is classified first without unpickling (:func:`~.archive.probe`); then, only
    with ``trust_pickle``, loaded with ``torch.load(weights_only=False)`` on CPU. Raises
    :class:`UpstreamImportError` naming the file when it is not a training checkpoint, when
    ``trust_pickle`` is false, or when its dict lacks ``model_state_dict``.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise UpstreamImportError("no training checkpoint given")
    for path in paths:
        info = probe(path)
        if info.kind == TORCHSCRIPT:
            raise UpstreamImportError(f"{path}: this is a TorchScript container, not a training checkpoint; import it as the container (--container)")
        if info.kind != PICKLE:
            raise UpstreamImportError(f"{path}: not an upstream training checkpoint: it is {info.describe()}")
    if not trust_pickle:
        raise UpstreamImportError(
            f"{paths[0]}: raw training checkpoints are full Python pickles (they hold numpy and Python RNG state, "
            "so torch.load(weights_only=True) refuses them), and unpickling a file can run arbitrary code. "
            "If you trust the file(s), pass --trust-pickle; otherwise merge them with upstream "
            "merge_submodules.py (or convert_to_container.py for one cell) and import the container"
        )
    foreground, background = [], []
    for path in paths:
        document = _load(path)
        foreground.append(_state(document, "model_state_dict", path))
        if "bg_model_state_dict" in document:
            background.append(_state(document, "bg_model_state_dict", path))
    return UpstreamCells(
        source=", ".join(str(p) for p in paths),
        foreground=foreground,
        cell_names=[f"{p}: model_state_dict" for p in paths],
        background=background,
    )


def _load(path: Path) -> dict:
    try:
        document = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # unpickling raises many types (missing modules, corrupt data, ...)
        raise UpstreamImportError(f"{path}: cannot load the training checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(document, dict) or "model_state_dict" not in document:
        keys = sorted(document)[:8] if isinstance(document, dict) else type(document).__name__
        raise UpstreamImportError(f"{path}: expected an upstream training checkpoint (a dict with 'model_state_dict'), got {keys}")
    return document


def _state(document: dict, key: str, path: Path) -> dict[str, torch.Tensor]:
    state = document[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UpstreamImportError(f"{path}: key {key!r}: expected a state dict of tensors")
    state = dict(state)
    consume_prefix_in_state_dict_if_present(state, DDP_PREFIX)
    joint = [k for k in state if k.startswith("sub_modules.")]
    if joint:
        raise UpstreamImportError(
            f"{path}: key {key!r} holds a jointly trained MegaNeRF ({joint[0]!r}, --train_mega_nerf); "
            "only per-cell NeRF checkpoints are supported"
        )
    return {k: v.detach() for k, v in state.items()}
