"""Survey / test-flight planning and the ``synth`` command end to end (small city)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.sim.city import City
from latitude_edge.sim.lighting import Lighting
from latitude_export.cli import main
from latitude_export.commands.synth import SYNTH_GEO_REFERENCE, synthesise
from latitude_export.dataset_writer import UPSTREAM_FAR, normalisation_for_poses
from latitude_export.survey import CLEARANCE_M, PRESETS, Shot, camera_rotation, ground_reach_m, plan_survey, plan_test_flight


@pytest.fixture(scope="module")
def small_city() -> City:
    return City.generate(0, "small")


@pytest.fixture(scope="module")
def default_city() -> City:
    return City.generate(0, "default")


def _tilt_deg(c2w: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(-c2w[0, 2], -1, 1)))


def _optical_heading(c2w: np.ndarray) -> float:
    """Compass bearing of the image-up (nadir) or viewing (oblique) direction, radians in [0, 2pi)."""
    v = c2w[:, 1] if _tilt_deg(c2w) < 10 else -c2w[:, 2]
    return math.atan2(v[1], -v[2]) % (2 * math.pi)


def test_camera_rotation_axes():
    r = camera_rotation(0.0, 0.0)  # nadir, image top to the north
    assert np.allclose(r[:, 0], [0, 1, 0]) and np.allclose(r[:, 1], [0, 0, -1]) and np.allclose(r[:, 2], [-1, 0, 0])
    r = camera_rotation(math.pi / 2, math.radians(30))  # oblique toward the east
    assert np.allclose(-r[:, 2], [math.cos(math.radians(30)), math.sin(math.radians(30)), 0])
    assert r[0, 1] < 0  # image up points upward
    assert np.allclose(r.T @ r, np.eye(3)) and np.isclose(np.linalg.det(r), 1)


def test_ground_reach_of_a_nadir_camera():
    preset = PRESETS["small"]
    cam = preset.camera()
    c2w = np.concatenate([camera_rotation(0.3, 0.0), [[-50.0], [1.0], [2.0]]], axis=1)
    shot = Shot("000000", "train", c2w, Lighting(), 0.0, "x.png")
    corner = np.array([cam.cx / cam.fx, cam.cy / cam.fy, 1.0])
    assert ground_reach_m([shot], cam) == pytest.approx(50.0 * np.linalg.norm(corner))


def test_default_survey_size_altitudes_and_views(default_city):
    preset = PRESETS["default"]
    shots = plan_survey(default_city, preset, 0)
    splits = [s.split for s in shots]
    assert splits.count("train") >= 200 and splits.count("val") >= 20
    assert (preset.width, preset.height) == (480, 240) and preset.width % 4 == 0 and preset.height % 4 == 0
    cam = preset.camera()
    assert math.isclose(2 * math.degrees(math.atan(cam.width / 2 / cam.fx)), 70.0) and (cam.cx, cam.cy) == (240, 120)
    t = np.stack([s.c2w[:, 3] for s in shots])
    alt = -t[:, 0]
    assert alt.min() >= 40 and alt.max() <= 92
    assert len(np.unique(np.round(alt / 20))) >= 3  # several layers
    ground = default_city.height_at(t[:, 1], t[:, 2])
    assert np.all(alt - ground >= CLEARANCE_M - 1e-9)
    tilts = np.array([_tilt_deg(s.c2w) for s in shots])
    assert np.abs(tilts - [s.tilt_deg for s in shots]).max() < 6.0  # jitter only
    nadir, oblique = tilts < 8, (tilts > 25) & (tilts < 50)
    assert nadir.mean() > 0.25 and oblique.mean() > 0.4 and (nadir | oblique).all()
    headings = np.array([_optical_heading(s.c2w) for s in shots])
    for mask in (nadir, oblique):
        assert len(np.unique((headings[mask] // (math.pi / 2)).astype(int))) == 4  # every quadrant
    for s in shots:
        r = s.c2w[:, :3]
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12) and np.linalg.det(r) > 0


def test_val_images_spread_over_area_and_layers(default_city):
    shots = plan_survey(default_city, PRESETS["default"], 0)
    val = np.stack([s.c2w[:, 3] for s in shots if s.split == "val"])
    extent = default_city.extent_m
    assert np.ptp(val[:, 1]) > extent and np.ptp(val[:, 2]) > extent
    assert len({s.original_name.split("_")[1] for s in shots if s.split == "val"}) == 3


def test_oblique_views_look_at_the_city(small_city):
    for s in plan_survey(small_city, PRESETS["small"], 3):
        if s.tilt_deg > 0:
            d = -s.c2w[:, 2]
            hit = s.c2w[:, 3] + d * (-s.c2w[0, 3] / d[0])
            assert np.abs(hit[1:]).max() < small_city.extent_m * 1.1


def test_planning_is_deterministic_per_seed(small_city):
    preset = PRESETS["small"]
    a, b, c = (plan_survey(small_city, preset, seed) for seed in (5, 5, 6))
    assert all(np.array_equal(x.c2w, y.c2w) and x.lighting == y.lighting for x, y in zip(a, b))
    assert not np.allclose(np.stack([x.c2w for x in a]), np.stack([x.c2w for x in c]))
    small = [s.split for s in a]
    assert (small.count("train"), small.count("val")) == (42, 6) and (preset.width, preset.height) == (160, 80)


def test_test_flight_differs_from_survey_and_fits_its_normalisation(default_city):
    preset = PRESETS["default"]
    survey = plan_survey(default_city, preset, 0)
    test = plan_test_flight(default_city, preset, 0)
    assert len(test) == preset.test_count and {s.split for s in test} == {"test"}
    norm = normalisation_for_poses(np.stack([s.c2w for s in survey]))
    assert np.abs(norm.pose_to_normalised(np.stack([s.c2w for s in test]))).max() <= 1.0
    # lines are diagonal (the survey's are along y or z) ...
    t = np.stack([s.c2w[:, 3] for s in test])
    step = np.diff(t[:, 1:], axis=0)
    step = step[np.linalg.norm(step, axis=1) > 10]
    angle = np.degrees(np.arctan2(np.abs(step[:, 0]), np.abs(step[:, 1])))
    assert np.all((angle > 20) & (angle < 70))
    # ... at altitudes between the survey layers, under test-kind lighting
    layers = np.array(preset.altitudes_m)
    assert all(np.abs(layers - a).min() >= 8 for a in preset.test_altitudes_m)
    assert {s.lighting for s in test}.isdisjoint({s.lighting for s in survey})


@pytest.fixture(scope="module")
def small_synth(tmp_path_factory):
    """A thinned small survey and test flight of city 0 (rendered once for the module)."""
    root = tmp_path_factory.mktemp("synth")
    log = io.StringIO()
    survey = synthesise(0, "small", root / "survey", max_images=4, supersample=1, progress=log)
    test = synthesise(0, "small", root / "test", kind="test-flight", like=root / "survey", max_images=2, supersample=1, progress=log)
    return survey.dataset, test.dataset, log.getvalue()


def test_synth_survey_loads_with_reader(small_synth, small_city):
    survey, _, log = small_synth
    assert len(survey.split("train")) >= 4 and len(survey.split("val")) >= 1
    assert "synth: " in log and "images/s" in log and "ETA" in log
    again = load_dataset(survey.root)
    assert [r.name for r in again] == [r.name for r in survey]
    assert survey.geo_reference.to_dict() == SYNTH_GEO_REFERENCE.to_dict()
    assert (survey.side.city_seed, survey.side.city_preset, survey.side.kind) == (0, "small", "survey")
    top, ground = survey.ray_altitude_range_m
    assert top < -small_city.max_height_m and ground > 0
    assert (survey.root / "preview.png").is_file()
    # each image's capture group is its flight line, and a line shares one lighting
    lines = (line.split(",") for line in (survey.root / "mappings.txt").read_text().split())
    originals = {meta[:-len(".pt")]: orig for orig, meta in lines}
    groups = survey.side.capture_groups
    assert set(groups) == {r.name for r in survey}
    assert all(originals[stem].startswith(f"survey_{group}_shot") for stem, group in groups.items())
    lighting: dict[str, set[str]] = {}
    for r in survey:
        lighting.setdefault(groups[r.name], set()).add(json.dumps(r.lighting, sort_keys=True))
    assert all(len(v) == 1 for v in lighting.values())
    for r in survey:
        rgb, depth = survey.load_rgb(r), survey.load_depth(r)
        assert rgb.shape == (80, 160, 3) and depth.shape == (80, 160)
        assert rgb.std() > 0.02  # not a blank frame
        assert Lighting.from_dict(r.lighting).shadows is False
        assert np.abs(r.c2w_normalised).max() <= 1.0
        assert depth[np.isfinite(depth)].max() <= UPSTREAM_FAR * survey.normalisation.pose_scale_factor
        # depth is the distance along each pixel's ray: the hit points lie on the city's surfaces
        c2w = torch.tensor(r.c2w_metric)
        o, d = r.camera.rays(c2w)
        t = torch.tensor(depth.reshape(-1), dtype=torch.float64)
        hit = torch.isfinite(t)
        p = (o[hit] + d[hit] * t[hit, None]).numpy()
        surface = small_city.height_at(p[:, 1], p[:, 2])
        assert np.median(np.abs(-p[:, 0] - surface)) < 0.5
        assert np.all(-p[:, 0] > -0.5)


def test_synth_test_flight_shares_the_survey_normalisation(small_synth):
    survey, test, _ = small_synth
    assert {r.split for r in test} == {"test"} and all(r.appearance_index is None for r in test)
    assert test.side.kind == "test-flight"
    assert np.array_equal(test.normalisation.origin_drb, survey.normalisation.origin_drb)
    assert test.normalisation.pose_scale_factor == survey.normalisation.pose_scale_factor
    assert load_dataset(test.root, ("test",)).appearance_count == 0


def test_synth_command_refuses_bad_arguments(small_synth, tmp_path, capsys):
    survey, _, _ = small_synth
    assert main(["synth", "--preset", "small", "--kind", "test-flight", "--out", str(tmp_path / "t")]) == 2
    assert "needs --like" in capsys.readouterr().err
    assert main(["synth", "--preset", "small", "--seed", "1", "--kind", "test-flight", "--like", str(survey.root),
                 "--out", str(tmp_path / "t")]) == 2
    assert "expected a survey of seed 1 (small)" in capsys.readouterr().err
    assert main(["synth", "--preset", "small", "--out", str(survey.root)]) == 2
    assert "not empty" in capsys.readouterr().err
