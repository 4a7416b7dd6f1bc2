"""Band schedules: the paper's truncated hard mask, the released cosine window, BARF."""

import pytest
import torch

from latitude_edge.nerf.band_schedules import (
    BandSchedule, barf_window, cosine_window, full_band, hard_mask, truncated_hard_mask, upstream_progress, upstream_window,
)


def test_truncated_hard_mask_follows_eq10_step_by_step():
    # L = 12, alpha0 = 0.4 L = 4.8, 500 steps, alpha updated every 50 steps:
    # threshold = 12 * (50 * floor(step / 50) / 500) + 4.8 -> bands k <= threshold are on.
    expected_counts = [5, 7, 8, 9, 10, 11, 12, 12, 12, 12]  # per 50-step block
    for step in range(500):
        w = truncated_hard_mask(12, step, 500, 0.4, 50)
        count = expected_counts[step // 50]
        assert w.shape == (12,) and w.dtype == torch.float32
        assert torch.equal(w, torch.cat([torch.ones(count), torch.zeros(12 - count)])), step


def test_hard_mask_with_zero_alpha0_starts_from_band_zero_only():
    assert torch.equal(truncated_hard_mask(4, 0, 100, 0.0), torch.tensor([1.0, 0, 0, 0]))
    assert torch.equal(truncated_hard_mask(4, 99, 100, 0.0, 1), torch.tensor([1.0, 1, 1, 1]))


def test_hard_mask_keeps_bands_up_to_the_fraction():
    assert torch.equal(hard_mask(12, 0.4), torch.tensor([1.0] * 5 + [0.0] * 7))  # k <= 4.8
    assert torch.equal(hard_mask(12, 0.5), torch.tensor([1.0] * 7 + [0.0] * 5))  # k <= 6, inclusive
    assert torch.equal(hard_mask(4, 1.0), torch.ones(4))
    assert torch.equal(hard_mask(4, 0.0), torch.tensor([1.0, 0, 0, 0]))


def test_upstream_window_values_from_the_notes():
    xyz = upstream_window(12, 0, 500)
    assert torch.allclose(xyz[:8], torch.ones(8))
    assert abs(float(xyz[8]) - 0.345) < 1e-3
    assert torch.equal(xyz[9:], torch.zeros(3))
    assert torch.allclose(upstream_window(4, 0, 500), torch.tensor([1.0, 1.0, 0.905, 0.0]), atol=1e-3)


def test_upstream_progress_is_piecewise_constant_and_full_band_after_30_percent():
    progress = [upstream_progress(k, 500) for k in range(500)]
    assert progress[0] == progress[49] == 0.0
    assert progress[50] == progress[99] == pytest.approx(0.098)
    assert progress[100] == pytest.approx(0.198) and progress[150] == pytest.approx(0.298)
    assert progress[200] == pytest.approx(0.398)
    assert not torch.equal(upstream_window(12, 150, 500), torch.ones(12))  # 0.298 + 0.7 < 1
    assert torch.equal(upstream_window(12, 200, 500), torch.ones(12))
    assert upstream_progress(0, 500, alpha0=0.2) == pytest.approx(0.2)


def test_cosine_and_barf_windows():
    assert torch.equal(cosine_window(3, 0.0), torch.zeros(3))
    assert torch.allclose(cosine_window(3, 1.5), torch.tensor([1.0, 0.5, 0.0]))
    assert torch.equal(barf_window(10, 0, 100), torch.zeros(10))
    assert torch.allclose(barf_window(10, 50, 100), cosine_window(10, 5.0))
    assert torch.equal(barf_window(10, 100, 100), torch.ones(10))
    assert torch.allclose(barf_window(10, 30, 100, start=0.1, end=0.5), cosine_window(10, 5.0))


def test_band_schedule_dispatch_and_errors():
    assert torch.equal(BandSchedule().weights(12, 0), full_band(12))
    assert torch.equal(BandSchedule("tdlf", 500).weights(12, 60), truncated_hard_mask(12, 60, 500))
    assert torch.equal(BandSchedule("upstream", 500).weights(4, 0), upstream_window(4, 0, 500))
    assert torch.equal(BandSchedule("barf", 200).weights(6, 100), barf_window(6, 100, 200))
    with pytest.raises(ValueError, match="kind"):
        BandSchedule("cosine")
    with pytest.raises(ValueError, match="total"):
        truncated_hard_mask(12, 0, 0)
