"""The refinement loop on the hand-built slab map (tests/test_refine_scene.py)."""

import numpy as np
import pytest

from latitude_edge.nerf.renderer import MapRenderer
from latitude_edge.refine import STOP_LOSS_PLATEAU, STOP_MAX_STEPS, STOP_POSE_CONVERGED, RefineConfig, method_config, pose_errors, refine_pose
from latitude_edge.refine.parametrisation import mean_pose
from latitude_edge.refine.start_search import turned
from test_refine_scene import (DIR_BANDS, XYZ_BANDS, build_renderer, gt_pose, observation, one_thread,  # noqa: F401
                               perturbed, scene_camera)

# Small budget: 128 rays x (16 + 16) samples per step.
FAST = RefineConfig(steps=60, rays_per_step=128, band_update_every=6, lr_decay_steps=15.0)
START = perturbed(gt_pose(), [1.5, -2.0, 1.5], [1.5, -1.0, 2.0])  # 2.9 m, 2.7 deg


class SpyRenderer(MapRenderer):
    """A MapRenderer that records what every render_pixels call was given."""

    def __init__(self, base: MapRenderer):
        super().__init__(base.model, base.normalisation, base.sampling)
        self.calls: list[dict] = []

    def render_pixels(self, camera, c2w_metric, uv, appearance, xyz_band_weights=None, dir_band_weights=None, cells=None):
        self.calls.append({"c2w": c2w_metric.detach().clone(), "xyz": xyz_band_weights, "dir": dir_band_weights,
                           "cells": cells, "frozen": not any(p.requires_grad for p in self.model.parameters()),
                           "training": self.model.training,
                           "samples": (self.sampling.coarse_samples, self.sampling.fine_samples)})
        return super().render_pixels(camera, c2w_metric, uv, appearance, xyz_band_weights, dir_band_weights, cells)

    def step_calls(self) -> list[dict]:
        return [c for c in self.calls if c["xyz"] is not None]


@pytest.fixture(scope="module")
def scene():
    renderer = build_renderer(coarse=16, fine=16)
    return renderer, observation(renderer)


def test_latitude_recovers_a_small_perturbation(scene):
    renderer, image = scene
    res = refine_pose(image, scene_camera(), START, renderer, FAST)
    dt0, dr0 = pose_errors(START, gt_pose())
    dt, dr = pose_errors(res.c2w, gt_pose())
    assert dt < 0.15 * dt0 and dr < 0.15 * dr0, (dt, dr)
    assert res.final_residual < 0.01 * res.initial_residual
    assert (res.stop_reason, res.steps, res.method) == (STOP_MAX_STEPS, 60, "tangent+tdlf")
    assert len(res.history.losses) == len(res.history.learning_rates) == 60 and res.wall_time_s > 0
    assert res.history.pose_steps == [-1] + list(range(9, 60, 10))
    assert np.allclose(res.history.poses[0], START) and np.allclose(res.history.poses[-1], res.c2w)
    assert res.history.learning_rates[0] == 0.01 and np.isclose(res.history.learning_rates[15], 0.008)
    assert res.to_dict()["history"]["poses"][0] == START.tolist()


def test_averaging_returns_the_mean_of_the_last_iterates(scene):
    renderer, image = scene
    cfg = FAST.replace(steps=30, pose_every=1)
    last = refine_pose(image, scene_camera(), START, renderer, cfg)
    averaged = refine_pose(image, scene_camera(), START, renderer, cfg.replace(average_last_steps=8))
    assert [np.allclose(a, b) for a, b in zip(averaged.history.poses, last.history.poses)] == [True] * 31
    assert np.allclose(averaged.c2w, mean_pose(last.history.poses[-8:]))
    assert not np.allclose(averaged.c2w, last.c2w) and "pose averaged over the last 8 steps" in averaged.notes
    assert "pose averaged" not in " ".join(last.notes)
    longer = refine_pose(image, scene_camera(), START, renderer, cfg.replace(average_last_steps=100))
    assert np.allclose(longer.c2w, mean_pose(last.history.poses[1:]))  # all 30 steps, not the initial pose


