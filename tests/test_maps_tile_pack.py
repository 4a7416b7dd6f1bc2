"""Tile packs: pack -> render is exact, the onboard reader's lazy loading, LRU budget and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from maps_fixtures import C2W_DOWN, CAMERA, TILE_SIZE_M, make_checkpoint

from latitude_edge.maps.checkpoint import load_map_checkpoint
from latitude_edge.maps.manifest import TilePackError
from latitude_edge.maps.tile_pack import TileStore, load_map
from latitude_edge.nerf.renderer import MapRenderer
from latitude_export.pack import pack_checkpoint

# Tile ids of the tiny map and the cell each holds (see maps_fixtures).
TILES = {"n-1_e-1": 1, "n-1_e1": 3, "n1_e-1": 0, "n1_e1": 2}


@pytest.fixture(params=[False, True], ids=["mlp", "hash-grid"])
def pack(tmp_path, request):
    make_checkpoint(tmp_path / "ckpt", grid=request.param)
    manifest = pack_checkpoint(tmp_path / "ckpt", tmp_path / "pack", TILE_SIZE_M, progress=False)
    assert manifest.tile_cells == {t: [c] for t, c in TILES.items()}
    return tmp_path / "pack"


def _tile_bytes(pack_dir) -> int:
    sizes = {t["bytes"] for t in json.loads((pack_dir / "manifest.json").read_text())["tiles"]}
    assert len(sizes) == 1  # every tile holds one cell of the same architecture
    return sizes.pop()


def test_pack_then_render_reproduces_the_checkpoint_exactly(pack):
    description, model = load_map_checkpoint(pack.parent / "ckpt")
    reference = MapRenderer(model, description.normalisation, description.sampling)
    rgb_ref, depth_ref = reference.render_image(CAMERA, C2W_DOWN, 2)
    assert rgb_ref.std() > 1e-3 and np.all(depth_ref > 0)  # a real image, not a constant

    loaded_description, renderer = load_map(pack)
    assert loaded_description.to_dict() == description.to_dict()
    rgb, depth = renderer.render_image(CAMERA, C2W_DOWN, 2)
    assert torch.equal(torch.from_numpy(rgb), torch.from_numpy(rgb_ref))
    assert torch.equal(torch.from_numpy(depth), torch.from_numpy(depth_ref))

    store_renderer, cells = TileStore(pack, 4 * _tile_bytes(pack)).renderer(list(TILES))
    assert cells == [0, 1, 2, 3]
    uv = CAMERA.pixel_grid()[::5]
    rgb_px, depth_px = store_renderer.render_pixels(CAMERA, torch.as_tensor(C2W_DOWN), uv, 2)
    rgb_px_ref, depth_px_ref = reference.render_pixels(CAMERA, torch.as_tensor(C2W_DOWN), uv, 2)
    assert torch.equal(rgb_px, rgb_px_ref) and torch.equal(depth_px, depth_px_ref)


def test_subset_renderer_holds_the_asked_cells(pack):
    description, model = load_map_checkpoint(pack.parent / "ckpt")
    renderer, cells = TileStore(pack, 10 * _tile_bytes(pack)).renderer(["n1_e1", "n-1_e-1"])
    assert cells == [1, 2]
    np.testing.assert_array_equal(renderer.model.layout.centroids, model.layout.centroids[[1, 2]])
    for local, cell in enumerate(cells):
        loaded, ref = renderer.model.cells[local].state_dict(), model.cells[cell].state_dict()
        assert all(torch.equal(loaded[k], ref[k]) for k in ref)
    assert not any(p.requires_grad for p in renderer.model.parameters())
    # Same as the whole map with routing restricted to those cells (the nerf API's ``cells``).
    reference = MapRenderer(model, description.normalisation, description.sampling)
    uv = CAMERA.pixel_grid()
    rgb, depth = renderer.render_pixels(CAMERA, torch.as_tensor(C2W_DOWN), uv, 0)
    rgb_ref, depth_ref = reference.render_pixels(CAMERA, torch.as_tensor(C2W_DOWN), uv, 0, cells=cells)
    assert torch.equal(rgb, rgb_ref) and torch.equal(depth, depth_ref)
    assert not torch.equal(rgb, reference.render_pixels(CAMERA, torch.as_tensor(C2W_DOWN), uv, 0)[0])


def test_only_asked_tiles_are_loaded(pack):
    for tile, cell in TILES.items():
        if tile != "n1_e-1":
            (pack / f"cells/cell_{cell}.safetensors").unlink()  # never read when only n1_e-1 is asked for
    store = TileStore(pack, 10 * _tile_bytes(pack))
    assert store.stats().tiles_loaded == []
    store.ensure_loaded(["n1_e-1"])
    stats = store.stats()
    assert stats.tiles_loaded == ["n1_e-1"] and stats.bytes_used == _tile_bytes(pack)
    assert (stats.hits, stats.misses, stats.evictions) == (0, 1, 0)


def test_tiles_near(pack):
    store = TileStore(pack, _tile_bytes(pack))
    # NED (10, -10) lies in n0_e-1, which has no cell: n1_e-1 is 20 m away, n-1_e-1 10 m, the other two further.
    assert store.tiles_near([10.0, -10.0, 0.0], 5.0, frame="ned") == []
    assert store.tiles_near([10.0, -10.0, 0.0], 20.0, frame="ned") == ["n-1_e-1", "n1_e-1"]
    assert store.tiles_near([10.0, -10.0, 0.0], 1e4, frame="ned") == ["n-1_e-1", "n1_e-1", "n-1_e1", "n1_e1"]
    # The same place in metric DRB (back = -north, right = east; altitude is ignored).
    assert store.tiles_near([-70.0, -10.0, -10.0], 20.0, frame="drb") == ["n-1_e-1", "n1_e-1"]
    assert store.tiles_near([45.0, 40.0, -60.0], 0.0, frame="ned") == ["n1_e1"]
    assert store.stats().tiles_loaded == []
    with pytest.raises(ValueError, match="frame"):
        store.tiles_near([0.0, 0.0, 0.0], 1.0, frame="enu")


def test_lru_eviction_within_the_budget(pack):
    size = _tile_bytes(pack)
    store = TileStore(pack, 2 * size + size // 2)
    store.ensure_loaded(["n1_e-1"])
    store.ensure_loaded(["n-1_e1"])
    store.ensure_loaded(["n1_e-1"])  # hit: n1_e-1 becomes the most recently used
    store.ensure_loaded(["n1_e1"])  # no room for a third tile: evicts n-1_e1, the least recently used
    stats = store.stats()
    assert stats.tiles_loaded == ["n1_e-1", "n1_e1"]
    assert (stats.hits, stats.misses, stats.evictions) == (1, 3, 1)
    assert stats.bytes_used == 2 * size <= stats.budget_bytes
    store.ensure_loaded(["n-1_e1", "n1_e1"])  # asked together: the other resident tile goes
    assert store.stats().tiles_loaded == ["n-1_e1", "n1_e1"] and store.stats().evictions == 2
    with pytest.raises(TilePackError, match="together need"):
        store.ensure_loaded(["n-1_e-1", "n-1_e1", "n1_e1"])
    assert store.stats().to_dict()["tiles_loaded"] == ["n-1_e1", "n1_e1"]


def test_tile_larger_than_the_budget(pack):
    store = TileStore(pack, _tile_bytes(pack) - 1)
    with pytest.raises(TilePackError, match=r"manifest\.json: tile n1_e1 needs \d+ bytes, more than the memory budget"):
        store.ensure_loaded(["n1_e1"])
    assert store.stats().tiles_loaded == []


def test_wrong_hash_fails_that_tile_only(pack):
    path = pack / "cells/cell_0.safetensors"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    store = TileStore(pack, 10 * _tile_bytes(pack))
    with pytest.raises(TilePackError, match=r"tile n1_e-1: .*cell_0\.safetensors: SHA-256 mismatch"):
        store.ensure_loaded(["n1_e-1", "n1_e1"])
    assert store.stats().tiles_loaded == ["n1_e1"]  # loaded despite the failure beside it
    store.ensure_loaded(["n-1_e-1"])
    with pytest.raises(TilePackError, match="SHA-256 mismatch"):
        store.ensure_loaded(["n1_e-1"])  # remembered, reported again
    stats = store.stats()
    assert stats.tiles_loaded == ["n1_e1", "n-1_e-1"] and list(stats.failed_tiles) == ["n1_e-1"]


def test_missing_weights_file(pack):
    (pack / "cells/cell_3.safetensors").unlink()
    store = TileStore(pack, 10 * _tile_bytes(pack))
    with pytest.raises(TilePackError, match=r"tile n-1_e1: .*cells/cell_3\.safetensors: cannot read"):
        store.ensure_loaded(["n-1_e1"])
    store.ensure_loaded(["n-1_e-1"])
    with pytest.raises(TilePackError, match=r"cell_3\.safetensors"):
        load_map(pack)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(version=99), r"manifest\.json: unknown version 99"),
    (lambda d: d.pop("version"), r"manifest\.json: missing key 'version'"),
    (lambda d: d["cells"][1].pop("weights_file"), r"manifest\.json: missing key 'cells\[1\]\.weights_file'"),
])
def test_store_refuses_bad_manifests(pack, edit, message):
    doc = json.loads((pack / "manifest.json").read_text())
    edit(doc)
    (pack / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(TilePackError, match=message):
        TileStore(pack, 10**9)


def test_unknown_tile_and_bad_budget(pack):
    with pytest.raises(ValueError, match="memory_budget_bytes"):
        TileStore(pack, 0)
    with pytest.raises(TilePackError, match=r"unknown tile id\(s\) \['n5_e5'\]"):
        TileStore(pack, 10**9).ensure_loaded(["n5_e5"])


def test_pack_refuses_a_non_empty_output(pack):
    with pytest.raises(ValueError, match="new or empty directory"):
        pack_checkpoint(pack.parent / "ckpt", pack, TILE_SIZE_M, progress=False)
