"""Arithmetic estimate (FLOPs) of tracking one frame, to compare with a measured FLOP rate.

Counted from :mod:`.aligner` and :mod:`.pyramid` as written (a multiply or add is 1 FLOP, a
divide, floor or compare too); gathers and memory traffic are not FLOPs, and on a CPU they
(plus numpy's per-call overhead at ~10^3 points) dominate the time, so a measured rate well
below the matmul peak is expected. Every LM iteration linearises once (the trial step), and
each level linearises once more at its start.
"""

from __future__ import annotations

from collections.abc import Sequence

#: Per keyframe point and linearisation, excluding the normal equations.
POINT_FLOPS = {
    "transform": 18,  # R X + t
    "project": 10,  # 1 / z, u, v, level scaling
    "bilinear": 35,  # coordinates and weights (8) + 3 channels x 9
    "residual_and_weight": 9,  # a I + b, subtraction, Huber weight and cost
    "jacobian": 22,  # d r / d X_c (10), cross product (9), signs (3)
}
#: Per LM iteration: the damped P x P solve (~2/3 P^3 + 2 P^2), the retraction and the 4 x 4 update.
ITERATION_FLOPS = 600
#: Per level-0 pixel: luma (5); per level-l pixel: box halving (4, levels > 0) and gradients (4).
LUMA_FLOPS, HALVE_FLOPS, GRADIENT_FLOPS = 5, 4, 4


def normal_equation_flops(parameters: int) -> int:
    """Per point: weighting the Jacobian row (P), ``J^T W J`` as a dense matmul (2 P^2) and ``J^T W r`` (2 P)."""
    return parameters + 2 * parameters * parameters + 2 * parameters


def flops_per_frame(points_per_level: Sequence[int], iterations_per_level: Sequence[int],
                    image_size: tuple[int, int] = (480, 240), parameters: int = 8) -> float:
    """FLOPs of one tracked frame: the pyramid of a ``(width, height)`` image plus the
    alignment of ``points_per_level`` keyframe points (finest level first) over
    ``iterations_per_level`` LM iterations with ``parameters`` unknowns (8: pose + exposure).
    """
    points, iterations = list(points_per_level), list(iterations_per_level)
    if not points or len(points) != len(iterations):
        raise ValueError(f"flops_per_frame: expected as many point counts as iteration counts, got {points} and {iterations}")
    if any(p < 0 for p in points) or any(i < 0 for i in iterations):
        raise ValueError("flops_per_frame: point and iteration counts must be non-negative")
    width, height = image_size
    pixels = [(width >> level) * (height >> level) for level in range(len(points))]
    total = LUMA_FLOPS * width * height
    total += sum(GRADIENT_FLOPS * n + (HALVE_FLOPS * n if level else 0) for level, n in enumerate(pixels))
    per_point = sum(POINT_FLOPS.values()) + normal_equation_flops(parameters)
    for n, its in zip(points, iterations):
        total += (its + 1) * n * per_point + its * ITERATION_FLOPS
    return float(total)
