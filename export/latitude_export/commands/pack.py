"""``latitude-export pack``: a map checkpoint -> a tile pack for the onboard reader."""

from __future__ import annotations

import argparse
from pathlib import Path

from latitude_edge.cli_common import UserError
from latitude_edge.frames import GeoReference

from ..pack import pack_checkpoint

HELP = "Pack a map checkpoint into square geographic tiles (manifest.json + safetensors cell files)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: --checkpoint DIR --out MAP --tile-size METRES [--geo-reference FILE]."""
    parser.add_argument("--checkpoint", required=True, type=Path, help="map checkpoint directory (model.json + cells/)")
    parser.add_argument("--out", required=True, type=Path, help="tile pack directory to create (must be new or empty)")
    parser.add_argument("--tile-size", required=True, type=float, metavar="METRES", help="side of the square tiles in local NED, metres")
    parser.add_argument("--geo-reference", type=Path, metavar="FILE",
                        help="JSON GeoReference (latitude_deg, longitude_deg, altitude_m, r_ned_drb) replacing the checkpoint's")


def run(args: argparse.Namespace) -> int:
    """Write the pack and print a one-line summary."""
    geo = None
    if args.geo_reference is not None:
        try:
            geo = GeoReference.read_json(args.geo_reference)
        except OSError as e:
            raise UserError(f"{args.geo_reference}: cannot read ({e.strerror or e})") from None
        except ValueError as e:  # names the file and key
            raise UserError(str(e)) from None
    try:
        manifest = pack_checkpoint(args.checkpoint, args.out, args.tile_size, geo)
    except ValueError as e:
        raise UserError(str(e)) from None
    total = sum(f.bytes for f in manifest.cell_files)
    print(f"packed {manifest.description.cell_count} cells into {len(manifest.tile_ids)} tiles "
          f"({total} bytes of weights) -> {args.out}")
    return 0