def test_band_weights_seen_per_step_follow_eq_10(scene):
    renderer, image = scene
    spy = SpyRenderer(renderer)
    cfg = FAST.replace(steps=20, band_update_every=5)
    res = refine_pose(image, scene_camera(), START, spy, cfg)
    steps = spy.step_calls()
    assert len(steps) == 20
    for i, call in enumerate(steps):
        alpha = (i // 5) * 5 / 20  # iteration / total, updated every 5 steps
        for seen, bands in ((call["xyz"], XYZ_BANDS), (call["dir"], DIR_BANDS)):
            alpha0 = 0.4 * bands  # 40 % of L
            expected = [1.0 if k <= (alpha + alpha0 / bands) * bands + 1e-9 else 0.0 for k in range(bands)]
            assert seen.tolist() == expected, (i, bands)
    assert res.history.xyz_bands_on[:5] == [3.0] * 5 and res.history.xyz_bands_on[-1] == 7.0
    assert res.history.dir_bands_on[0] == 1.0 and res.history.dir_bands_on[-1] == 2.0
    # the residuals before / after are rendered at full bandwidth
    assert sum(c["xyz"] is None for c in spy.calls) == 2


def test_full_bandwidth_methods_and_the_upstream_window(scene):
    renderer, image = scene
    spy = SpyRenderer(renderer)
    refine_pose(image, scene_camera(), START, spy, method_config("manifold", FAST.replace(steps=3)))
    assert all(c["xyz"].tolist() == [1.0] * XYZ_BANDS and c["dir"].tolist() == [1.0] * DIR_BANDS for c in spy.step_calls())
    spy.calls.clear()
    refine_pose(image, scene_camera(), START, spy, method_config("upstream", FAST.replace(steps=3)))
    first = spy.step_calls()[0]["xyz"]  # cosine window at 0.7 L = 4.9 bands
    assert first[:4].tolist() == [1.0] * 4 and 0.5 < float(first[4]) < 1 and first[5:].tolist() == [0.0, 0.0]


def test_field_is_frozen_in_eval_mode_during_and_restored_after(scene):
    renderer, image = scene
    model = renderer.model
    model.train()
    spy = SpyRenderer(renderer)
    a = refine_pose(image, scene_camera(), START, spy, FAST.replace(steps=5))
    assert all(c["frozen"] and not c["training"] for c in spy.calls)
    assert all(p.requires_grad and p.grad is None for p in model.parameters()) and model.training
    b = refine_pose(image, scene_camera(), START, renderer, FAST.replace(steps=5))
    assert a.history.losses == b.history.losses and np.array_equal(a.c2w, b.c2w)  # deterministic
    model.eval()


def test_inerf_baseline_optimises_raw_matrix_entries(scene):
    renderer, image = scene
    start = perturbed(gt_pose(), [0.0, 0.0, 0.0], [2.0, -1.5, 1.0])  # rotation only
    results = {}
    for method in ("manifold", "inerf"):
        spy = SpyRenderer(renderer)
        results[method] = refine_pose(image, scene_camera(), start, spy, method_config(method, FAST.replace(steps=30)))
        r = spy.step_calls()[-1]["c2w"][:, :3].numpy()
        results[method + "_orthonormality"] = np.abs(r.T @ r - np.eye(3)).max()
    assert results["manifold_orthonormality"] < 1e-9  # the twist always gives a rotation
    assert results["inerf_orthonormality"] > 1e-3  # the raw entries leave SO(3) while optimising
    final = results["inerf"].c2w[:, :3]
    assert np.allclose(final.T @ final, np.eye(3), atol=1e-9)  # projected back for the result
    dt, dr = pose_errors(results["manifold"].c2w, results["inerf"].c2w)
    assert dt > 0.05 or dr > 0.05  # genuinely different trajectories
    assert results["inerf"].method == "matrix+full"


def test_convergence_stops_after_the_band_schedule_has_opened(scene):
    renderer, image = scene
    cfg = FAST.replace(steps=40, band_update_every=4, convergence=True, converge_window=3,
                       converge_translation_m=5.0, converge_rotation_deg=5.0)
    res = refine_pose(image, scene_camera(), START, renderer, cfg)
    # full band from step 20 ((0.5 + 0.4) * 7 >= 6); 4 poses at full band -> stops after step 23
    assert (res.stop_reason, res.steps) == (STOP_POSE_CONVERGED, 24)
    assert res.history.xyz_bands_on[19] < 7 and res.history.xyz_bands_on[20] == 7
    assert res.history.pose_steps[-1] == 23
    res = refine_pose(image, scene_camera(), START, renderer, cfg.replace(min_steps=30))
    assert (res.stop_reason, res.steps) == (STOP_POSE_CONVERGED, 30)


def test_convergence_with_tight_thresholds_still_stops_early(scene):
    renderer, image = scene
    cfg = method_config("manifold", FAST.replace(steps=150, convergence=True, converge_window=10,
                                                converge_translation_m=0.02, converge_rotation_deg=0.02,
                                                converge_loss_rel=None))
    res = refine_pose(image, scene_camera(), START, renderer, cfg)
    assert res.stop_reason == STOP_POSE_CONVERGED and res.steps < 150
    assert pose_errors(res.c2w, gt_pose())[0] < 0.2


def test_loss_plateau_stops_when_the_loss_no_longer_falls(scene):
    renderer, image = scene
    cfg = method_config("manifold", FAST.replace(steps=100, convergence=True, converge_window=5,
                                                converge_translation_m=1e-9, converge_rotation_deg=1e-9,
                                                converge_loss_rel=0.9))
    res = refine_pose(image, scene_camera(), START, renderer, cfg)
    assert res.stop_reason == STOP_LOSS_PLATEAU and 10 <= res.steps < 100
    losses = res.history.losses
    assert np.mean(losses[-5:]) > 0.1 * np.mean(losses[-10:-5])


def test_appearance_modes(scene):
    renderer, _ = scene
    image = observation(renderer, appearance=1)  # brighter lighting: row 1 (a_0 = +0.6)
    at_gt = FAST.replace(steps=25, appearance_lr=0.05)
    best = refine_pose(image, scene_camera(), gt_pose(), renderer, at_gt.replace(appearance="best", steps=1))
    assert best.appearance["index"] == 1 and set(best.appearance["candidate_residuals"]) == {"0", "1", "2"}
    opt = refine_pose(image, scene_camera(), gt_pose(), renderer, at_gt)
    mean = refine_pose(image, scene_camera(), gt_pose(), renderer, at_gt.replace(appearance="mean"))
    assert opt.appearance["mode"] == "optimise" and opt.appearance["vector"][0] > 0.3  # moved from the mean, 0
    assert mean.appearance["vector"] == [0.0, 0.0]
    assert opt.final_residual < 0.5 * mean.final_residual
    with pytest.raises(ValueError, match=r"refine.appearance_index: expected an index in \[0, 3\)"):
        refine_pose(image, scene_camera(), gt_pose(), renderer, at_gt.replace(appearance="index", appearance_index=3))


def test_appearance_warm_up_fits_the_vector_before_the_pose_moves(scene):
    base, _ = scene
    renderer = SpyRenderer(base)
    image = observation(base, appearance=1)  # lit like row 1, started from the mean (row 0's lighting)
    config = FAST.replace(steps=1, appearance_lr=0.05)
    cold = refine_pose(image, scene_camera(), START, base, config)
    seen = []
    warm = refine_pose(image, scene_camera(), START, renderer, config.replace(appearance_warmup_steps=20),
                       progress=lambda step, loss: seen.append(step))
    assert seen == list(range(-20, 1))  # the warm-up's steps are reported too
    warm_up = renderer.step_calls()[:20]
    assert len(renderer.step_calls()) == 21 and all(np.allclose(c["c2w"].numpy(), START) for c in warm_up)
    assert warm.initial_residual < 0.7 * cold.initial_residual, (warm.initial_residual, cold.initial_residual)
    assert np.allclose(warm.history.poses[0], START) and warm.steps == 1
    with pytest.raises(ValueError, match="refine.appearance_warmup_steps: expected an integer >= 0"):
        FAST.replace(appearance_warmup_steps=-1)


def test_only_cells_near_the_estimate_are_rendered():
    renderer = build_renderer(cells=2, coarse=8, fine=8)  # centroids at back = -50 m and +50 m
    image = observation(renderer)
    counts = [0, 0]
    hooks = [cell.register_forward_hook(lambda *a, i=i: counts.__setitem__(i, counts[i] + 1))
             for i, cell in enumerate(renderer.model.cells)]
    try:
        res = refine_pose(image, scene_camera(), START, renderer, FAST.replace(steps=3, cell_radius_m=20.0))
        assert res.history.cells == [[1]] * 3 and counts[0] == 0 and counts[1] > 0
        res = refine_pose(image, scene_camera(), START, renderer, FAST.replace(steps=1, cell_radius_m=500.0))
        assert res.history.cells == [[0, 1]]
    finally:
        for h in hooks:
            h.remove()


def test_interest_regions_without_keypoints_fall_back_and_say_so(scene):
    renderer, _ = scene
    flat = np.full((30, 40, 3), 0.4, np.float32)
    res = refine_pose(flat, scene_camera(), START, renderer, FAST.replace(steps=1, sampling="interest_regions"))
    assert any("fell back to random" in n for n in res.notes)


@pytest.mark.parametrize("image, c2w, message", [
    (np.zeros((30, 41, 3), np.float32), START, r"image of shape \(30, 40, 3\)"),
    (np.zeros((30, 40, 3), np.uint8), START, "float32 image"),
    (np.full((30, 40, 3), 1.5, np.float32), START, "values in"),
    (np.zeros((30, 40, 3), np.float32), START[:, :3], r"\(3, 4\) metric c2w"),
    (np.zeros((30, 40, 3), np.float32), np.concatenate([2 * START[:, :3], START[:, 3:]], 1), "proper rotation"),
])
def test_bad_inputs_are_rejected(scene, image, c2w, message):
    with pytest.raises(ValueError, match=message):
        refine_pose(image, scene_camera(), c2w, scene[0], FAST)


def test_config_samples_override_the_maps_without_touching_it(scene):
    renderer, image = scene
    spy = SpyRenderer(renderer)
    refine_pose(image, scene_camera(), START, spy, FAST.replace(steps=2, coarse_samples=8, fine_samples=0))
    assert [c["samples"] for c in spy.calls] == [(8, 0)] * 4  # the subclass survived the override
    assert (spy.sampling.coarse_samples, spy.sampling.fine_samples) == (16, 16)


def test_precise_phase_renders_with_the_maps_samples(scene):
    renderer, image = scene
    spy = SpyRenderer(renderer)
    refine_pose(image, scene_camera(), START, spy, FAST.replace(steps=4, coarse_samples=8, fine_samples=0,
                                                                precise_from_step=2))
    # residual before, steps 0-1 with the config's samples, steps 2-3 and the residual after with the map's
    assert [c["samples"] for c in spy.calls] == [(16, 16), (8, 0), (8, 0), (16, 16), (16, 16), (16, 16)]
    with pytest.raises(ValueError, match="refine.precise_from_step: expected an integer >= 0"):
        FAST.replace(precise_from_step=-1)


def test_a_start_search_moves_where_the_adam_steps_begin(scene):
    """With the search on, the first Adam step renders at the searched turn of the start (the
    twist is still zero there) and a note says so; with it off, at the start itself."""
    renderer, image = scene
    start = turned(gt_pose(), 0.0, -4.0)  # looking 4 deg to the right of the truth
    cfg = method_config("manifold", FAST.replace(steps=2, start_search_deg=6.0, start_search_step_deg=2.0))
    spy = SpyRenderer(renderer)
    res = refine_pose(image, scene_camera(), start, spy, cfg)
    calls = spy.step_calls()  # 49 candidates, then the two Adam steps
    assert len(calls) == 49 + 2 and all(c["training"] is False and c["frozen"] for c in calls[:49])
    assert any("start search: turned the start by +0 deg pitch, +4 deg yaw" in n for n in res.notes), res.notes
    assert np.allclose(calls[49]["c2w"].numpy(), gt_pose(), atol=1e-9)
    off = SpyRenderer(renderer)
    res_off = refine_pose(image, scene_camera(), start, off, cfg.replace(start_search_deg=0.0))
    assert np.allclose(off.step_calls()[0]["c2w"].numpy(), start) and not any("start search" in n for n in res_off.notes)


def test_poll_runs_between_every_render_of_every_stage(scene):
    """The daemon's watchdog and shutdown rely on ``poll()``: with the start search, the appearance
    warm-up, Adam and the polish all on, no two field evaluations (a coarse and a fine pass make
    one render) come without a poll between them, and a poll that raises aborts the refinement."""
    renderer, image = scene
    cfg = FAST.replace(steps=3, start_search_deg=2.0, start_search_step_deg=2.0, appearance_warmup_steps=2,
                       polish_iterations=2, polish_appearance_iterations=1, polish_rays=1500, eval_rays=64)
    passes, polls = [], []
    hook = renderer.model.register_forward_pre_hook(lambda module, args: passes.append(len(polls)))
    try:
        res = refine_pose(image, scene_camera(), START, renderer, cfg, poll=lambda: polls.append(len(passes)))
    finally:
        hook.remove()
    assert any("start search" in n for n in res.notes) and any("polish" in n for n in res.notes), res.notes
    # passes[i]: polls before field pass i; 9 candidates + 2 residuals + 2 warm-up + 3 Adam renders,
    # and the polish's costs and 2 Jacobian chunks of its 1500 pixels per iteration
    per_gap = np.bincount(passes)
    assert per_gap[0] == 0 and per_gap.max() == 2 and len(polls) >= 9 + 2 + 2 + 3 + 2 * 2, (per_gap, len(polls))

    class Abort(Exception):
        pass

    for stop_at in (5, len(polls) - 2):  # in the search, in the polish
        seen = []

        def poll(seen=seen, stop_at=stop_at):
            seen.append(1)
            if len(seen) == stop_at:
                raise Abort
        with pytest.raises(Abort):
            refine_pose(image, scene_camera(), START, renderer, cfg, poll=poll)
        assert len(seen) == stop_at
