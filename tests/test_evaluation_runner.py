"""Running planned trials on the tiny slab scene (latitude_edge.evaluation.runner / plan)."""

import io

import numpy as np
import pytest

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.images import undistort_image
from latitude_edge.evaluation.plan import ALPHA0S, plan_trials
from latitude_edge.evaluation.runner import STOP_PRIOR, TrialRunner, trial_config
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import RefineConfig, pose_errors
from test_evaluation_scene import NAMES, OffsetPrior, one_thread, write_scene  # noqa: F401 (fixture)

# 40 steps x 128 rays x (12 + 12) samples: a fraction of a second per trial.
FAST = RefineConfig(steps=40, rays_per_step=128, band_update_every=5, lr_decay_steps=15.0, pose_every=5)
OFFSET = np.array([0.0, 1.2, -1.6])  # the stand-in regressor's error: 2 m


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    map_dir, flight_dir = write_scene(tmp_path_factory.mktemp("eval_scene"))
    _, renderer = load_map(map_dir)
    dataset = load_dataset(flight_dir, ("test",))
    images = {r.name: dataset.load_rgb(r) for r in dataset.split("test")}
    truths = {r.name: r.c2w_metric for r in dataset.split("test")}
    return dataset, renderer, OffsetPrior(images, truths, OFFSET)


def test_undistort_image_moves_pixels_to_their_ideal_place():
    distorted = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0, (-0.25, 0.05, 0.002, -0.001))
    width, height = distorted.width, distorted.height
    u_raw = (np.arange(width) + 0.5) / width  # a horizontal ramp: the value is the raw pixel centre u / W
    raw = np.repeat(np.repeat(u_raw[None, :, None], height, 0), 3, 2).astype(np.float32)
    image, ideal = undistort_image(raw, distorted)
    assert ideal == PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0) and image.dtype == np.float32
    v, u = np.mgrid[8:40, 8:56]
    uv = np.stack([u.ravel() + 0.5, v.ravel() + 0.5], 1)  # ideal pixel centres away from the border
    expected = distorted.distort_points(uv)[:, 0] / width  # where each ideal pixel was in the raw image
    assert np.abs(image[v.ravel(), u.ravel(), 0] - expected).max() < 1e-3
    assert np.abs(image[..., 0] - raw[..., 0]).max() > 0.02  # it did move pixels
    same, camera = undistort_image(raw, ideal)
    assert same is raw and camera is ideal  # no distortion: untouched


def test_plan_pairs_methods_on_one_start_and_names_every_trial():
    specs = plan_trials(["I", "II", "III", "IV"], NAMES, NAMES[:2], seed=7)
    assert len(specs) == 4 * 3 + 2 * (2 * 4 * 3) + 2 * len(ALPHA0S)
    assert len({s.key for s in specs}) == len(specs)
    groups = {}
    for s in specs:
        groups.setdefault((s.table, s.condition if s.table != "IV" else "", s.image), set()).add(s.seed)
    assert all(len(seeds) == 1 for seeds in groups.values())  # one start per (table, condition, image)
    seeds = {s.seed for s in specs if s.table in ("II", "III")}
    assert len(seeds) == 2 * 4 * 2  # but different starts across images, levels and tables
    two = [s for s in specs if s.table == "II" and s.condition == "12 m"]
    assert {(s.translation_m, s.rotation_deg, s.method) for s in two} == {(12.0, 0.0, m) for m in ("inerf", "manifold", "latitude")}
    assert {s.alpha0 for s in specs if s.table == "IV"} == set(ALPHA0S)
    assert plan_trials(["II"], NAMES, NAMES[:2], seed=7)[0].seed != plan_trials(["II"], NAMES, NAMES[:2], seed=8)[0].seed
    with pytest.raises(ValueError, match="tables"):
        plan_trials(["V"], NAMES, NAMES, seed=0)
    only = plan_trials(["I"], NAMES, [], seed=7, table_one_methods=("regressor",))
    assert [(s.method, s.image) for s in only] == [("regressor", n) for n in NAMES]
    assert [s.seed for s in only] == [s.seed for s in specs if s.table == "I" and s.method == "regressor"]
    with pytest.raises(ValueError, match="table_one_methods"):
        plan_trials(["I"], NAMES, [], seed=0, table_one_methods=("manifold",))


