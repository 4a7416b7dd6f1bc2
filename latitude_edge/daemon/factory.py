"""Build the configured localiser: ``[localiser] factory = "package.module:function"``."""

from __future__ import annotations

import importlib

from ..config import DaemonConfig
from .localiser import Localiser


def build_localiser(cfg: DaemonConfig) -> Localiser:
    """Import the factory, call it with ``cfg``; raises ValueError naming the key on failure."""
    module_name, _, attr = cfg.localiser.factory.partition(":")
    where = f"{cfg.source}: [localiser] factory {cfg.localiser.factory!r}"
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ValueError(f"{where}: cannot import {module_name!r} ({e})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"{where}: {module_name!r} has no callable {attr!r}")
    localiser = factory(cfg)
    if not isinstance(localiser, Localiser):
        raise ValueError(f"{where}: returned {type(localiser).__name__}, which lacks process(frame, control) / reset()")
    return localiser
