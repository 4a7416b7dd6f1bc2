"""Names of the files and folders of an upstream Mega-NeRF dataset, and the error it raises.

Layout (upstream ``docs/upstream.md`` §2, plus our optional side data)::

    <root>/coordinates.pt            {origin_drb: float32 (3) metres, pose_scale_factor: float}
    <root>/mappings.txt              "original_name,metadata_name" lines
    <root>/latitude.json             optional side file (see :mod:`.side_file`)
    <root>/masks/<stem>.pt           optional keep masks (zip holding a bool (H, W) tensor)
    <root>/<split>/metadata/<stem>.pt
    <root>/<split>/rgbs/<stem>.{jpg,JPG,png,PNG}
    <root>/<split>/depth/<stem>.npy  optional (side data), float32 (H, W) metres
"""

from __future__ import annotations

COORDINATES_FILE = "coordinates.pt"
MAPPINGS_FILE = "mappings.txt"
SIDE_FILE = "latitude.json"
MASKS_DIR = "masks"
METADATA_DIR = "metadata"
RGBS_DIR = "rgbs"
DEPTH_DIR = "depth"

#: Splits whose images own appearance-embedding rows (upstream §2.4).
APPEARANCE_SPLITS = ("train", "val")
#: Every split this package reads or writes; ``test`` holds evaluation flights.
KNOWN_SPLITS = ("train", "val", "test")
#: Image suffixes upstream accepts, in the order they are looked for.
IMAGE_SUFFIXES = (".jpg", ".JPG", ".png", ".PNG")
#: Upstream's ``val_scale_factor``: image width and height must be divisible by it.
SIZE_DIVISOR = 4


class DatasetError(ValueError):
    """A dataset on disk is missing a file or holds malformed data; the message names both."""
