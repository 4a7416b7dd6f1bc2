"""Keyframe renders sized to a wall-clock budget: the patch count follows the recent cost per patch."""

import pytest

from latitude_edge.pipeline.render_budget import RenderBudget


def test_patches_follow_the_median_cost_per_patch_within_the_bounds():
    budget = RenderBudget(500.0, max_patches=32, min_patches=16, window=3)
    assert budget.patches() == 32  # nothing measured yet
    budget.record(32, 0.48)  # 15 ms a patch: 33 fit, capped at 32
    assert budget.patches() == 32
    budget.record(32, 0.80)  # a cell boundary: 25 ms a patch
    budget.record(32, 0.80)
    assert budget.patches() == 20  # median 25 ms -> 500 // 25
    for _ in range(3):
        budget.record(20, 1.40)  # a slow spell: 70 ms a patch
    assert budget.patches() == 16  # floor
    for _ in range(3):
        budget.record(16, 0.16)  # fast again: the window forgets
    assert budget.patches() == 32


def test_off_and_ignored_records():
    off = RenderBudget(0.0, max_patches=32, min_patches=16)
    off.record(32, 5.0)
    assert off.patches() == 32
    budget = RenderBudget(500.0, max_patches=32, min_patches=16)
    budget.record(0, 1.0)  # nothing rendered: no cost to learn from
    budget.record(32, 0.0)
    assert budget.patches() == 32


@pytest.mark.parametrize("args, match", [((-1.0, 32, 16), "non-negative"), ((float("nan"), 32, 16), "non-negative"),
                                         ((500.0, 16, 32), "min_patches <= max_patches"), ((500.0, 32, 0), "min_patches")])
def test_bad_settings(args, match):
    with pytest.raises(ValueError, match=match):
        RenderBudget(*args)
