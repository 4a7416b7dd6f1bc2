"""Daemon TOML config: the example file, defaults, and errors that name the file and key."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from latitude_edge.config import (
    ConfigError,
    DaemonConfig,
    MAX_POSE_RATE_HZ,
    config_from_dict,
    load_config,
)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "deploy" / "latitude-edge.toml"
MINIMAL = {"geo_reference": {"latitude_deg": 47.0, "longitude_deg": 8.0}, "localiser": {"factory": "m:f"}}


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "daemon.toml"
    p.write_text(text)
    return p


def _all_keys() -> dict[str, list[str]]:
    """Table name -> keys, from the dataclasses (every one must be documented)."""
    cfg = config_from_dict(MINIMAL)
    return {f.name: [g.name for g in dataclasses.fields(getattr(cfg, f.name))] for f in dataclasses.fields(DaemonConfig) if f.name != "source"}


def test_example_config_loads_and_documents_every_key() -> None:
    cfg = load_config(EXAMPLE)
    assert cfg.source == str(EXAMPLE)
    assert cfg.mavlink.source_component == 197 and cfg.mavlink.max_rate_hz <= MAX_POSE_RATE_HZ
    text = EXAMPLE.read_text()
    for table, keys in _all_keys().items():
        assert f"[{table}]" in text, table
        for key in keys:
            documented = re.search(rf"^{key} = ", text, re.M) or f"[{table}.{key}]" in text
            assert documented, f"deploy/latitude-edge.toml does not document [{table}] {key}"


def test_docs_describe_every_key() -> None:
    text = (ROOT / "docs" / "daemon.md").read_text()
    for table, keys in _all_keys().items():
        for key in keys:
            assert f"`{key}`" in text, f"docs/daemon.md does not describe [{table}] {key}"


def test_defaults_fill_everything_but_the_required_tables() -> None:
    cfg = config_from_dict(MINIMAL)
    assert cfg.frames.format == "latitude" and cfg.daemon.clock == "unix"
    assert cfg.mavlink.connection.startswith("udpout:")
    geo = cfg.geo_reference.to_geo_reference()
    assert np.allclose(geo.r_ned_drb @ np.array([0.0, 0.0, 1.0]), [-1.0, 0.0, 0.0])  # back = south
    with pytest.raises(ConfigError, match=r"missing key\(s\) \['geo_reference', 'localiser'\]"):
        config_from_dict({})


@pytest.mark.parametrize(
    "text, message",
    [
        ("[mavlink]\nmax_rate_hz = 60\n", r"\[mavlink\] max_rate_hz: expected 0 < rate <= 50"),
        ("[mavlink]\nsource_system = 255\n", r"\[mavlink\] source_system"),
        ("[mavlink]\nsource_component = 1\n", r"\[mavlink\] source_component"),
        ("[mavlink]\nconnection = \"udp:1.2.3.4\"\n", r"\[mavlink\] connection 'udp:1.2.3.4'"),
        ("[mavlink]\nconnection = \"serial:/dev/ttyS0:12345\"\n", r"standard baud rate"),
        ("[mavlink]\nmax_rate_hz = \"fast\"\n", r"\[mavlink\] max_rate_hz: expected a number, got 'fast'"),
        ("[mavlink]\nenabled = 1\n", r"\[mavlink\] enabled: expected true or false"),
        ("[mavlink]\nbogus = 1\n", r"\[mavlink\]: unknown key\(s\) \['bogus'\]"),
        ("[nonsense]\n", r"top level: unknown key\(s\) \['nonsense'\]"),
        ("[mount]\nr_body_camera = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\n", r"\[mount\] r_body_camera: expected a proper"),
        ("[mount]\nreport_point = \"both\"\n", r"\[mount\] report_point"),
        ("[frames]\nformat = \"ros_image\"\n", r"\[camera\]: required when \[frames\] format = 'ros_image'"),
        ("[frames]\nwidth = 640\n", r"\[frames\] width/height"),
        ("[daemon]\nclock = \"gps\"\n", r"\[daemon\] clock"),
        ("[gate]\nbounds_min_drb_m = [0.0, 0.0]\nbounds_max_drb_m = [1.0, 1.0]\n", r"\[gate\] bounds_min_drb_m"),
        ("[camera]\nwidth = 64\nheight = 48\nfx = nan\nfy = 60.0\ncx = 32.0\ncy = 24.0\n", r"\[camera\] .*fx"),
    ],
)
def test_bad_values_name_file_table_and_key(tmp_path: Path, text: str, message: str) -> None:
    base = "[geo_reference]\nlatitude_deg = 47.0\nlongitude_deg = 8.0\n[localiser]\nfactory = \"m:f\"\n"
    path = _write(tmp_path, base + text)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_bad_geo_reference_and_factory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"\[geo_reference\] latitude_deg"):
        config_from_dict({**MINIMAL, "geo_reference": {"latitude_deg": 91.0, "longitude_deg": 8.0}})
    with pytest.raises(ConfigError, match=r"\[localiser\] factory: expected 'package.module:function'"):
        config_from_dict({**MINIMAL, "localiser": {"factory": "no_colon"}})


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "[daemon\n"))


def test_ros_format_with_camera_and_options_pass_through() -> None:
    cfg = config_from_dict({
        **MINIMAL,
        "frames": {"format": "ros_compressed_image", "width": 64, "height": 48},
        "camera": {"width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0},
        "localiser": {"factory": "m:f", "options": {"tiles": "/data/pack", "steps": 100}},
    })
    assert cfg.camera.to_camera().width == 64
    assert cfg.localiser.options == {"tiles": "/data/pack", "steps": 100}
    with pytest.raises(ConfigError, match=r"\[camera\] width/height \(64, 48\) differ from \[frames\]"):
        config_from_dict({**MINIMAL, "frames": {"format": "ros_image", "width": 640, "height": 480},
                          "camera": {"width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0}})
