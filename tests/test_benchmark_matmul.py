"""The matmul rate measurement (the bench's hardware limit) and the shared timing helpers."""

from __future__ import annotations

import pytest
import torch

from latitude_edge.benchmark.matmul import LIBRARIES, MatmulRate, matmul_flops, measure_matmul, peak, time_matmul
from latitude_edge.benchmark.timing import latency_stats, time_calls


def test_flop_count_is_two_m_n_k():
    assert matmul_flops(2, 3, 4) == 48
    assert matmul_flops(1 << 14, 256, 256) == 2 * 16384 * 256 * 256
    r = MatmulRate("numpy", 1, 5, 6, 7, 3, 0.5, 0.25)
    assert r.flops == 420 and r.gflops == pytest.approx(420 / 0.5 * 1e-9) and r.best_gflops == pytest.approx(2 * r.gflops)
    for bad in ((0, 1, 1), (1, -2, 1), (1, 1, 2.5), (True, 1, 1)):
        with pytest.raises(ValueError, match="matmul"):
            matmul_flops(*bad)


@pytest.mark.parametrize("library", LIBRARIES)
def test_measurement_returns_positive_rates_and_restores_torch_threads(library):
    threads_before = torch.get_num_threads()
    r = measure_matmul(library, 64, 32, 48, threads=1, min_seconds=0.0, min_calls=4)
    assert torch.get_num_threads() == threads_before
    assert (r.library, r.threads, r.m, r.n, r.k) == (library, 1, 64, 32, 48) and r.calls >= 4
    assert 0 < r.best_s <= r.median_s and r.gflops > 0 and r.best_gflops >= r.gflops
    assert r.to_dict()["flops"] == 2 * 64 * 32 * 48


def test_bad_library_and_threads_are_named():
    with pytest.raises(ValueError, match="library"):
        time_matmul("blas", 4, 4, 4)
    with pytest.raises(ValueError, match="threads"):
        measure_matmul("torch", 4, 4, 4, threads=0)


def test_peak_is_the_fastest_median_at_the_thread_count():
    rates = [MatmulRate("numpy", 1, 8, 8, 8, 3, 2e-6, 1e-6), MatmulRate("torch", 1, 8, 8, 8, 3, 1e-6, 1e-6),
             MatmulRate("torch", 2, 8, 8, 8, 3, 1e-7, 1e-7)]
    assert peak(rates, 1) is rates[1] and peak(rates, 1, "numpy") is rates[0] and peak(rates, 2) is rates[2]
    with pytest.raises(ValueError, match="3 thread"):
        peak(rates, 3)


def test_time_calls_counts_warmup_and_timed_calls():
    calls = []
    times = time_calls(lambda: calls.append(1), min_calls=5, warmup=2)
    assert len(times) == 5 and len(calls) == 7 and all(t >= 0 for t in times)
    with pytest.raises(ValueError, match="min_calls"):
        time_calls(lambda: None, min_calls=0)


def test_latency_stats_in_milliseconds():
    s = latency_stats([0.001, 0.002, 0.003, 0.010])
    assert s["runs"] == 4 and s["mean_ms"] == pytest.approx(4.0) and s["p50_ms"] == pytest.approx(2.5)
    assert s["min_ms"] == pytest.approx(1.0) and s["max_ms"] == pytest.approx(10.0)
    assert s["p99_ms"] == pytest.approx(3.0 + 0.97 * 7.0)
    with pytest.raises(ValueError, match="at least one"):
        latency_stats([])
