"""``latitude-edge render``: render one view of a tile-pack map to PNG (colour, optional depth)."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..cli_common import UserError, size_argument
from ..maps.tile_pack import load_map

#: Depth PNG scale: 16-bit unsigned, one unit = 1 cm along the ray (0 .. 655.35 m, clipped).
DEPTH_UNITS_PER_METRE = 100.0

HELP = ("Render a view of a tile-pack map from a metric DRB camera pose. Colour goes to an 8-bit RGB PNG; "
        "--depth writes a 16-bit PNG of the distance along each ray in centimetres (clipped at 655.35 m).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: --map --c2w --intrinsics --size --out [--depth] [--appearance]."""
    parser.add_argument("--map", required=True, type=Path, help="tile pack directory (manifest.json + cells/)")
    parser.add_argument("--c2w", required=True, metavar="R00,R01,R02,T0,R10,R11,R12,T1,R20,R21,R22,T2",
                        help="camera-to-map pose, row-major 3x4 [R | t]; t in metres (map DRB), camera axes right, up, back")
    parser.add_argument("--intrinsics", required=True, metavar="FX,FY,CX,CY", help="pinhole intrinsics in pixels at --size")
    parser.add_argument("--size", required=True, type=size_argument, metavar="WxH", help="image width x height in pixels, e.g. 64x48")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.png", help="colour image to write")
    parser.add_argument("--depth", type=Path, metavar="FILE.png", help="16-bit depth image to write (centimetres along the ray)")
    parser.add_argument("--appearance", type=int, default=0, metavar="INDEX", help="appearance-embedding index (default 0)")


def run(args: argparse.Namespace) -> int:
    """Validate the options, load the map, render and write the PNG(s)."""
    c2w = parse_c2w(args.c2w)
    width, height = args.size
    fx, fy, cx, cy = parse_numbers(args.intrinsics, 4, "--intrinsics")
    try:
        camera = PinholeCamera(width, height, fx, fy, cx, cy)
    except ValueError as e:
        raise UserError(f"--intrinsics: {e}") from None
    for option, path in (("--out", args.out), ("--depth", args.depth)):
        if path is not None and path.suffix.lower() != ".png":
            raise UserError(f"{option}: expected a .png file name, got {path}")
    try:
        description, renderer = load_map(args.map)
    except ValueError as e:
        raise UserError(str(e)) from None
    count = len(description.appearance_names)
    if not 0 <= args.appearance < count:
        raise UserError(f"--appearance: expected an index in 0..{count - 1} (the map has {count} appearance embeddings), got {args.appearance}")
    rgb, depth_m = renderer.render_image(camera, c2w, args.appearance)
    _write_png(args.out, cv2.cvtColor(np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    if args.depth is not None:
        _write_png(args.depth, np.round(np.clip(depth_m * DEPTH_UNITS_PER_METRE, 0, 65535)).astype(np.uint16))
    print(f"rendered {width}x{height} -> {args.out}" + (f", depth -> {args.depth}" if args.depth else ""))
    return 0


def parse_numbers(text: str, count: int, option: str) -> list[float]:
    """``count`` comma-separated finite numbers from ``text``; :class:`UserError` naming ``option`` otherwise."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not np.all(np.isfinite(values)):
        raise UserError(f"{option}: expected {count} comma-separated finite numbers, got {text!r}")
    return values


def parse_c2w(text: str) -> np.ndarray:
    """A row-major 3x4 ``[R | t]`` (float64) whose R is a rotation (to 1e-4)."""
    c2w = np.array(parse_numbers(text, 12, "--c2w")).reshape(3, 4)
    r = c2w[:, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        raise UserError(f"--c2w: the 3x3 part is not a rotation (R R^T = I, det R = +1, tolerance 1e-4): {r.tolist()}")
    return c2w


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise UserError(f"{path}: could not write the PNG")
