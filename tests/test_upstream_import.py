"""Import of upstream Mega-NeRF / LATITUDE maps: the pack renders like upstream's equations.

Fixtures (tests/upstream_import_fixtures.py) mimic the upstream files; the reference renderer
there implements upstream's math without our nerf package.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
import upstream_import_fixtures as fx

from latitude_edge.camera import PinholeCamera
from latitude_edge.frames import GeoReference
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.nerf.config import FieldConfig
from latitude_export.upstream_import.errors import UpstreamImportError, UpstreamImportWarning
from latitude_export.upstream_import.importer import UpstreamFiles, build_map, import_upstream

GEO = GeoReference(47.37, 8.54, 408.0)
CAMERA = fx.Camera(10, 8, 8.0, 7.5, 5.0, 4.5)
COARSE, FINE = 16, 24  # from fx.config_text


def _files(d: fx.UpstreamDir, **overrides) -> UpstreamFiles:
    kwargs = dict(coordinates=d.coordinates, config=d.config, container=d.container, params=d.params, image_indices=d.image_indices)
    kwargs.update(overrides)
    return UpstreamFiles(**kwargs)


def _states(cells) -> list[dict[str, torch.Tensor]]:
    return [{k: v.detach() for k, v in c.state_dict().items()} for c in cells]


def _render_pack(pack, c2w_n, appearance, cam: fx.Camera = CAMERA):
    """Our renderer on the pack, every pixel of ``cam`` at the metric version of ``c2w_n``."""
    description, renderer = load_map(pack)
    camera = PinholeCamera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    rgb, depth_m = renderer.render_pixels(camera, torch.tensor(fx.to_metric(c2w_n)), camera.pixel_grid(torch.float64), appearance)
    return description, rgb, depth_m


@pytest.fixture(scope="module", params=["mega-nerf", "latitude"])
def grid_map(request, tmp_path_factory):
    """A 2x2 container (upstream names; LATITUDE: progress keys + .cuda(), cluster_2d) and its pack."""
    latitude = request.param == "latitude"
    root = tmp_path_factory.mktemp(request.param)
    d = fx.write_upstream_dir(root, fx.make_cells(4, latitude=latitude, seed=1), fx.CENTROIDS_2X2, (2, 2), cluster_2d=latitude)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UpstreamImportWarning)  # a clean upstream map imports without warnings
        description, manifest = import_upstream(_files(d), GEO, root / "pack", tile_size_m=20.0, progress=False)
    return d, latitude, description, manifest


def test_grid_container_pack_renders_like_the_upstream_equations(grid_map):
    d, latitude, _, _ = grid_map
    states = _states(d.cells)
    for c2w_n, appearance in zip(fx.poses_normalised(), (3, 0)):
        _, rgb, depth_m = _render_pack(d.root / "pack", c2w_n, appearance)
        ref_rgb, ref_depth = fx.ref_render(states, fx.CENTROIDS_2X2, CAMERA, c2w_n, COARSE, FINE, appearance, cluster_2d=latitude)
        np.testing.assert_allclose(rgb.numpy(), ref_rgb.numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(depth_m.numpy(), ref_depth.numpy() * fx.SCALE, rtol=1e-5, atol=1e-4)
        assert ref_rgb.std() > 0.01  # the views are not flat: the comparison can fail


def test_reference_sees_the_routing_the_slab_and_the_appearance():
    """Guards the reference itself: margin blending, cluster_2d, the slab and appearance change the picture."""
    states = _states(fx.make_cells(4, seed=1))
    c2w_n = fx.poses_normalised()[0]
    base, _ = fx.ref_render(states, fx.CENTROIDS_2X2, CAMERA, c2w_n, COARSE, FINE)
    for change in (dict(margin=1.0), dict(cluster_2d=True), dict(altitude=(-0.3, 0.125)), dict(appearance=1)):
        other, _ = fx.ref_render(states, fx.CENTROIDS_2X2, CAMERA, c2w_n, COARSE, FINE, **change)
        assert (other - base).abs().max() > 1e-3, change


def test_grid_description_follows_the_upstream_files(grid_map):
    d, latitude, description, manifest = grid_map
    s = description.sampling
    assert (s.coarse_samples, s.fine_samples) == (COARSE, FINE)
    assert s.near == pytest.approx(fx.NEAR_M / fx.SCALE) and s.far == 2.0
    assert s.altitude_range == pytest.approx(fx.ALTITUDE_N)
    layout = description.layout
    np.testing.assert_array_equal(layout.centroids, fx.CENTROIDS_2X2)
    assert layout.grid_dim == (2, 2) and layout.boundary_margin == 1.15 and layout.cluster_2d == latitude
    np.testing.assert_allclose(description.normalisation.origin_drb, fx.ORIGIN)
    assert description.normalisation.pose_scale_factor == fx.SCALE
    assert description.appearance_names == fx.IMAGE_NAMES
    assert description.fields == [FieldConfig(3, 2, 4, 16, (2,), 8, 4, 5)] * 4
    assert description.geo == GEO and manifest.tile_size_m == 20.0
    assert sorted(c for cells in manifest.tile_cells.values() for c in cells) == [0, 1, 2, 3]


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
def test_forward_is_never_called(grid_map):
    """The LATITUDE container's compiled forward needs CUDA; the importer reads weights only."""
    d, latitude, _, _ = grid_map
    if latitude:
        module = torch.jit.load(str(d.container), map_location="cpu")
        with pytest.raises(Exception, match="(?i)cuda"):
            module(torch.zeros(2, 7))
    description, model = build_map(_files(d), GEO)
    assert len(model.cells) == 4 and description.cell_count == 4


