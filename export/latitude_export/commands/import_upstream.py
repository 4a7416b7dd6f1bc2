"""``latitude-export import-upstream``: a map trained with upstream Mega-NeRF / LATITUDE -> a tile pack.

The user guide is ``docs/upstream-import.md``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from latitude_edge.cli_common import UserError
from latitude_edge.frames import GeoReference

from ..upstream_import.errors import UpstreamImportWarning
from ..upstream_import.importer import UpstreamFiles, import_upstream

HELP = ("Import a Mega-NeRF / LATITUDE map (merged TorchScript container or raw training checkpoints, "
        "with params.pt, coordinates.pt and the training config) into a tile pack.")

#: Default tile side in metres (about one upstream cell of a city-block grid).
DEFAULT_TILE_SIZE_M = 250.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: a model source, the upstream side files, --geo, --out, --tile-size, --trust-pickle."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--container", type=Path, metavar="PT", help="merged model of merge_submodules.py / convert_to_container.py (TorchScript)")
    source.add_argument("--checkpoint", type=Path, nargs="+", metavar="PT",
                        help="raw training checkpoints <iter>.pt, one per cell in centroid order (pickle: needs --trust-pickle)")
    parser.add_argument("--params", type=Path, metavar="PT",
                        help="params.pt of create_cluster_masks.py (required for several --checkpoint files; checked against the container)")
    parser.add_argument("--coordinates", required=True, type=Path, metavar="PT", help="the dataset's coordinates.pt (origin_drb, pose_scale_factor)")
    parser.add_argument("--config", required=True, type=Path, metavar="YAML", help="the training config (--config_file of training)")
    parser.add_argument("--hparams", type=Path, metavar="TXT", help="hparams.txt of the experiment (wins over --config)")
    parser.add_argument("--image-indices", type=Path, metavar="TXT", help="image_indices.txt of the experiment (names the appearance rows)")
    parser.add_argument("--geo", required=True, metavar="GEO",
                        help="JSON file with a GeoReference (latitude_deg, longitude_deg, altitude_m, r_ned_drb), or LAT,LON,ALT "
                             "(degrees, degrees, metres at the metric map origin) with DRB right = east, back = south, down = down")
    parser.add_argument("--out", required=True, type=Path, metavar="MAP", help="tile pack directory to create (must be new or empty)")
    parser.add_argument("--tile-size", type=float, default=DEFAULT_TILE_SIZE_M, metavar="METRES",
                        help=f"side of the square tiles in local NED, metres (default {DEFAULT_TILE_SIZE_M:g})")
    parser.add_argument("--trust-pickle", action="store_true",
                        help="allow unpickling raw training checkpoints (can run arbitrary code: only for files you trust)")


def parse_geo(text: str) -> GeoReference:
    """``LAT,LON,ALT`` (default rotation :data:`~latitude_edge.frames.R_NED_DRB_SOUTH_BACK`) or a JSON file path."""
    parts = text.split(",")
    if len(parts) == 3:
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            pass
        else:
            try:
                return GeoReference(lat, lon, alt)
            except ValueError as e:
                raise UserError(f"--geo {text}: {e}") from None
    try:
        return GeoReference.read_json(text)
    except OSError as e:
        raise UserError(f"--geo: {text!r} is neither LAT,LON,ALT nor a readable JSON file ({e.strerror or e})") from None
    except ValueError as e:  # names the file and key
        raise UserError(str(e)) from None


def run(args: argparse.Namespace) -> int:
    """Import, pack, print warnings (stderr) and a summary (stdout)."""
    geo = parse_geo(args.geo)
    files = UpstreamFiles(coordinates=args.coordinates, config=args.config, container=args.container,
                          checkpoints=tuple(args.checkpoint or ()), params=args.params, hparams=args.hparams,
                          image_indices=args.image_indices, trust_pickle=args.trust_pickle)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UpstreamImportWarning)
        try:
            description, manifest = import_upstream(files, geo, args.out, args.tile_size)
        except ValueError as e:  # UpstreamImportError, MapFileError and pack errors name the file at fault
            raise UserError(str(e)) from None
        finally:
            for w in caught:
                if issubclass(w.category, UpstreamImportWarning):
                    print(f"warning: {w.message}", file=sys.stderr)
                else:
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    print(summary(description, manifest.tile_ids, args.out, args.tile_size))
    return 0


def summary(description, tile_ids: list[str], out: Path, tile_size_m: float) -> str:
    """Lines describing an imported map (cells, architectures, sampling in metres, tiles)."""
    norm, s, layout = description.normalisation, description.sampling, description.layout
    archs = sorted({f"{f.layers}x{f.layer_dim} MLP (skip {list(f.skip_layers)}), {f.xyz_bands}/{f.dir_bands} bands, "
                    f"{f.appearance_dim}-d appearance x {f.appearance_count}" for f in description.fields})
    top, ground = (norm.altitude_to_metric(a) for a in s.altitude_range)
    return "\n".join([
        f"imported {layout.cell_count} cell{'' if layout.cell_count == 1 else 's'} (grid {layout.grid_dim[0]}x{layout.grid_dim[1]}, boundary margin "
        f"{layout.boundary_margin:g}{', cluster_2d' if layout.cluster_2d else ''}): {'; '.join(archs)}",
        f"sampling: near {s.near * norm.pose_scale_factor:g} m, far {s.far * norm.pose_scale_factor:g} m, altitude slab "
        f"down {top:g} .. {ground:g} m, {s.coarse_samples} + {s.fine_samples} samples per ray",
        f"wrote {len(tile_ids)} tiles of {tile_size_m:g} m -> {out}",
    ])
