"""Bad upstream input: every error names the file (and key) and says what was expected."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import upstream_import_fixtures as fx

from latitude_edge.frames import GeoReference
from latitude_export.upstream_import.errors import UpstreamImportError, UpstreamImportWarning
from latitude_export.upstream_import.importer import UpstreamFiles, build_map

GEO = GeoReference(47.37, 8.54, 408.0)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A valid 1x2 upstream map (two small cells) to break one file at a time."""
    root = tmp_path_factory.mktemp("base")
    return fx.write_upstream_dir(root, fx.make_cells(2, seed=11), fx.CENTROIDS_2X2[:2], (1, 2))


def _files(d: fx.UpstreamDir, **overrides) -> UpstreamFiles:
    kwargs = dict(coordinates=d.coordinates, config=d.config, container=d.container, params=d.params, image_indices=d.image_indices)
    kwargs.update(overrides)
    return UpstreamFiles(**kwargs)


def _fails(files: UpstreamFiles, pattern: str) -> None:
    with pytest.raises(UpstreamImportError, match=pattern):
        build_map(files, GEO)


def test_the_base_fixture_imports(base):
    description, _ = build_map(_files(base), GEO)
    assert description.cell_count == 2


def test_random_bytes_are_not_a_container(base, tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    _fails(_files(base, container=path), r"noise.pt: not a TorchScript container: it is neither .*\(not a zip archive\)")


def test_a_plain_state_dict_is_not_a_container(base, tmp_path):
    path = tmp_path / "state.pt"
    torch.save(base.cells[0].state_dict(), path)
    _fails(_files(base, container=path), r"state.pt: not a TorchScript container: it is a torch.save pickle of a plain state dict "
                                         r"\(keys such as 'dir_a_encoding.0.bias'\); expected the output of merge_submodules.py")


def test_a_training_checkpoint_given_as_container_points_to_checkpoint(base, tmp_path):
    path = fx.save_training_checkpoint(tmp_path / "150000.pt", base.cells[0])
    _fails(_files(base, container=path), r"150000.pt: not a TorchScript container: .*training checkpoint .*--checkpoint, which needs --trust-pickle")


def test_a_missing_container(base, tmp_path):
    _fails(_files(base, container=tmp_path / "nope.pt"), r"nope.pt: file not found")


def test_centroid_count_must_match_the_submodules(base, tmp_path):
    path = fx.save_container(tmp_path / "three.pt", fx.make_cells(3), fx.CENTROIDS_2X2, (2, 2))
    _fails(_files(base, container=path, params=None),
           r"three.pt: the container has 4 centroids \(grid_dim \[2, 2\]\) but sub_module_<i> for i in \[0, 1, 2\]")


def test_grid_dim_must_match_the_centroids(base, tmp_path):
    path = fx.save_container(tmp_path / "grid.pt", base.cells, fx.CENTROIDS_2X2[:2], (2, 2))
    _fails(_files(base, container=path, params=None), r"grid.pt: attribute 'grid_dim' \[2, 2\] does not match the 2 centroids")


def test_params_grid_must_match_the_container(base, tmp_path):
    params = fx.save_params(tmp_path / "params.pt", fx.CENTROIDS_2X2[:2], (2, 1))
    _fails(_files(base, params=params), r"params.pt: grid_dim \[2, 1\] does not match the container's \[1, 2\] \(2 sub-modules\)")
    params = fx.save_params(tmp_path / "params4.pt", fx.CENTROIDS_2X2, (2, 2))
    _fails(_files(base, params=params), r"params4.pt: grid_dim \[2, 2\] does not match")
    params = fx.save_params(tmp_path / "moved.pt", fx.CENTROIDS_2X2[:2] + 0.01, (1, 2))
    _fails(_files(base, params=params), r"moved.pt: centroids differ from the container's")


def test_raw_checkpoints_must_match_the_params_centroids(base, tmp_path):
    paths = tuple(fx.save_training_checkpoint(tmp_path / f"{i}.pt", c) for i, c in enumerate(fx.make_cells(3)))
    _fails(_files(base, container=None, checkpoints=paths, trust_pickle=True),
           r"params.pt: 2 centroids \(grid_dim \[1, 2\]\) but 3 training checkpoints were given")



@pytest.mark.parametrize("key, shape, pattern", [
    ("xyz_encodings.0.0.weight", (16, 20), r"sub_module_1: xyz_encodings.0.0.weight has shape \(16, 20\): 20 inputs is not 3 \+ 6 L"),
    ("xyz_encodings.2.0.weight", (16, 17), r"sub_module_1: xyz_encodings.2.0.weight has shape \(16, 17\); expected \(16, 16\) or, for a skip layer, \(16, 37\)"),
    ("dir_a_encoding.0.weight", (8, 30), r"sub_module_1: dir_a_encoding.0.weight has shape \(8, 30\): 30 inputs - 16 trunk features - 4 appearance = 10 is not 3 \+ 6 L"),
    ("sigma.weight", (2, 16), r"sub_module_1: sigma.weight has shape \(2, 16\); expected \(1, 16\)"),
    ("rgb.weight", (27, 8), r"sub_module_1: rgb.weight has shape \(27, 8\): 27 outputs are a spherical-harmonics"),
])
def test_shapes_that_fit_no_architecture(base, tmp_path, key, shape, pattern):
    cells = fx.make_cells(2, seed=12)
    module_path, _, attr = key.rpartition(".")
    module = cells[1].get_submodule(module_path)
    setattr(module, attr, torch.nn.Parameter(torch.zeros(shape)))
    path = fx.save_container(tmp_path / "bad.pt", cells, fx.CENTROIDS_2X2[:2], (1, 2))
    _fails(_files(base, container=path), pattern)


def test_config_that_contradicts_the_shapes(base, tmp_path):
    config = tmp_path / "other.yaml"
    config.write_text(fx.config_text(fx.Arch(xyz_bands=10)))
    _fails(_files(base, config=config), r"sub_module_0: the weights have pos_xyz_dim = 3 but .*other.yaml: pos_xyz_dim = 10; the config does not belong")


def test_config_without_ray_altitude_range(base, tmp_path):
    config = tmp_path / "training.yaml"
    config.write_text("\n".join(line for line in fx.config_text().splitlines() if not line.startswith("ray_altitude_range")))
    _fails(_files(base, config=config), r"training.yaml: no ray_altitude_range .* in the training config or hparams.txt")


def test_ray_altitude_range_in_the_wrong_order(base, tmp_path):
    config = tmp_path / "training.yaml"
    config.write_text(fx.config_text().replace(f"[{fx.ALTITUDE_M[0]:g}, {fx.ALTITUDE_M[1]:g}]", "[-8, -32]"))
    _fails(_files(base, config=config), r"training.yaml: .*ray_altitude_range \[-8.0, -32.0\] m.*expected \[top, ground\] with top < ground")


def test_coordinates_missing_or_incomplete(base, tmp_path):
    _fails(_files(base, coordinates=tmp_path / "coordinates.pt"), r"coordinates.pt: file not found")
    path = fx.save_coordinates(tmp_path / "coordinates.pt", drop=("pose_scale_factor",))
    _fails(_files(base, coordinates=path), r"coordinates.pt: missing key\(s\) \['pose_scale_factor'\]")


def test_params_missing_keys_or_other_dataset(base, tmp_path):
    path = fx.save_params(tmp_path / "params.pt", fx.CENTROIDS_2X2[:2], (1, 2), drop=("centroids",))
    _fails(_files(base, params=path), r"params.pt: missing key\(s\) \['centroids'\]")
    path = fx.save_params(tmp_path / "other.pt", fx.CENTROIDS_2X2[:2], (1, 2), pose_scale_factor=100.0)
    _fails(_files(base, params=path), r"other.pt: origin_drb .* / pose_scale_factor 100.0 differ from .*coordinates.pt's")


def test_appearance_rows_must_agree_between_cells(base, tmp_path):
    cells = fx.make_cells(2, seed=13)
    cells[1].embedding_a = torch.nn.Embedding(7, 4)
    path = fx.save_container(tmp_path / "rows.pt", cells, fx.CENTROIDS_2X2[:2], (1, 2))
    _fails(_files(base, container=path), r"sub_module_1: embedding_a.weight has shape \(7, 4\) but .*sub_module_0 has \(5, 4\); "
                                         r"every cell needs one appearance row per train \+ val image")


def test_image_indices_must_match_the_appearance_rows(base, tmp_path):
    path = tmp_path / "image_indices.txt"
    path.write_text(fx.image_indices_text(fx.IMAGE_NAMES[:4]))
    _fails(_files(base, image_indices=path), r"image_indices.txt: names 4 images but .*embedding_a.weight has 5 rows")


def test_unsupported_layouts_are_refused_by_name(base, tmp_path):
    cells = fx.make_cells(2, seed=14)
    cells[1].affine = torch.nn.Linear(48, 12)
    path = fx.save_container(tmp_path / "affine.pt", cells, fx.CENTROIDS_2X2[:2], (1, 2))
    _fails(_files(base, container=path), r"sub_module_1: key 'affine.weight' is an affine_appearance model")


def test_hparams_supply_what_the_config_lacks_and_doubtful_options_warn(base, tmp_path):
    config = tmp_path / "training.yaml"
    config.write_text("\n".join(line for line in fx.config_text().splitlines()
                                if not line.startswith(("ray_altitude_range", "no_bg_nerf"))) + "\nno_center_pixels: True\n")
    hparams = tmp_path / "hparams.txt"
    hparams.write_text(f"ray_altitude_range: [{fx.ALTITUDE_M[0]}, {fx.ALTITUDE_M[1]}]\nboundary_margin: 1.3\n")
    with pytest.warns(UpstreamImportWarning) as record:
        description, _ = build_map(_files(base, config=config, hparams=hparams), GEO)
    messages = " | ".join(str(w.message) for w in record)
    assert "upstream default bg_nerf is on (no 'no_bg_nerf: True') but the model has no background NeRF" in messages
    assert "training.yaml: center_pixels is off" in messages
    assert description.sampling.altitude_range == pytest.approx(fx.ALTITUDE_N)
    assert description.layout.boundary_margin == 1.3
