"""Measured rate of the field MLP on one refinement chunk: forward, and forward + input gradients.

A random-weight :class:`~latitude_edge.nerf.field.MegaNeRFField` (the FLOPs do not depend on
the weights) is frozen, as :func:`~latitude_edge.refine.refine_pose` freezes the map, and
evaluated on ``points`` seeded random samples (normalised positions in [-1, 1], unit
directions, one shared appearance vector): ``forward`` under ``torch.no_grad`` (keyframe
renders), ``forward_backward`` with gradients to the positions and directions (a refinement
step). FLOPs are :func:`~.flops.field_flops_per_sample` times the points (times
:data:`~.flops.PASSES_FROZEN` with the backward), so the GFLOP/s compare directly with
:mod:`.matmul`'s rates. One warm-up call, then calls until ``min_seconds`` (median reported).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..nerf.config import FieldConfig
from ..nerf.field import MegaNeRFField
from .flops import PASSES_FROZEN, field_flops_per_sample
from .timing import time_calls


@dataclass(frozen=True)
class FieldRate:
    """One measurement: ``mode`` (``forward`` / ``forward_backward``) on ``points`` samples at
    ``threads`` torch threads; ``flops`` per call; ``calls`` timed, ``median_s`` seconds."""

    mode: str
    points: int
    threads: int
    flops: float
    calls: int
    median_s: float

    @property
    def gflops(self) -> float:
        """GFLOP/s of the median call."""
        return self.flops / self.median_s * 1e-9

    @property
    def samples_per_second(self) -> float:
        """Field samples per second (median call)."""
        return self.points / self.median_s

    def to_dict(self) -> dict:
        """JSON-ready form, with ``gflops`` and ``samples_per_second``."""
        return {**asdict(self), "gflops": self.gflops, "samples_per_second": self.samples_per_second}


def measure_field_rate(config: FieldConfig, points: int = 1 << 14, threads: int = 1, min_seconds: float = 0.5,
                       min_calls: int = 3, seed: int = 0) -> list[FieldRate]:
    """``forward`` and ``forward_backward`` rates of a cell of architecture ``config``."""
    if isinstance(points, bool) or not isinstance(points, int) or points < 1:
        raise ValueError(f"field rate points: expected a positive integer, got {points!r}")
    gen = torch.Generator().manual_seed(seed)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(seed)
        field = MegaNeRFField(config).eval().requires_grad_(False)
        xyz = torch.rand(points, config.xyz_dim, generator=gen) * 2 - 1
        dirs = torch.nn.functional.normalize(torch.randn(points, 3, generator=gen), dim=1)
        appearance = torch.zeros(config.appearance_dim)

        def forward() -> None:
            with torch.no_grad():
                field(xyz, dirs, appearance)

        def forward_backward() -> None:
            x, d = xyz.clone().requires_grad_(True), dirs.clone().requires_grad_(True)
            rgb, sigma = field(x, d, appearance)
            (rgb.sum() + sigma.sum()).backward()

        flops = float(points * field_flops_per_sample(config))
        return [FieldRate("forward", points, threads, flops, *_median(forward, min_seconds, min_calls)),
                FieldRate("forward_backward", points, threads, flops * PASSES_FROZEN,
                          *_median(forward_backward, min_seconds, min_calls))]
    finally:
        torch.set_num_threads(before)


def _median(fn: Callable[[], None], min_seconds: float, min_calls: int) -> tuple[int, float]:
    times = time_calls(fn, min_calls, min_seconds)
    return len(times), float(np.median(times))
