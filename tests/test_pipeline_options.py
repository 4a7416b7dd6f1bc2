"""``[localiser.options]``: validation errors name the key; paths resolve from the config file;
the factory checks the pack against the config and sets the thread budget."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from latitude_edge.config import load_config
from latitude_edge.daemon import factory
from latitude_edge.daemon.localiser import Localiser
from latitude_edge.nerf import precision
from latitude_edge.refine import preset
from latitude_edge.pipeline import PipelineLocaliser, build_localiser, parse_options
from latitude_edge.pipeline.options import OPTION_KEYS
from test_pipeline_scene import GEO, one_torch_thread, scene  # noqa: F401


def _options(scene, **changes):
    table = {"map": str(scene.map_dir), "regressor": str(scene.regressor), **changes}
    return {k: v for k, v in table.items() if v is not None}


@pytest.mark.parametrize("changes, message", [
    ({"map": None}, r"\[localiser.options\] map: required"),
    ({"regressor": "nope.onnx"}, r"\[localiser.options\] regressor: .*nope.onnx is not a file"),
    ({"map": 3}, r"\[localiser.options\] map: expected a path string, got 3"),
    ({"tile_cache_mb": -1}, r"\[localiser.options\] tile_cache_mb: expected a positive number of MiB, got -1"),
    ({"prior_threads": 1.5}, r"\[localiser.options\] prior_threads: expected an integer >= 1, got 1.5"),
    ({"use_autopilot": "yes"}, r"\[localiser.options\] use_autopilot: expected true or false"),
    ({"speed": 1}, r"\[localiser.options\]: unknown key\(s\) \['speed'\]"),
    ({"refine_preset": "fast"}, r"\[localiser.options\] refine_preset: expected one of \['edge', 'paper', 'polished', 'robust', 'searched', 'thorough'\], got 'fast'"),
    ({"refine": {"stepz": 3}}, r"\[localiser.options\] refine: unknown key\(s\) \['stepz'\]"),
    ({"refine": {"steps": 0}}, r"\[localiser.options\] refine: refine.steps: expected an integer >= 1, got 0"),
    ({"refine": 5}, r"\[localiser.options\] refine: expected a table, got 5"),
    ({"tracker": {"max_rms": -1.0}}, r"\[localiser.options\] tracker: tracker.max_rms: expected a positive number"),
    ({"tracker": {"keyframe": {"levels": 3}}}, r"tracker.align.iterations: expected 3 entries"),
    ({"tracker": {"keyframe": {"sides": 3}}}, r"\[localiser.options\] tracker.keyframe: unknown key\(s\) \['sides'\]"),
    ({"tracker": {"keyframe": {"precision": "fp16"}}}, r"\[localiser.options\] tracker.keyframe.precision: expected one of float32, bfloat16, auto, got 'fp16'"),
    ({"tracker": {"renew_inline": True}}, r"\[localiser.options\] tracker.renew_inline: not an option"),
    ({"keyframe_appearance": "best"}, r"\[localiser.options\] keyframe_appearance: expected 'refined' or an embedding row index"),
    ({"keyframe_samples": [1, 2]}, r"\[localiser.options\] keyframe_samples: expected \[\] or \[coarse >= 2, fine >= 0\]"),
    ({"smoothing": {"time_constant_s": -1.0}}, r"\[localiser.options\] smoothing: smoothing.time_constant_s: expected a non-negative"),
    ({"smoothing": {"tau": 1.0}}, r"\[localiser.options\] smoothing: unknown key\(s\) \['tau'\]"),
    ({"trace": "trace.jsonl"}, r"\[localiser.options\] trace: expected a table with path"),
    ({"trace": {"path": "no/such/dir/trace.jsonl"}}, r"\[localiser.options\] trace.path: .*no/such/dir is not a directory"),
    ({"trace": {"path": "."}}, r"\[localiser.options\] trace.path: .* is a directory"),
    ({"trace": {"path": "t.jsonl", "max_mb": 0}}, r"\[localiser.options\] trace.max_mb: expected a positive number of MiB, got 0"),
])
def test_bad_options_name_the_key(scene, tmp_path, changes, message):
    with pytest.raises(ValueError, match=message):
        parse_options(_options(scene, **changes), tmp_path)


@pytest.mark.parametrize("native", [True, False])
def test_keyframe_precision_auto_follows_the_cpu_and_an_emulated_bfloat16_is_refused(scene, tmp_path, monkeypatch, native):
    monkeypatch.setattr(precision, "native_bfloat16", lambda: native)
    auto = parse_options(_options(scene, tracker={"keyframe": {"precision": "auto"}}), tmp_path)
    assert auto.tracker.keyframe.precision == ("bfloat16" if native else "float32")
    explicit = _options(scene, tracker={"keyframe": {"precision": "bfloat16"}})
    if native:
        assert parse_options(explicit, tmp_path).tracker.keyframe.precision == "bfloat16"
    else:
        with pytest.raises(ValueError, match=r"\[localiser.options\] tracker.keyframe.precision: bfloat16 was asked for, "
                                             r"but this CPU has no native bfloat16 .* use \"float32\" or \"auto\""):
            parse_options(explicit, tmp_path)
    assert parse_options(_options(scene), tmp_path).tracker.keyframe.precision == "float32"  # the default is exact


def test_launch_point_is_validated_and_becomes_the_first_prior(scene, tmp_path):
    from latitude_edge.frames import GeoReference
    from latitude_edge.pipeline.factory import LaunchPrior

    opts = parse_options(_options(scene, launch={"position_ned_m": [10.0, -20.0, -60.0], "yaw_deg": 90.0}), tmp_path)
    assert opts.launch == ((10.0, -20.0, -60.0), 90.0)
    for bad, message in (({"position_ned_m": [1.0, 2.0]}, "exactly position_ned_m"),
                         ({"position_ned_m": [1.0, 2.0], "yaw_deg": 0.0}, "position_ned_m: expected"),
                         ({"position_ned_m": [1.0, 2.0, 3.0], "yaw_deg": "north"}, "yaw_deg: expected")):
        with pytest.raises(ValueError, match=rf"\[localiser.options\] launch.*{message}"):
            parse_options(_options(scene, launch=bad), tmp_path)
    nadir = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    geo = GeoReference(47.0, 8.0, 400.0)
    c2w = LaunchPrior(opts.launch, geo, nadir, np.zeros(3)).predict(np.zeros((4, 4, 3), np.uint8)).c2w_metric
    np.testing.assert_allclose(geo.r_ned_drb @ c2w[:, 3], [10.0, -20.0, -60.0], atol=1e-12)
    body_x = geo.r_ned_drb @ c2w[:, :3] @ nadir.T[:, 0]  # the nose, in NED
    np.testing.assert_allclose(body_x, [0.0, 1.0, 0.0], atol=1e-12)  # heading 90 degrees: east


def test_defaults_and_overrides(scene, tmp_path, monkeypatch):
    monkeypatch.setattr(precision, "native_bfloat16", lambda: True)  # an explicit bfloat16 is taken where it is native
    opts = parse_options(_options(scene), tmp_path)
    assert (opts.tile_cache_bytes, opts.prior_threads, opts.torch_threads, opts.failures_before_relocalise) == (512 << 20, 1, 1, 2)
    assert opts.refine == preset("edge") and opts.keyframe_appearance == "refined" and opts.keyframe_samples is None
    assert opts.anchor_max_age_s == 120.0
    assert not opts.tracker.renew_inline and opts.tracker.keyframe.levels == 4 and opts.tracker.keyframe.precision == "float32"
    opts = parse_options(_options(scene, tile_cache_mb=1.5, refine_preset="paper", refine={"steps": 7, "appearance": "mean"},
                                  tracker={"renew_translation_m": 3.0, "gain_range": [0.5, 2.0],
                                           "keyframe": {"levels": 3, "precision": "bfloat16"}, "align": {"iterations": [1, 2, 3]}},
                                  keyframe_appearance=2, keyframe_samples=[8, 0]), tmp_path)
    assert opts.tile_cache_bytes == int(1.5 * (1 << 20))
    assert (opts.refine.steps, opts.refine.appearance, opts.refine.rays_per_step) == (7, "mean", 2048)  # paper preset
    assert opts.tracker.renew_translation_m == 3.0 and opts.tracker.gain_range == (0.5, 2.0)
    assert opts.tracker.align.iterations == (1, 2, 3) and opts.keyframe_appearance == 2 and opts.keyframe_samples == (8, 0)
    assert opts.tracker.keyframe.precision == "bfloat16"
    assert opts.smoothing.time_constant_s == 0.0 and opts.trace is None
    opts = parse_options(_options(scene, smoothing={"time_constant_s": 1.5}, trace={"path": "t.jsonl"}), tmp_path)
    assert opts.smoothing.time_constant_s == 1.5 and opts.trace == ((tmp_path / "t.jsonl").resolve(), 256.0)


def _write_config(directory, options: dict) -> str:
    """A TOML config with ``options`` as the [localiser.options] table (values JSON-compatible)."""
    lines = ["[geo_reference]", *(f"{k} = {json.dumps(v)}" for k, v in GEO.items()),
             "[localiser]", 'factory = "latitude_edge.pipeline:build_localiser"', "[localiser.options]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in options.items()]
    path = directory / "latitude-edge.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_relative_paths_resolve_from_the_config_file_and_the_factory_builds_a_localiser(scene, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # not the config's directory
    cfg = load_config(_write_config(scene.root, {"map": "map", "regressor": "regressor.onnx", "torch_threads": 1}))
    localiser = factory.build_localiser(cfg)
    try:
        assert isinstance(localiser, PipelineLocaliser) and isinstance(localiser, Localiser)
        assert localiser.options.map_dir == scene.map_dir.resolve() and torch.get_num_threads() == 1
    finally:
        localiser.close()


def test_factory_errors_name_the_file_and_key(scene, tmp_path):
    cfg = scene.config(tmp_path)
    bad_geo = dataclasses.replace(cfg, geo_reference=dataclasses.replace(cfg.geo_reference, latitude_deg=47.0))
    with pytest.raises(ValueError, match=r"latitude-edge.toml: \[geo_reference\]: differs from the geo_reference of the tile pack"):
        build_localiser(bad_geo)
    with pytest.raises(ValueError, match=r"keyframe_appearance: the map's cells have 3 appearance rows, got index 3"):
        build_localiser(scene.config(tmp_path, keyframe_appearance=3))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"latitude-edge.toml: .*empty.*manifest.json"):
        build_localiser(scene.config(tmp_path, map=str(tmp_path / "empty")))
    with pytest.raises(ValueError, match=r"latitude-edge.toml: .*manifest.json: not a loadable ONNX model"):
        build_localiser(scene.config(tmp_path, regressor=str(scene.map_dir / "manifest.json")))


def test_every_option_is_documented_and_the_example_shows_the_defaults(scene, tmp_path):
    root = Path(__file__).resolve().parents[1]
    example = (root / "deploy" / "latitude-edge.toml").read_text()
    docs = (root / "docs" / "daemon.md").read_text()
    for key in OPTION_KEYS:
        assert re.search(rf"^{key} = ", example, re.M) or f"[localiser.options.{key}]" in example, key
        assert f"`{key}`" in docs, key
    table = dict(load_config(root / "deploy" / "latitude-edge.toml").localiser.options)
    table.update(map=str(scene.map_dir), regressor=str(scene.regressor))
    assert parse_options(table, tmp_path) == parse_options(_options(scene), tmp_path)
