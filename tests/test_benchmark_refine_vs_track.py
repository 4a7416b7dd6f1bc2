"""``bench refine-vs-track``, ``bench flops`` and ``bench all`` on the tiny slab map: a short video
flight (64 x 48, 1.1 m and 0.5 degrees between frames) written next to the evaluation scene's map."""

from __future__ import annotations

import json

import pytest

from latitude_edge.benchmark.flops import refinement_cost
from latitude_edge.camera import PinholeCamera
from latitude_edge.cli import main
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import RefineConfig
from latitude_export.dataset_writer import DatasetWriter
from test_benchmark_flight import synthetic_report
from test_evaluation_scene import one_thread, slab_renderer, write_scene  # noqa: F401 (fixture)
from test_refine_scene import c2w_at

CAMERA = PinholeCamera(64, 48, 58.0, 58.0, 32.0, 24.0)
FLIGHT = [c2w_at([-40.0, 5.0 + 0.5 * k, 8.0 + 1.0 * k], yaw_deg=10.0 + 0.5 * k) for k in range(4)]
ARGS = ["--frames", "4", "--steps", "3", "--track-levels", "3", "--start-translation-m", "1", "--start-rotation-deg", "1",
        "--seed", "3"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    map_dir, _ = write_scene(root)
    renderer = slab_renderer()
    writer = DatasetWriter(root / "video", renderer.normalisation)
    for k, c2w in enumerate(FLIGHT):
        writer.add(f"{k:06d}", "test", CAMERA, c2w, renderer.render_image(CAMERA, c2w, 1)[0])
    writer.close()
    return map_dir, root / "video"


@pytest.fixture(scope="module")
def report(scene, tmp_path_factory):
    map_dir, video = scene
    out = tmp_path_factory.mktemp("bench_report")
    code = main(["bench", "refine-vs-track", "--map", str(map_dir), "--data", str(video), *ARGS, "--report", str(out)])
    assert code == 0
    return out


def test_refine_vs_track_writes_both_rows(scene, report):
    doc = json.loads((report / "bench_refine-vs-track.json").read_text())
    assert doc["mode"] == "refine-vs-track" and doc["camera"] == "64x48" and len(doc["frames"]) == 4
    refine, track = doc["refine"], doc["track"]
    assert refine["poses"] == 4 and track["frames"] == 3 and doc["frames"][0]["track"] is None
    config = RefineConfig.from_dict(doc["settings"]["refine"])
    _, renderer = load_map(scene[0])
    cell = renderer.model.cells[0].config
    for f in doc["frames"]:
        r = f["refine"]
        assert r["initial_translation_m"] == pytest.approx(1.0) and r["initial_rotation_deg"] == pytest.approx(1.0)
        assert 1 <= r["steps"] <= 3 and r["seconds"] > 0
        # one cell: the hooks counted exactly the nominal samples (steps forward + backward, two residual renders)
        assert r["flops"] == refinement_cost(cell, config, renderer.sampling, steps=r["steps"]).flops_per_pose
    tracked = [f["track"] for f in doc["frames"][1:]]
    assert track["accepted"] == sum(t["ok"] for t in tracked) >= 1
    assert track["renewals"] == sum(t["renewed"] for t in tracked)
    assert all(t["flops"] > 0 and t["seconds"] > 0 and t["translation_m"] < 5.0 for t in tracked if t["ok"])
    assert track["seconds_with_renewals_mean"] >= track["seconds_mean"] > 0 and track["keyframe_rays_mean"] > 0
    assert doc["speed_ratio"]["per_frame"] == pytest.approx(refine["seconds_mean"] / track["seconds_mean"])
    assert doc["motion"]["translation_m"]["median"] == pytest.approx((0.5 ** 2 + 1.0) ** 0.5, rel=1e-3)
    published = doc["paper_cost"][2]
    assert published["passes"] == 3 and published["flops_per_pose"] == pytest.approx(2.86e15, rel=2e-3)
    md = (report / "bench_refine-vs-track.md").read_text()
    assert "| TDLF refinement (3 steps max, from 1 m / 1 deg) | 4 | 4 |" in md
    assert "| tracking from the previous frame's pose | 3 |" in md and "### Per frame" in md and "### Speed ratio" in md
    assert doc["track_appearance"]["mode"] == "optimise"  # the first frame's refined appearance vector
    assert (report / "bench_refine-vs-track.png").read_bytes()[:4] == b"\x89PNG"


def test_frames_are_far_apart_in_the_evaluation_flight(scene, tmp_path, capsys):
    map_dir, _ = scene
    flight = map_dir.parent / "flight"  # 4.3 m and 3 degrees between frames: the tracker's gate is 5 m
    args = ["bench", "refine-vs-track", "--map", str(map_dir), "--data", str(flight), "--frames", "2", "--steps", "1",
            "--track-levels", "2", "--track-patches", "64"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "bench refine [2/2]" in captured.err and "bench track [1/1]" in captured.err
    assert "| tracking from the previous frame's pose | 1 |" in captured.out


@pytest.mark.parametrize("extra, message", [
    (["--frames", "1"], "frames: expected an integer >= 2"), (["--split", "train"], "split directory"),
    (["--steps", "0"], "--steps"), (["--track-levels", "0"], "--track-levels"),
])
def test_bad_options_are_named(scene, capsys, extra, message):
    map_dir, video = scene
    assert main(["bench", "refine-vs-track", "--map", str(map_dir), "--data", str(video), *extra]) == 2
    assert message in capsys.readouterr().err


def test_a_missing_map_is_named(scene, tmp_path, capsys):
    assert main(["bench", "refine-vs-track", "--map", str(tmp_path), "--data", str(scene[1])]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_all_runs_what_is_given_and_compares_with_the_limit(scene, report, tmp_path, capsys):
    demo = tmp_path / "report.json"
    demo.write_text(json.dumps(synthetic_report()))
    out = tmp_path / "all"
    argv = ["bench", "all", "--map", str(scene[0]), "--refine-vs-track", str(report / "bench_refine-vs-track.json"),
            "--report-json", str(demo), "--matmul-seconds", "0.01", "--report", str(out)]
    assert main(argv) == 0
    doc = json.loads((out / "bench_all.json").read_text())
    assert list(doc["results"]) == ["flops", "flight"]
    assert any("prior skipped" in n for n in doc["notes"]) and any("refine-vs-track skipped" in n for n in doc["notes"])
    flops = doc["results"]["flops"]
    limit = max(r["gflops"] for r in flops["matmul"] if r["threads"] == 1)
    assert flops["limits"]["limit"]["gflops"] == limit and {r["threads"] for r in flops["matmul"]} == {1, 2}
    rows = {r["what"]: r for r in flops["limits"]["rows"]}
    measured = rows["TDLF pose (measured, mean)"]
    rvt = json.loads((report / "bench_refine-vs-track.json").read_text())
    assert measured["flops"] == rvt["refine"]["flops_per_pose"] and measured["seconds"] == rvt["refine"]["seconds_mean"]
    assert measured["fraction_of_limit"] == pytest.approx(measured["flops"] / measured["seconds"] * 1e-9 / limit)
    assert all(r["seconds_at_limit"] == pytest.approx(r["flops"] / (limit * 1e9)) for r in rows.values())
    assert rows["TDLF pose, paper preset, upstream 8x256 field as published"]["flops"] == pytest.approx(2.86e15, rel=2e-3)
    md = (out / "bench_all.md").read_text()
    assert "## bench flops" in md and "## bench flight" in md and "fraction of the limit" in md
    for name in ("bench_flops.json", "bench_flops.md", "bench_flops.png", "bench_flight.json", "bench_flight.png"):
        assert (out / name).stat().st_size > 0, name
    capsys.readouterr()
    assert main(["bench", "flops", "--refine-vs-track", str(out / "bench_flight.json"), "--matmul-seconds", "0.01"]) == 2
    assert "key 'mode': expected 'refine-vs-track'" in capsys.readouterr().err


def _daemon_config(path, map_dir, tracker: str = "") -> None:
    """A daemon config for ``map_dir`` (the regressor file is only checked to exist)."""
    (path.parent / "regressor.onnx").write_bytes(b"not read by the bench")
    path.write_text(f'[geo_reference]\nlatitude_deg = 47.0\nlongitude_deg = 8.0\n[localiser]\nfactory = "x:y"\n'
                    f'[localiser.options]\nmap = "{map_dir}"\nregressor = "regressor.onnx"\n{tracker}')


def test_with_a_daemon_config_the_tracker_gets_its_options_and_a_simulated_autopilot(scene, tmp_path):
    map_dir, video = scene
    config = tmp_path / "daemon.toml"
    _daemon_config(config, map_dir, "[localiser.options.tracker]\ngate_translation_m = 2.5\nheight_prior_m = 0.4\n"
                                    "[localiser.options.tracker.keyframe]\nlevels = 3\n"
                                    "[localiser.options.tracker.align]\niterations = [6, 6, 8]\n")
    out = tmp_path / "out"
    args = ["--frames", "4", "--steps", "3", "--start-translation-m", "1", "--start-rotation-deg", "1", "--seed", "3"]
    assert main(["bench", "refine-vs-track", "--map", str(map_dir), "--data", str(video), *args, "--config", str(config),
                 "--report", str(out)]) == 0
    doc = json.loads((out / "bench_refine-vs-track.json").read_text())
    settings = doc["settings"]
    assert settings["tracker"]["gate_translation_m"] == 2.5 and settings["tracker"]["height_prior_m"] == 0.4
    assert settings["autopilot"]["attitude_noise_deg"] > 0 and any("simulated from the true poses" in n for n in doc["notes"])
    assert doc["track"]["accepted"] == 3 and doc["track"]["translation_m"]["max"] < 0.5


def test_a_daemon_config_excludes_the_tracker_flags(scene, tmp_path, capsys):
    map_dir, video = scene
    config = tmp_path / "daemon.toml"
    _daemon_config(config, map_dir)
    argv = ["bench", "refine-vs-track", "--map", str(map_dir), "--data", str(video), "--config", str(config)]
    assert main([*argv, "--track-levels", "3"]) == 2
    assert "not with --config" in capsys.readouterr().err
    config.write_text("[localiser]\n")
    assert main(argv) == 2
    assert f"--config {config}" in capsys.readouterr().err