def test_trial_config_switches_method_seed_and_alpha0():
    spec = [s for s in plan_trials(["IV"], NAMES, NAMES[:1], seed=0) if s.alpha0 == 0.1][0]
    c = trial_config(spec, FAST)
    assert (c.parametrisation, c.schedule, c.alpha0, c.seed, c.steps) == ("tangent", "tdlf", 0.1, spec.seed, 40)
    inerf = [s for s in plan_trials(["II"], NAMES, NAMES[:1], seed=0) if s.method == "inerf"][0]
    c = trial_config(inerf, FAST)
    assert (c.parametrisation, c.schedule, c.alpha0) == ("matrix", "full", None)


def test_table_one_starts_every_method_from_the_prior(scene):
    dataset, renderer, prior = scene
    specs = plan_trials(["I"], NAMES[:2], [], seed=0)
    log = io.StringIO()
    records = TrialRunner(dataset, renderer, FAST, prior, progress=log).run(specs)
    assert prior.calls == 2  # once per image, shared by its three rows
    for r in records:
        truth = dataset.record(r.spec.image).c2w_metric
        assert np.allclose(r.c2w_true, truth)
        assert np.allclose(np.asarray(r.c2w_initial)[:, 3], truth[:, 3] + OFFSET)
        assert r.initial_translation_m == pytest.approx(2.0) and r.initial_rotation_deg == pytest.approx(0.0, abs=1e-6)
    regressor = [r for r in records if r.spec.method == "regressor"]
    assert all(r.stop_reason == STOP_PRIOR and r.steps == 0 and r.c2w_final == r.c2w_initial for r in regressor)
    assert all(r.final_translation_m == r.initial_translation_m and not r.curve.losses for r in regressor)
    ours = [r for r in records if r.spec.method == "latitude"]
    assert all(r.final_translation_m < 0.5 * r.initial_translation_m for r in ours), [r.final_translation_m for r in ours]
    assert log.getvalue().count("eval [") == len(specs) and "eta" in log.getvalue()


def test_ablation_trials_start_at_the_requested_error_and_record_curves(scene):
    dataset, renderer, _ = scene
    specs = [s for s in plan_trials(["II", "III"], [], NAMES[1:2], seed=3) if s.condition in ("4 m", "4 deg")]
    records = TrialRunner(dataset, renderer, FAST, progress=io.StringIO()).run(specs)
    by = {(r.spec.table, r.spec.method): r for r in records}
    for r in records:
        t, rot = (4.0, 0.0) if r.spec.table == "II" else (0.0, 4.0)
        assert (r.initial_translation_m, r.initial_rotation_deg) == (pytest.approx(t, abs=1e-9), pytest.approx(rot, abs=1e-6))
        assert pose_errors(np.asarray(r.c2w_final), np.asarray(r.c2w_true)) == (r.final_translation_m, r.final_rotation_deg)
        c = r.curve
        assert len(c.losses) == r.steps and c.pose_steps[0] == -1 and c.pose_steps[-1] == r.steps - 1
        assert c.translation_m[0] == pytest.approx(r.initial_translation_m) and c.translation_m[-1] == r.final_translation_m
        assert r.final_residual is not None and r.seconds > 0
    for table in ("II", "III"):  # one start for the three methods
        starts = [np.asarray(by[(table, m)].c2w_initial) for m in ("inerf", "manifold", "latitude")]
        assert all(np.array_equal(starts[0], s) for s in starts[1:])
    assert by[("II", "latitude")].final_translation_m < 0.5 * 4.0  # refined against the right image


def test_done_trials_are_reused_not_rerun(scene):
    dataset, renderer, prior = scene
    specs = plan_trials(["I"], NAMES[:1], [], seed=0)
    runner = TrialRunner(dataset, renderer, FAST, prior, progress=io.StringIO())
    first = runner.run(specs[:1])
    new = []
    log = io.StringIO()
    again = TrialRunner(dataset, renderer, FAST, prior, progress=log).run(specs[:1], {specs[0].key: first[0]}, new.append)
    assert again[0] is first[0] and new == [] and "1 of 1 trials already done" in log.getvalue()
    with pytest.raises(ValueError, match="regressor"):
        TrialRunner(dataset, renderer, FAST, None, progress=io.StringIO()).run(specs[:1])
