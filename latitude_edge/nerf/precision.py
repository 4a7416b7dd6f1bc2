"""The precision of the map field's matrix products, chosen per render.

``"float32"`` is exact. ``"bfloat16"`` runs the field's linear layers in bfloat16 through torch's
CPU autocast: on a CPU with bfloat16 matrix units (AMX, as on the development machine) a
keyframe render takes about half the time (machine-notes.md; 0.44 against 0.82 s for a demo
keyframe), on one without them it gains nothing. Only the matrix products change: positional
encoding, sampling and compositing stay float32, and :class:`~.mega_nerf.MegaNeRF` casts each
cell's outputs back to the points' dtype. Rendered colours then differ by about 1e-3 on average.
The autocast state is per thread: enter the context on the thread that renders.
"""

from __future__ import annotations

import contextlib
from typing import ContextManager

import torch

#: Accepted ``precision`` values.
PRECISIONS = ("float32", "bfloat16")


def check_precision(precision: str, where: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else a ``ValueError`` naming ``where``."""
    if precision not in PRECISIONS:
        raise ValueError(f"{where}: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    return precision


def field_precision(precision: str) -> ContextManager[None]:
    """A context in which the map field's matrix products on this thread run in ``precision``."""
    if check_precision(precision, "precision") == "float32":
        return contextlib.nullcontext()
    return torch.autocast("cpu", dtype=torch.bfloat16)
