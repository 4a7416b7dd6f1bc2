"""``latitude-export pack`` and ``latitude-edge render`` end to end on the tiny map."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from maps_fixtures import C2W_DOWN, CAMERA, make_checkpoint

from latitude_edge.cli import main as edge_main
from latitude_edge.maps.tile_pack import load_map
from latitude_export.cli import main as export_main

C2W_ARG = ",".join(f"{v:g}" for v in C2W_DOWN.reshape(-1))
INTRINSICS_ARG = f"{CAMERA.fx:g},{CAMERA.fy:g},{CAMERA.cx:g},{CAMERA.cy:g}"
SIZE_ARG = f"{CAMERA.width}x{CAMERA.height}"


@pytest.fixture
def pack(tmp_path):
    make_checkpoint(tmp_path / "ckpt")
    assert export_main(["pack", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(tmp_path / "map"), "--tile-size", "30"]) == 0
    return tmp_path / "map"


def _render(pack, out, *extra):
    return edge_main(["render", "--map", str(pack), "--c2w", C2W_ARG, "--intrinsics", INTRINSICS_ARG,
                      "--size", SIZE_ARG, "--out", str(out), *extra])


def test_pack_cli_with_a_geo_reference_file(tmp_path, capsys):
    make_checkpoint(tmp_path / "ckpt")
    geo = {"latitude_deg": 10.0, "longitude_deg": 20.0, "altitude_m": 5.0, "r_ned_drb": [[0, 0, -1], [0, 1, 0], [1, 0, 0]]}
    (tmp_path / "geo.json").write_text(json.dumps(geo))
    assert export_main(["pack", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(tmp_path / "map"),
                        "--tile-size", "1000", "--geo-reference", str(tmp_path / "geo.json")]) == 0
    assert "packed 4 cells into 4 tiles" in capsys.readouterr().out
    assert json.loads((tmp_path / "map" / "manifest.json").read_text())["geo_reference"]["latitude_deg"] == 10.0
    assert export_main(["pack", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(tmp_path / "map2"), "--tile-size", "-1"]) == 2
    assert "tile size: expected a positive number of metres" in capsys.readouterr().err


def test_render_writes_colour_and_depth_pngs(pack, tmp_path, capsys):
    assert _render(pack, tmp_path / "out" / "view.png", "--depth", str(tmp_path / "depth.png"), "--appearance", "1") == 0
    assert "rendered 8x6" in capsys.readouterr().out
    bgr = cv2.imread(str(tmp_path / "out" / "view.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(tmp_path / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert bgr.shape == (6, 8, 3) and bgr.dtype == np.uint8
    assert depth.shape == (6, 8) and depth.dtype == np.uint16
    _, renderer = load_map(pack)
    rgb, depth_m = renderer.render_image(CAMERA, C2W_DOWN, 1)
    np.testing.assert_array_equal(bgr[..., ::-1], np.round(rgb * 255).astype(np.uint8))
    np.testing.assert_array_equal(depth, np.round(depth_m * 100).astype(np.uint16))  # centimetres along the ray
    assert 3000 < depth.min() <= depth.max() < 65535  # the slab is 70..100 m below the camera (oblique rays longer)


@pytest.mark.parametrize("change, message", [
    (("--c2w", "1,0,0,0,0,1,0,0,0,0,1"), "--c2w: expected 12 comma-separated finite numbers"),
    (("--c2w", "2,0,0,0,0,1,0,0,0,0,1,0"), "--c2w: the 3x3 part is not a rotation"),
    (("--intrinsics", "6,6,4"), "--intrinsics: expected 4 comma-separated finite numbers"),
    (("--intrinsics", "-6,6,4,3"), "--intrinsics: "),  # the camera names the bad value
    (("--size", "8by6"), "argument --size: expected WIDTHxHEIGHT"),
    (("--appearance", "3"), "--appearance: expected an index in 0..2"),
    (("--out", "view.jpg"), "--out: expected a .png file name"),
])
def test_render_rejects_bad_arguments(pack, tmp_path, capsys, change, message):
    args = {"--map": str(pack), "--c2w": C2W_ARG, "--intrinsics": INTRINSICS_ARG, "--size": SIZE_ARG,
            "--out": str(tmp_path / "view.png")}
    args[change[0]] = change[1]
    try:
        code = edge_main(["render", *[f"{k}={v}" for k, v in args.items()]])
    except SystemExit as e:  # argparse's own type errors
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "view.png").exists()


def test_render_names_a_broken_map(tmp_path, capsys):
    assert _render(tmp_path / "nowhere", tmp_path / "view.png") == 2
    assert "nowhere/manifest.json: cannot read" in capsys.readouterr().err
