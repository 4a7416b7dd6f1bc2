"""Reading upstream ``.pt`` files with torch's restricted unpickler only."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from .layout import DatasetError


def load_pt(source: Path | bytes, where: str) -> Any:
    """``torch.load(..., weights_only=True)`` of a file path or raw bytes; errors name ``where``.

    Plain tensors, numbers, strings, lists and dicts load; anything that needs arbitrary
    unpickling (e.g. numpy RNG state) is refused as a :class:`DatasetError`.
    """
    handle = io.BytesIO(source) if isinstance(source, bytes) else source
    try:
        return torch.load(handle, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise DatasetError(f"{where}: file not found") from None
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for bad files
        raise DatasetError(f"{where}: not a torch file loadable with weights_only=True ({type(e).__name__}: {e})") from None
