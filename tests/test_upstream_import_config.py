"""Upstream option files: configargparse ``key: value`` and YAML configs, hparams.txt, image_indices.txt."""

from __future__ import annotations

import warnings

import pytest

from latitude_export.upstream_import.config_files import (
    read_config_file, read_hparams, read_image_indices, training_settings,
)
from latitude_export.upstream_import.errors import UpstreamImportError, UpstreamImportWarning

#: LATITUDE's config/high_simple.yaml style, parsed by configargparse's default parser (not YAML:
#: a bare flag line, '=' separators and ';' comments are not YAML mappings).
KEY_VALUE = """\
exp_name = high_simple  ; the experiment
dataset_path: /data/high_simple
ray_altitude_range: [7, 102]
near 0.5
no_bg_nerf
no_ellipse_bounds: True
no_shifted_softplus: false
[section headers are skipped]
coarse_samples: 64   # comment
skip_layers: [4]
"""

REAL_YAML = """\
ray_altitude_range:
  - 7.5
  - 85
no_bg_nerf: true
boundary_margin: 1.2
far: 1e3
"""

HPARAMS = """\
ray_altitude_range: [7.0, 85.0]
near: 1.0
far: None
bg_nerf: False
boundary_margin: 1.15
skip_layers: [4]
dataset_path: /data/high hard:v2
sh_deg: None
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_configargparse_key_value_form(tmp_path):
    path = _write(tmp_path, "high_simple.yaml", KEY_VALUE)
    raw = read_config_file(path)
    assert raw["exp_name"] == "high_simple" and raw["bg_nerf"] is False and raw["ellipse_bounds"] is False
    assert raw["shifted_softplus"] is True  # no_shifted_softplus: false
    s = training_settings(raw, str(path))
    assert s.ray_altitude_range == (7.0, 102.0) and s.near == 0.5 and s.coarse_samples == 64 and s.skip_layers == (4,)
    assert not s.bg_nerf and s.shifted_softplus and s.fine_samples == 512 and s.boundary_margin == 1.15
    assert s.explicit >= {"ray_altitude_range", "near", "bg_nerf", "coarse_samples"} and "fine_samples" not in s.explicit
    assert s.where("near") == f"{path}: near" and s.where("fine_samples") == "upstream default fine_samples"


def test_real_yaml_with_a_block_list(tmp_path):
    path = _write(tmp_path, "config.yaml", REAL_YAML)
    s = training_settings(read_config_file(path), str(path))
    assert s.ray_altitude_range == (7.5, 85.0) and not s.bg_nerf and s.boundary_margin == 1.2
    assert s.far == 1000.0  # PyYAML reads 1e3 as a string; the option's type converts it


def test_hparams_win_over_the_config_and_disagreements_warn(tmp_path):
    config = _write(tmp_path, "c.yaml", REAL_YAML)
    hparams = _write(tmp_path, "hparams.txt", HPARAMS)
    raw = read_hparams(hparams)
    assert raw["dataset_path"] == "/data/high hard:v2" and raw["far"] is None and raw["skip_layers"] == [4]
    with pytest.warns(UpstreamImportWarning) as record:
        s = training_settings(read_config_file(config), str(config), raw, str(hparams))
    messages = sorted(str(w.message) for w in record)
    assert len(messages) == 3  # ray_altitude_range, boundary_margin, far
    assert any("ray_altitude_range = (7.0, 85.0) but" in m and "c.yaml says (7.5, 85.0)" in m for m in messages)
    assert s.ray_altitude_range == (7.0, 85.0) and s.boundary_margin == 1.15 and s.far is None and s.sh_deg is None


def test_agreeing_files_do_not_warn(tmp_path):
    config = _write(tmp_path, "c.yaml", "ray_altitude_range: [7, 85]\nno_bg_nerf: True\n")
    hparams = _write(tmp_path, "hparams.txt", "ray_altitude_range: [7.0, 85.0]\nbg_nerf: False\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        training_settings(read_config_file(config), str(config), read_hparams(hparams), str(hparams))


@pytest.mark.parametrize("text, pattern", [
    ("coarse_samples: 12.5\n", r"c.yaml: coarse_samples: expected an integer, got 12.5"),
    ("ray_altitude_range: [7]\n", r"c.yaml: ray_altitude_range: expected 2 numbers, got \[7\]"),
    ("no_bg_nerf: maybe\n", r"c.yaml: no_bg_nerf: expected true or false, got 'maybe'"),
    ("near: far\n", r"c.yaml: near: expected a number, got 'far'"),
])
def test_bad_option_values_name_the_file_and_key(tmp_path, text, pattern):
    path = _write(tmp_path, "c.yaml", text)
    with pytest.raises(UpstreamImportError, match=pattern):
        training_settings(read_config_file(path), str(path))


def test_unreadable_config(tmp_path):
    with pytest.raises(UpstreamImportError, match=r"missing.yaml: cannot read"):
        read_config_file(tmp_path / "missing.yaml")


def test_image_indices(tmp_path):
    assert read_image_indices(_write(tmp_path, "ok.txt", "1,b.jpg\n0,a.jpg\n\n")) == ["a.jpg", "b.jpg"]
    with pytest.raises(UpstreamImportError, match=r"gap.txt: expected indices 0..1, missing \[1\]"):
        read_image_indices(_write(tmp_path, "gap.txt", "0,a.jpg\n2,c.jpg\n"))
    with pytest.raises(UpstreamImportError, match=r"twice.txt: line 2: index 0 appears twice"):
        read_image_indices(_write(tmp_path, "twice.txt", "0,a.jpg\n0,b.jpg\n"))
    with pytest.raises(UpstreamImportError, match=r"bad.txt: line 1: expected 'index,filename'"):
        read_image_indices(_write(tmp_path, "bad.txt", "a.jpg\n"))
