"""MapDescription, map checkpoints, tile geometry and the manifest format (round trips, errors)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from maps_fixtures import TILE_SIZE_M, make_checkpoint, tiny_description

from latitude_edge.maps.checkpoint import cell_file_name, load_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.files import MapFileError, load_cell, save_cell, state_bytes
from latitude_edge.maps.manifest import CellFile, TilePackError, TilePackManifest, read_manifest, write_manifest
from latitude_edge.maps.tiling import assign_tiles, cell_bounds_ned, cell_centroids_ned, tile_bounds, tile_index
from latitude_edge.nerf.field import MegaNeRFField


def test_description_json_round_trip():
    d = tiny_description()
    back = MapDescription.from_dict(json.loads(json.dumps(d.to_dict())))
    assert back.to_dict() == d.to_dict()
    assert back.fields == d.fields and back.appearance_names == d.appearance_names and back.sampling == d.sampling
    np.testing.assert_array_equal(back.layout.centroids, d.layout.centroids)


def test_description_errors_name_the_key():
    doc = tiny_description().to_dict()
    del doc["sampling"]
    with pytest.raises(ValueError, match=r"missing key\(s\) \['sampling'\]"):
        MapDescription.from_dict(doc)
    doc = tiny_description().to_dict()
    doc["appearance_names"] = doc["appearance_names"][:2]
    with pytest.raises(ValueError, match=r"fields\[0\].appearance_count: 3 does not match the 2 appearance_names"):
        MapDescription.from_dict(doc)
    doc = tiny_description().to_dict()
    doc["fields"][1]["layers"] = 0
    with pytest.raises(ValueError, match=r"map.fields\[1\]|layers"):
        MapDescription.from_dict(doc)


def _grouped(d: MapDescription) -> MapDescription:
    """``d`` with two appearance rows, one per capture group of its three images."""
    return dataclasses.replace(d, fields=[f.replace(appearance_count=2) for f in d.fields], appearance_names=["line-a", "line-b"],
                               appearance_groups={"000000": "line-b", "000001": "line-a", "000002": "line-b"})


def test_grouped_description_round_trips_and_checks_its_groups():
    d = _grouped(tiny_description())
    back = MapDescription.from_dict(json.loads(json.dumps(d.to_dict())))
    assert back.appearance_groups == d.appearance_groups and back.appearance_names == ["line-a", "line-b"]
    assert d.subset([2]).appearance_groups == d.appearance_groups
    doc = tiny_description().to_dict()
    del doc["appearance_groups"]  # maps from before capture groups: one row per image
    assert MapDescription.from_dict(doc).appearance_groups == {}
    doc = d.to_dict()
    doc["appearance_groups"]["000002"] = "line-c"
    with pytest.raises(ValueError, match="map: appearance_groups: its 3 groups are not the 2 sorted appearance_names"):
        MapDescription.from_dict(doc)
    doc["appearance_groups"] = ["line-a"]
    with pytest.raises(ValueError, match=r"map.appearance_groups: expected an object"):
        MapDescription.from_dict(doc)


def test_subset_keeps_order_and_routing_parameters():
    d = tiny_description()
    sub = d.subset([3, 1])
    np.testing.assert_array_equal(sub.layout.centroids, d.layout.centroids[[3, 1]])
    assert sub.layout.grid_dim == (1, 2) and sub.layout.boundary_margin == d.layout.boundary_margin
    assert sub.fields == [d.fields[3], d.fields[1]] and sub.appearance_names == d.appearance_names
    with pytest.raises(ValueError, match="distinct indices"):
        d.subset([1, 1])


def test_checkpoint_round_trip_is_exact(tmp_path):
    description, model = make_checkpoint(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / cell_file_name(3)).is_file()
    loaded_description, loaded = load_map_checkpoint(tmp_path / "ckpt")
    assert loaded_description.to_dict() == description.to_dict()
    for a, b in zip(model.cells, loaded.cells):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys() and "embedding_a.weight" in sa and "xyz_encodings.2.0.weight" in sa
        assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_checkpoint_rejects_a_corrupt_cell(tmp_path):
    make_checkpoint(tmp_path / "ckpt")
    path = tmp_path / "ckpt" / cell_file_name(2)
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(MapFileError, match=r"cell_2\.safetensors: SHA-256 mismatch"):
        load_map_checkpoint(tmp_path / "ckpt")


def test_cell_file_must_match_the_architecture(tmp_path):
    description, _ = make_checkpoint(tmp_path / "ckpt")
    wider = type(description.fields[0])(**{**description.fields[0].to_dict(), "layer_dim": 9, "skip_layers": (2,)})
    with pytest.raises(MapFileError, match=r"cell_0\.safetensors: xyz_encodings\.0\.0\.weight: expected torch.float32 \(9, 15\)"):
        load_cell(tmp_path / "ckpt" / cell_file_name(0), wider)


def test_tile_geometry():
    assert tile_index(-0.1, 29.9, 30.0) == (-1, 0)
    assert tile_bounds((-1, 2), 30.0).to_dict() == {"north_m": [-30.0, 0.0], "east_m": [60.0, 90.0]}
    d = tiny_description()
    ned = cell_centroids_ned(d)
    # Cell 0: right 5 - 25 = -20 m (east), back -5 - 25 = -30 m (north +30 m), down at the origin (-40 m).
    np.testing.assert_allclose(ned[0], [30.0, -20.0, -40.0])
    assert list(assign_tiles(d, TILE_SIZE_M).items()) == [((-1, -1), [1]), ((-1, 1), [3]), ((1, -1), [0]), ((1, 1), [2])]
    # Grid pitch 50 m on both axes: each cell's rectangle is its centroid +- 25 m.
    r = cell_bounds_ned(d)[0]
    assert (r.north_min, r.north_max, r.east_min, r.east_max) == (5.0, 55.0, -45.0, 5.0)
    with pytest.raises(ValueError, match="tile size"):
        assign_tiles(d, 0.0)


def _manifest(tmp_path, grouped: bool = False) -> TilePackManifest:
    description, model = make_checkpoint(tmp_path / "ckpt")
    files = [CellFile(cell_file_name(i), save_cell(tmp_path / "pack" / cell_file_name(i), f), state_bytes(f))
             for i, f in enumerate(model.cells)]
    return TilePackManifest(_grouped(description) if grouped else description, TILE_SIZE_M, files)


def test_manifest_keeps_the_capture_groups(tmp_path):
    manifest = _manifest(tmp_path, grouped=True)
    write_manifest(tmp_path / "pack", manifest)
    doc = json.loads((tmp_path / "pack" / "manifest.json").read_text())
    assert doc["appearance_names"] == ["line-a", "line-b"] and doc["appearance_groups"]["000001"] == "line-a"
    assert read_manifest(tmp_path / "pack").description.appearance_groups == manifest.description.appearance_groups


def test_manifest_round_trip_and_contents(tmp_path):
    manifest = _manifest(tmp_path)
    write_manifest(tmp_path / "pack", manifest)
    back = read_manifest(tmp_path / "pack")
    assert back.to_dict() == manifest.to_dict()
    assert back.tile_cells == {"n-1_e-1": [1], "n-1_e1": [3], "n1_e-1": [0], "n1_e1": [2]}
    doc = json.loads((tmp_path / "pack" / "manifest.json").read_text())
    assert (doc["format"], doc["version"]) == ("latitude-edge-tile-pack", 1)
    assert doc["normalisation"] == {"origin_drb": [-40.0, 5.0, -5.0], "pose_scale_factor": 100.0}
    np.testing.assert_allclose(doc["altitude_slab"]["metric_down_drb_m"], [-30.0, 0.0])
    np.testing.assert_allclose(doc["altitude_slab"]["normalised_down"], [0.1, 0.4])
    assert doc["layout"] == {"grid_dim": [2, 2], "boundary_margin": 1.15, "cluster_2d": False}
    assert doc["tile_size_m"] == 30.0 and doc["appearance_names"] == ["000000.jpg", "000001.jpg", "000002.jpg"]
    tile = doc["tiles"][0]
    assert tile["id"] == "n-1_e-1" and tile["bounds_ned_m"] == {"north_m": [-30.0, 0.0], "east_m": [-30.0, 0.0]}
    cell = doc["cells"][1]
    assert cell["tile"] == "n-1_e-1" and cell["weights_file"] == "cells/cell_1.safetensors" and len(cell["sha256"]) == 64
    assert cell["appearance_count"] == 3 and cell["field"]["layer_dim"] == 8
    np.testing.assert_allclose(cell["centroid_ned_m"], [-20.0, -20.0, -40.0])
    float32_values = sum(p.numel() for p in MegaNeRFField(manifest.description.fields[1]).state_dict().values())
    assert cell["bytes"] == tile["bytes"] == 4 * float32_values


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("version"), r"manifest\.json: missing key 'version'"),
    (lambda d: d.update(version=2), r"manifest\.json: unknown version 2"),
    (lambda d: d.update(format="something-else"), r"manifest\.json: key 'format': expected 'latitude-edge-tile-pack'"),
    (lambda d: d.pop("tile_size_m"), r"manifest\.json: missing key 'tile_size_m'"),
    (lambda d: d["cells"][2].pop("sha256"), r"manifest\.json: missing key 'cells\[2\]\.sha256'"),
    (lambda d: d["cells"][0].update(bytes="many"), r"key 'cells\[0\]\.bytes': expected an integer"),
    (lambda d: d["layout"].update(cluster_2d=1), r"key 'layout\.cluster_2d': expected a boolean"),
    (lambda d: d["cells"][0].update(weights_file="../x.safetensors"), r"expected a path inside the pack"),
    (lambda d: d["tiles"][0].update(cells=[0, 1]), r"key 'tiles': the listed tiles do not match"),
    (lambda d: d["geo_reference"].pop("latitude_deg"), r"manifest\.json: .*geo_reference.*latitude_deg"),
    (lambda d: d.update(appearance_groups={"000000": "x"}), r"manifest\.json: .*appearance_groups: its 1 groups are not the 3"),
])
def test_manifest_errors_name_file_and_key(tmp_path, edit, message):
    manifest = _manifest(tmp_path)
    doc = manifest.to_dict()
    edit(doc)
    (tmp_path / "pack" / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(TilePackError, match=message):
        read_manifest(tmp_path / "pack")


def test_missing_manifest_is_a_tile_pack_error(tmp_path):
    with pytest.raises(TilePackError, match=r"manifest\.json: cannot read"):
        read_manifest(tmp_path)
