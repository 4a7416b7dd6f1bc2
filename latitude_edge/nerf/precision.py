"""The precision of the map field's matrix products, chosen per render.

``"float32"`` is exact. ``"bfloat16"`` runs the field's linear layers in bfloat16 through torch's
CPU autocast. Whether that pays depends entirely on the CPU:

- with native bfloat16 matrix instructions (x86 ``avx512_bf16`` or ``amx_bf16``, Arm ``bf16``)
  a demo keyframe renders in about half the time (0.44 against 0.82 s, machine-notes.md);
- without them torch emulates it: on an AVX2-only AMD EPYC (December 2026) a 4 x 128 MLP on
  16 384 points took 0.9 s in bfloat16 against 0.07 s in float32, 12x slower, and map training
  ran at 2.6 against about 20 steps/s (two workers). A Jetson's Cortex-A78AE has no ``bf16`` either.

So ``"auto"`` (:func:`resolve_precision`) picks bfloat16 only where the CPU has it natively, and
:func:`require_native` lets a daemon or a trainer refuse an explicit ``"bfloat16"`` that would
run an order of magnitude slower. Only the matrix products change: positional encoding,
sampling and compositing stay float32, and :class:`~.mega_nerf.MegaNeRF` casts each cell's
outputs back to the points' dtype. Rendered colours then differ by about 1e-3 on average.
The autocast state is per thread: enter the context on the thread that renders.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import ContextManager

import torch

#: Precisions a render runs at.
PRECISIONS = ("float32", "bfloat16")
#: Resolved by :func:`resolve_precision` to bfloat16 where the CPU has it natively, else float32.
AUTO = "auto"
#: CPU feature flags (``/proc/cpuinfo`` "flags" on x86, "Features" on Arm) of native bfloat16 matrix products.
NATIVE_BF16_FLAGS = frozenset({"avx512_bf16", "amx_bf16", "bf16"})
_CPUINFO = Path("/proc/cpuinfo")


def check_precision(precision: str, where: str, allow_auto: bool = False) -> str:
    """``precision`` if it is one of :data:`PRECISIONS` (or :data:`AUTO` with ``allow_auto``),
    else a ``ValueError`` naming ``where``."""
    allowed = PRECISIONS + ((AUTO,) if allow_auto else ())
    if precision not in allowed:
        raise ValueError(f"{where}: expected one of {', '.join(allowed)}, got {precision!r}")
    return precision


def cpu_flags(cpuinfo: str) -> frozenset[str]:
    """The feature flags in ``cpuinfo`` (the text of ``/proc/cpuinfo``): every word of its
    ``flags`` (x86) and ``Features`` (Arm) lines."""
    words: set[str] = set()
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("flags", "Features"):
            words.update(value.split())
    return frozenset(words)


def lists_native_bfloat16(cpuinfo: str) -> bool:
    """Whether ``cpuinfo`` (the text of ``/proc/cpuinfo``) lists one of :data:`NATIVE_BF16_FLAGS`."""
    return bool(cpu_flags(cpuinfo) & NATIVE_BF16_FLAGS)


@functools.lru_cache(maxsize=1)
def native_bfloat16() -> bool:
    """Whether this CPU has native bfloat16 matrix instructions (:func:`lists_native_bfloat16`
    of ``/proc/cpuinfo``); ``False`` where that file cannot be read (not Linux)."""
    try:
        text = _CPUINFO.read_text(errors="replace")
    except OSError:
        return False
    return lists_native_bfloat16(text)


def resolve_precision(precision: str, where: str, native: bool | None = None) -> str:
    """The precision to render at: :data:`AUTO` becomes ``"bfloat16"`` when ``native`` (default:
    :func:`native_bfloat16`) else ``"float32"``; the others are returned as they are."""
    check_precision(precision, where, allow_auto=True)
    if precision != AUTO:
        return precision
    return "bfloat16" if (native_bfloat16() if native is None else native) else "float32"


def require_native(precision: str, where: str, native: bool | None = None) -> str:
    """:func:`resolve_precision`, refusing an explicit ``"bfloat16"`` on a CPU without native
    bfloat16 (where it runs about 12x slower than float32) with a ``ValueError`` naming ``where``."""
    has_native = native_bfloat16() if native is None else native
    if precision == "bfloat16" and not has_native:
        raise ValueError(f"{where}: bfloat16 was asked for, but this CPU has no native bfloat16 matrix instructions "
                         f"(none of {', '.join(sorted(NATIVE_BF16_FLAGS))} in {_CPUINFO}), where torch emulates it "
                         f"about 12x slower than float32; use \"float32\" or \"auto\"")
    return resolve_precision(precision, where, has_native)


def field_precision(precision: str) -> ContextManager[None]:
    """A context in which the map field's matrix products on this thread run in ``precision``
    (one of :data:`PRECISIONS`: resolve :data:`AUTO` first)."""
    if check_precision(precision, "precision") == "float32":
        return contextlib.nullcontext()
    return torch.autocast("cpu", dtype=torch.bfloat16)
