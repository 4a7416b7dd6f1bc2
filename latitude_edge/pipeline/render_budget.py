"""Keyframe renders sized to a wall-clock budget.

A keyframe's render time is its patch count times what one patch costs now, and that cost is
not fixed: on a cell boundary every sample runs through two cells (1.5-2x), and on a shared or
throttled CPU everything slows (a demo flight on a slow spell of the development machine: 1.1 s
mean, 2.1 s p95 against 0.5 / 0.9 s). While a render runs the keyframe in use ages, and an old
keyframe dilutes the fit's gain until frames fail (the demo's failure mode 1, docs/results/
demo-flight). So each render gets ``floor(budget_ms / ms_per_patch)`` patches, between
``min_patches`` and the configured count, where ``ms_per_patch`` is the median over the last
``window`` finished renders (wall clock per patch). Thread-safe: renders finish on the worker
thread, sizes are chosen on the daemon thread.
"""

from __future__ import annotations

import math
import threading
from collections import deque


class RenderBudget:
    """Patch counts for keyframe renders (see the module docstring); ``budget_ms`` 0 keeps
    ``max_patches`` always."""

    def __init__(self, budget_ms: float, max_patches: int, min_patches: int, window: int = 5) -> None:
        if not (math.isfinite(budget_ms) and budget_ms >= 0):
            raise ValueError(f"keyframe render budget: expected a non-negative number of ms, got {budget_ms!r}")
        if not 1 <= min_patches <= max_patches:
            raise ValueError(f"keyframe render budget: expected 1 <= min_patches <= max_patches, got {min_patches}, {max_patches}")
        self.budget_ms, self.max_patches, self.min_patches = float(budget_ms), int(max_patches), int(min_patches)
        self._costs: deque[float] = deque(maxlen=window)  # ms per patch of the last finished renders
        self._lock = threading.Lock()

    def patches(self) -> int:
        """How many patches the next render gets."""
        with self._lock:
            costs = sorted(self._costs)
        if self.budget_ms == 0 or not costs:
            return self.max_patches
        per_patch = costs[len(costs) // 2]
        return max(self.min_patches, min(self.max_patches, int(self.budget_ms // per_patch)))

    def record(self, patches: int, wall_s: float) -> None:
        """A finished render of ``patches`` patches took ``wall_s`` seconds."""
        if patches > 0 and wall_s > 0:
            with self._lock:
                self._costs.append(1e3 * wall_s / patches)
