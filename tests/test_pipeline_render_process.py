"""The keyframe render process: the same pixels as in the daemon, its errors, its restart and its wire format."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from latitude_edge.maps.manifest import TilePackError
from latitude_edge.maps.tile_pack import TileStore
from latitude_edge.pipeline.keyframes import field_pixels
from latitude_edge.pipeline.map_view import MapView
from latitude_edge.pipeline.render_process import (RenderProcess, RenderProcessError, RenderServerSettings, read_message,
                                                   write_message)
from test_pipeline_scene import CAMERA, PATH, one_torch_thread, scene  # noqa: F401

SAMPLES = (12, 12)


@pytest.fixture(scope="module")
def process(scene):  # noqa: F811
    client = RenderProcess(RenderServerSettings(scene.map_dir, 1 << 30, 400.0, SAMPLES, 1))
    yield client
    client.close()


def _local(scene, tiles, appearance, precision):  # noqa: F811
    view = MapView(TileStore(scene.map_dir, 1 << 30), 400.0, SAMPLES)
    return field_pixels(view.renderers(tiles)[1], CAMERA, PATH[0], appearance, precision)


@pytest.mark.parametrize("appearance", [1, "vector"])
@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_the_process_renders_the_pixels_the_daemon_would(scene, process, appearance, precision):  # noqa: F811
    if appearance == "vector":
        appearance = torch.linspace(-0.2, 0.3, TileStore(scene.map_dir, 1 << 30).description.fields[0].appearance_dim)
    tiles = MapView(TileStore(scene.map_dir, 1 << 30), 400.0, SAMPLES).tiles_near(CAMERA, PATH[0], 4.0)
    uv = np.random.default_rng(0).uniform([0.0, 0.0], [CAMERA.width, CAMERA.height], (50, 2))
    rgb, depth = process.render_pixels(tiles, CAMERA, PATH[0], uv, appearance, precision)
    ref_rgb, ref_depth = _local(scene, tiles, appearance, precision)(uv)
    assert rgb.shape == (50, 3) and depth.shape == (50,) and np.all(np.isfinite(depth))
    np.testing.assert_array_equal(rgb, ref_rgb)
    np.testing.assert_array_equal(depth, ref_depth)


def test_a_tile_error_names_the_tile_and_the_process_goes_on(scene, process):  # noqa: F811
    uv = np.array([[10.5, 10.5]])
    with pytest.raises(TilePackError, match=r"unknown tile id\(s\) \['n9_e9'\]"):
        process.render_pixels(["n9_e9"], CAMERA, PATH[0], uv, 1, "float32")
    with pytest.raises(RenderProcessError, match="ValueError"):  # any other failure: its type and message
        process.render_pixels(["n0_e0"], CAMERA, PATH[0], uv, 1, "float16")
    restarts = process.restarts
    assert process.render_pixels(["n0_e0"], CAMERA, PATH[0], uv, 1, "float32")[0].shape == (1, 3)
    assert process.restarts == restarts


def test_load_opens_the_tiles_and_names_a_bad_one(scene, process):  # noqa: F811
    process.load(["n0_e0"])
    with pytest.raises(TilePackError, match="n9_e9"):
        process.load(["n9_e9"])


def test_a_dead_process_is_restarted_on_the_next_request(scene, process):  # noqa: F811
    uv = np.array([[20.5, 30.5], [40.5, 12.5]])
    before = process.render_pixels(["n0_e0"], CAMERA, PATH[0], uv, 1, "float32")
    cpu = process.cpu_s
    process._proc.kill()
    process._proc.wait()
    after = process.render_pixels(["n0_e0"], CAMERA, PATH[0], uv, 1, "float32")
    assert process.restarts == 1 and process.cpu_s >= cpu > 0
    np.testing.assert_array_equal(before[0], after[0])


def test_the_wire_format_round_trips_and_refuses_truncated_messages():
    stream = io.BytesIO()
    a, b = np.arange(6.0).reshape(3, 2), np.array([1.5, -2.0])
    write_message(stream, {"ok": True, "n": 3}, (a, b))
    raw = stream.getvalue()
    header, payload = read_message(io.BytesIO(raw))
    assert header == {"ok": True, "n": 3, "payload_bytes": 64}
    np.testing.assert_array_equal(np.frombuffer(payload, "<f8"), np.concatenate([a.ravel(), b]))
    assert read_message(io.BytesIO(b"")) is None  # a clean end
    for cut in (4, 12, len(raw) - 1):
        with pytest.raises(RenderProcessError, match="truncated"):
            read_message(io.BytesIO(raw[:cut]))
    with pytest.raises(RenderProcessError, match="malformed header"):
        read_message(io.BytesIO(len(b"{}").to_bytes(8, "little") + b"{}"))
