"""Timing loops and latency summaries shared by the benchmarks (wall clock, ``perf_counter``).

Timings on a shared machine are noisy (another process can cost 3-5x): report how many calls
a figure summarises, compare only figures measured in the same run, never assert them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


def time_calls(fn: Callable[[], object], min_calls: int, min_seconds: float = 0.0, warmup: int = 1) -> list[float]:
    """Seconds of each timed call of ``fn``: ``warmup`` untimed calls, then calls until at least
    ``min_calls`` were made and ``min_seconds`` have passed."""
    if min_calls < 1 or warmup < 0 or min_seconds < 0:
        raise ValueError(f"time_calls: expected min_calls >= 1, warmup >= 0, min_seconds >= 0, got {min_calls}, {warmup}, {min_seconds}")
    for _ in range(warmup):
        fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def latency_stats(seconds: Sequence[float]) -> dict[str, float]:
    """Runs, mean, p50, p99, min and max (milliseconds) of per-call durations in seconds."""
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    if ms.size == 0:
        raise ValueError("latency_stats: expected at least one duration")
    return {"runs": int(ms.size), "mean_ms": float(ms.mean()), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "min_ms": float(ms.min()), "max_ms": float(ms.max())}
