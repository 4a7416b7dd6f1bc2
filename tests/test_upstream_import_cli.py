"""``latitude-export import-upstream`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import upstream_import_fixtures as fx

from latitude_edge.frames import R_NED_DRB_SOUTH_BACK
from latitude_edge.maps.tile_pack import load_map
from latitude_export.cli import main as export_main


@pytest.fixture(scope="module")
def upstream(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    return fx.write_upstream_dir(root, fx.make_cells(2, latitude=True, seed=21), fx.CENTROIDS_2X2[:2], (1, 2))


def _args(d: fx.UpstreamDir, out, *extra, geo="47.37,8.54,408"):
    return ["import-upstream", "--container", str(d.container), "--params", str(d.params), "--coordinates", str(d.coordinates),
            "--config", str(d.config), "--geo", geo, "--out", str(out), *extra]


def test_import_with_lat_lon_alt_writes_a_pack(upstream, tmp_path, capsys):
    out = tmp_path / "map"
    assert export_main(_args(upstream, out, "--image-indices", str(upstream.image_indices), "--tile-size", "20")) == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.err
    assert "imported 2 cells (grid 1x2, boundary margin 1.15): 4x16 MLP (skip [2]), 3/2 bands, 4-d appearance x 5" in captured.out
    assert "near 1 m, far 128 m, altitude slab down -32 .. -8 m, 16 + 24 samples per ray" in captured.out
    assert f"-> {out}" in captured.out
    description, _ = load_map(out)
    np.testing.assert_array_equal(description.geo.r_ned_drb, R_NED_DRB_SOUTH_BACK)  # the documented default rotation
    assert (description.geo.latitude_deg, description.geo.longitude_deg, description.geo.altitude_m) == (47.37, 8.54, 408.0)
    assert description.appearance_names == fx.IMAGE_NAMES


def test_import_with_a_geo_json_and_warnings_on_stderr(upstream, tmp_path, capsys):
    geo = tmp_path / "geo.json"
    r = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    geo.write_text(json.dumps({"latitude_deg": 1.0, "longitude_deg": 2.0, "altitude_m": 3.0, "r_ned_drb": r}))
    assert export_main(_args(upstream, tmp_path / "map", geo=str(geo))) == 0
    assert "warning: no image_indices.txt given" in capsys.readouterr().err
    description, _ = load_map(tmp_path / "map")
    np.testing.assert_array_equal(description.geo.r_ned_drb, r)


@pytest.mark.parametrize("geo, message", [
    ("95,0,0", "--geo 95,0,0: latitude_deg: expected degrees in [-90, 90]"),
    ("nowhere.json", "--geo: 'nowhere.json' is neither LAT,LON,ALT nor a readable JSON file"),
])
def test_bad_geo(upstream, tmp_path, capsys, geo, message):
    assert export_main(_args(upstream, tmp_path / "map", geo=geo)) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "map").exists()


def test_raw_checkpoint_without_trust_pickle_exits_2(upstream, tmp_path, capsys):
    ckpt = fx.save_training_checkpoint(tmp_path / "150000.pt", upstream.cells[0])
    args = ["import-upstream", "--checkpoint", str(ckpt), "--coordinates", str(upstream.coordinates), "--config", str(upstream.config),
            "--geo", "0,0,0", "--out", str(tmp_path / "map")]
    assert export_main(args) == 2
    assert "150000.pt: raw training checkpoints are full Python pickles" in capsys.readouterr().err
    assert export_main([*args, "--trust-pickle"]) == 0
    assert "imported 1 cell (grid 1x1" in capsys.readouterr().out