def test_single_cell_container_with_placeholder_layout(tmp_path):
    """convert_to_container.py: zero centroid, max_position ones; no params.pt needed."""
    cells = fx.make_cells(1, seed=2)
    fx.save_container(tmp_path / "single.pt", cells, np.zeros((1, 3)), (1, 1), placeholder=True)
    (tmp_path / "training.yaml").write_text(fx.config_text())
    fx.save_coordinates(tmp_path / "coordinates.pt")
    fx.save_params(tmp_path / "params.pt", np.array([[0.0, 0.03, -0.02]]), (1, 1))  # a real 1x1 centroid: no conflict
    for params in (None, tmp_path / "params.pt"):
        out = tmp_path / f"pack{params is not None}"
        with pytest.warns(UpstreamImportWarning, match="appearance_0 .. appearance_4"):
            description, _ = import_upstream(UpstreamFiles(tmp_path / "coordinates.pt", tmp_path / "training.yaml",
                                                           container=tmp_path / "single.pt", params=params), GEO, out, 100.0, False)
        assert description.layout.grid_dim == (1, 1) and description.appearance_names[4] == "appearance_4"
        c2w_n = fx.poses_normalised()[1]
        _, rgb, _ = _render_pack(out, c2w_n, 1)
        ref, _ = fx.ref_render(_states(cells), np.zeros((1, 3)), CAMERA, c2w_n, COARSE, FINE, 1)
        np.testing.assert_allclose(rgb.numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_full_paper_shapes_infer_the_paper_architecture(tmp_path):
    cells = fx.make_cells(1, fx.PAPER, latitude=True, seed=3)
    assert sum(p.numel() for p in cells[0].parameters()) - 2 - 48 * len(fx.IMAGE_NAMES) == 608132  # upstream.md §1.1
    fx.save_container(tmp_path / "paper.pt", cells, np.zeros((1, 3)), (1, 1), placeholder=True)
    (tmp_path / "training.yaml").write_text(
        f"ray_altitude_range: [{fx.ALTITUDE_M[0]:g}, {fx.ALTITUDE_M[1]:g}]\ncoarse_samples: 8\nfine_samples: 8\nno_bg_nerf: True\n")
    (tmp_path / "image_indices.txt").write_text(fx.image_indices_text())
    fx.save_coordinates(tmp_path / "coordinates.pt")
    files = UpstreamFiles(tmp_path / "coordinates.pt", tmp_path / "training.yaml", container=tmp_path / "paper.pt",
                          image_indices=tmp_path / "image_indices.txt")
    description, _ = import_upstream(files, GEO, tmp_path / "pack", 100.0, False)
    assert description.fields == [FieldConfig.paper(len(fx.IMAGE_NAMES))]
    small = fx.Camera(4, 3, 3.0, 3.0, 2.0, 1.5)
    c2w_n = fx.poses_normalised()[0]
    _, rgb, _ = _render_pack(tmp_path / "pack", c2w_n, 2, small)
    ref, _ = fx.ref_render(_states(cells), np.zeros((1, 3)), small, c2w_n, 8, 8, 2, arch=fx.PAPER)
    np.testing.assert_allclose(rgb.numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_latitude_progress_below_threshold_warns_and_imports_full_band(tmp_path):
    cells = fx.make_cells(1, latitude=True, seed=4)
    with torch.no_grad():
        cells[0].embedding_xyz.progress.fill_(0.1)
    d = fx.write_upstream_dir(tmp_path, cells, np.zeros((1, 3), np.float32), (1, 1))
    with pytest.warns(UpstreamImportWarning, match=r"embedding_xyz.progress = 0.1 < 0.3: .* the 3 xyz bands by \[1.0, 1.0, 0.345\].*full bandwidth"):
        import_upstream(_files(d, params=None), GEO, tmp_path / "pack", 100.0, False)
    c2w_n = fx.poses_normalised()[0]
    _, rgb, _ = _render_pack(tmp_path / "pack", c2w_n, 0)
    ref, _ = fx.ref_render(_states(cells), np.zeros((1, 3)), CAMERA, c2w_n, COARSE, FINE)
    np.testing.assert_allclose(rgb.numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_background_submodules_are_refused(tmp_path):
    cells = fx.make_cells(2, seed=5)
    torch.manual_seed(6)
    bg = [fx.NeRF(fx.SMALL, False, xyz_dim=4).eval() for _ in range(2)]
    centroids = fx.CENTROIDS_2X2[:2]
    d = fx.write_upstream_dir(tmp_path, cells, centroids, (1, 2))
    fx.save_container(d.container, cells, centroids, (1, 2), bg_cells=bg)
    with pytest.raises(UpstreamImportError, match=r"2 background NeRF\(s\) .*foreground path only.*no_bg_nerf: True"):
        build_map(_files(d), GEO)


def test_raw_checkpoints_need_trust_pickle(tmp_path, monkeypatch):
    cells = fx.make_cells(4, seed=7)
    paths = tuple(fx.save_training_checkpoint(tmp_path / f"cell{i}.pt", c, ddp=i % 2 == 0) for i, c in enumerate(cells))
    d = fx.write_upstream_dir(tmp_path, cells, fx.CENTROIDS_2X2, (2, 2))

    def no_unpickling(*args, **kwargs):
        raise AssertionError("torch.load called without --trust-pickle")

    with monkeypatch.context() as m:
        m.setattr(torch, "load", no_unpickling)
        with pytest.raises(UpstreamImportError, match=r"cell0.pt: raw training checkpoints are full Python pickles.*--trust-pickle"):
            build_map(_files(d, container=None, checkpoints=paths), GEO)
    with pytest.raises(UpstreamImportError, match="4 training checkpoints need params.pt"):
        build_map(_files(d, container=None, checkpoints=paths, params=None, trust_pickle=True), GEO)
    description, _ = import_upstream(_files(d, container=None, checkpoints=paths, trust_pickle=True), GEO, tmp_path / "pack", 20.0, False)
    np.testing.assert_array_equal(description.layout.centroids, fx.CENTROIDS_2X2)
    c2w_n = fx.poses_normalised()[0]
    _, rgb, _ = _render_pack(tmp_path / "pack", c2w_n, 4)
    ref, _ = fx.ref_render(_states(cells), fx.CENTROIDS_2X2, CAMERA, c2w_n, COARSE, FINE, 4)
    np.testing.assert_allclose(rgb.numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_one_raw_checkpoint_is_a_one_cell_map(tmp_path):
    cells = fx.make_cells(1, seed=8)
    path = fx.save_training_checkpoint(tmp_path / "150000.pt", cells[0])
    d = fx.write_upstream_dir(tmp_path, cells, np.zeros((1, 3), np.float32), (1, 1))
    description, model = build_map(_files(d, container=None, checkpoints=(path,), params=None, trust_pickle=True), GEO)
    assert description.cell_count == 1
    np.testing.assert_array_equal(description.layout.centroids, np.zeros((1, 3)))
    for key, value in cells[0].state_dict().items():
        assert torch.equal(model.cells[0].state_dict()[key], value), key
