"""Reader of upstream Mega-NeRF datasets (``docs/upstream.md`` §2), with our optional side data.

Poses come back as (3, 4) c2w ``[R | t]`` with camera axes (right, up, back): normalised DRB as
stored (``ImageRecord.c2w_normalised``) and metric DRB metres (``ImageRecord.c2w_metric``). Every
malformed or missing piece raises :class:`~.layout.DatasetError` naming the file and key.
"""

from __future__ import annotations

import zipfile
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..camera import PinholeCamera
from ..frames import GeoReference, Normalisation
from .image_files import image_size, read_rgb, resize_rgb
from .layout import (
    APPEARANCE_SPLITS, COORDINATES_FILE, DEPTH_DIR, IMAGE_SUFFIXES, KNOWN_SPLITS, MAPPINGS_FILE, MASKS_DIR,
    METADATA_DIR, RGBS_DIR, SIDE_FILE, DatasetError,
)
from .metadata import parse_coordinates, parse_metadata
from .side_file import SideInfo
from .torch_files import load_pt


@dataclass(frozen=True, eq=False)
class ImageRecord:
    """One image of a dataset.

    ``name``: file stem (``000123``); ``appearance_index``: row of the appearance embedding,
    ``None`` for other splits (``test``): per image, the position of the metadata file name in
    the name-sorted union of train and val (upstream §2.4); per capture group, the position of
    the image's group in the sorted group names (:func:`load_dataset`). ``c2w_normalised``: (3, 4) float64,
    normalised DRB as stored. ``depth_path``/``mask_path``/``lighting``/``original_name``:
    ``None`` when the dataset has no such data.
    """

    name: str
    split: str
    appearance_index: int | None
    camera: PinholeCamera
    c2w_normalised: np.ndarray
    normalisation: Normalisation
    rgb_path: Path
    depth_path: Path | None = None
    mask_path: Path | None = None
    lighting: dict[str, Any] | None = None
    original_name: str | None = None

    @property
    def c2w_metric(self) -> np.ndarray:
        """(3, 4) float64 c2w in metric DRB (metres), rotation as stored."""
        return self.normalisation.pose_to_metric(self.c2w_normalised)


@dataclass(frozen=True, eq=False)
class Dataset:
    """A loaded dataset: normalisation, records (in the order of the requested splits, each
    name-sorted), the optional side file and the appearance table's rows.

    ``appearance_names[k]`` names row ``k``: a train or val image's file stem on disk (whichever
    splits were loaded), or a capture group when the dataset was loaded with
    ``appearance_groups`` (then also kept here, image stem -> group, for the map to record;
    empty: one row per image).
    """

    root: Path
    normalisation: Normalisation
    records: tuple[ImageRecord, ...]
    appearance_names: tuple[str, ...]
    side: SideInfo | None = None
    resize_mismatched: bool = False
    appearance_groups: Mapping[str, str] = field(default_factory=dict)

    @property
    def appearance_count(self) -> int:
        """Rows of the appearance table (images, or capture groups)."""
        return len(self.appearance_names)

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[ImageRecord]:
        return iter(self.records)

    def split(self, name: str) -> tuple[ImageRecord, ...]:
        """Records of split ``name`` (name-sorted); empty if that split was not loaded."""
        return tuple(r for r in self.records if r.split == name)

    def record(self, name: str) -> ImageRecord:
        """The record with file stem ``name``; ``KeyError`` if absent."""
        for r in self.records:
            if r.name == name:
                return r
        raise KeyError(f"{self.root}: no image named {name!r} in the loaded splits")

    @property
    def geo_reference(self) -> GeoReference | None:
        """WGS84 origin of the metric map frame (side file), or ``None``."""
        return None if self.side is None else self.side.geo_reference

    @property
    def ray_altitude_range_m(self) -> tuple[float, float] | None:
        """Metric DRB down-coordinates ``(top, ground)`` of the slab holding geometry, or ``None``."""
        return None if self.side is None else self.side.ray_altitude_range_m

    def load_rgb(self, record: ImageRecord) -> np.ndarray:
        """float32 (H, W, 3) RGB in [0, 1] at the metadata size.

        A decoded size other than W x H raises :class:`DatasetError`, unless the dataset was
        loaded with ``resize_mismatched=True`` (then it is resized, as upstream does).
        """
        rgb = read_rgb(record.rgb_path)
        w, h = record.camera.width, record.camera.height
        if rgb.shape[:2] != (h, w):
            if not self.resize_mismatched:
                raise DatasetError(_size_message(record.rgb_path, (rgb.shape[1], rgb.shape[0]), w, h))
            rgb = resize_rgb(rgb, w, h)
        return rgb

    def load_depth(self, record: ImageRecord) -> np.ndarray:
        """float32 (H, W) metric depth along each pixel's ray (metres, +inf for sky)."""
        if record.depth_path is None:
            raise DatasetError(f"{self.root}: image {record.name!r} has no depth (the side file declares none)")
        depth = _read_depth(record.depth_path, record.camera, mmap=False)
        if np.isnan(depth).any() or (depth <= 0).any():
            raise DatasetError(f"{record.depth_path}: expected depths > 0 or +inf, found NaN or non-positive values")
        return depth.astype(np.float32, copy=False)

    def load_mask(self, record: ImageRecord) -> np.ndarray | None:
        """bool (H, W) keep mask from ``masks/<stem>.pt`` (upstream zip format), or ``None``."""
        if record.mask_path is None:
            return None
        entry = f"{record.name}.pt"
        try:
            with zipfile.ZipFile(record.mask_path) as z:
                data = z.read(entry)
        except (zipfile.BadZipFile, KeyError) as e:
            raise DatasetError(f"{record.mask_path}: expected a zip holding {entry!r} ({e})") from None
        mask = load_pt(data, f"{record.mask_path}:{entry}")
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or tuple(mask.shape) != (record.camera.height, record.camera.width):
            got = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise DatasetError(f"{record.mask_path}: expected a bool tensor of shape {(record.camera.height, record.camera.width)}, got {got}")
        return mask.numpy()


def load_dataset(root: Path, splits: Sequence[str] = APPEARANCE_SPLITS, resize_mismatched: bool = False,
                 appearance_groups: Mapping[str, str] | None = None) -> Dataset:
    """Read the dataset at ``root`` (upstream layout, see :mod:`.layout`), loading ``splits``.

    Appearance indices always count train and val together, even when only one is loaded;
    loading ``train`` or ``val`` therefore needs both ``train/metadata`` and ``val/metadata``.
    By default (``appearance_groups`` ``None`` or empty, as in a map description without groups)
    each of those images has its own row (upstream); ``appearance_groups`` (image stem ->
    capture-group name, e.g. :attr:`SideInfo.capture_groups`) gives each group one row
    instead, shared by the images taken under one lighting (one survey line), so that every row
    is fitted to many views; an image it lacks raises :class:`DatasetError` naming it.
    Image sizes are checked against the metadata H x W from the file headers (refused with
    :class:`DatasetError`, unless ``resize_mismatched``). Side data (depth, lighting,
    geo-reference) is read from ``latitude.json`` when present and is ``None`` otherwise.
    """
    root = Path(root)
    unknown = [s for s in splits if s not in KNOWN_SPLITS]
    if unknown or len(set(splits)) != len(splits) or not splits:
        raise ValueError(f"splits: expected distinct names from {list(KNOWN_SPLITS)}, got {list(splits)}")
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset directory not found")
    normalisation = parse_coordinates(load_pt(root / COORDINATES_FILE, str(root / COORDINATES_FILE)), str(root / COORDINATES_FILE))
    side = SideInfo.read(root / SIDE_FILE) if (root / SIDE_FILE).is_file() else None
    appearance, names = _appearance_indices(root, any(s in APPEARANCE_SPLITS for s in splits), appearance_groups)
    originals = _read_mappings(root / MAPPINGS_FILE)
    records = []
    for split in splits:
        for stem, meta_path, rgb_path in _pair_files(root, split):
            camera, c2w = parse_metadata(load_pt(meta_path, str(meta_path)), str(meta_path))
            if not resize_mismatched:
                size = image_size(rgb_path)
                if size != (camera.width, camera.height):
                    raise DatasetError(_size_message(rgb_path, size, camera.width, camera.height))
            mask_path = root / MASKS_DIR / f"{stem}.pt"
            records.append(ImageRecord(
                name=stem, split=split, appearance_index=appearance.get(meta_path.name) if split in APPEARANCE_SPLITS else None,
                camera=camera, c2w_normalised=c2w, normalisation=normalisation, rgb_path=rgb_path,
                depth_path=_depth_path(root, split, stem, camera, side), mask_path=mask_path if mask_path.is_file() else None,
                lighting=None if side is None else side.lighting.get(stem), original_name=originals.get(meta_path.name),
            ))
    groups = {n: appearance_groups[n] for n in names} if appearance_groups else {}
    return Dataset(root, normalisation, tuple(records), tuple(sorted(set(groups.values())) if groups else names), side,
                   resize_mismatched, groups)


def _size_message(path: Path, size: tuple[int, int], width: int, height: int) -> str:
    return f"{path}: image is {size[0]}x{size[1]} but its metadata says W x H = {width}x{height}"


def _metadata_dir(root: Path, split: str) -> Path:
    meta = root / split / METADATA_DIR
    if not meta.is_dir():
        raise DatasetError(f"{meta}: split directory not found (expected <root>/{split}/{METADATA_DIR}/*.pt)")
    return meta


def _appearance_indices(root: Path, need_both: bool, groups: Mapping[str, str] | None) -> tuple[dict[str, int], list[str]]:
    """Metadata file name -> appearance row, and the name-sorted stems of the train and val images.

    The row is the file's position in the name-sorted union of train and val (upstream §2.4),
    or with ``groups`` (stem -> group) the position of its group among the sorted group names.
    """
    files: list[str] = []
    for split in APPEARANCE_SPLITS:
        if need_both or (root / split / METADATA_DIR).is_dir():
            files.extend(p.name for p in _metadata_dir(root, split).glob("*.pt"))
    dupes = sorted(n for n, c in Counter(files).items() if c > 1)
    if dupes:
        raise DatasetError(f"{root}: metadata file(s) {dupes[:5]} appear in both train and val; names must be unique")
    files.sort()
    stems = [Path(n).stem for n in files]
    if not groups:
        return {n: i for i, n in enumerate(files)}, stems
    missing = [s for s in stems if not isinstance(groups.get(s), str) or not groups.get(s)]
    if missing:
        raise DatasetError(f"{root}: appearance groups name no capture group for image(s) {missing[:5]}"
                           f"{' ...' if len(missing) > 5 else ''} (every train and val image needs one)")
    rows = {g: i for i, g in enumerate(sorted({groups[s] for s in stems}))}
    return {n: rows[groups[s]] for n, s in zip(files, stems)}, stems


def _pair_files(root: Path, split: str) -> list[tuple[str, Path, Path]]:
    """``(stem, metadata path, image path)`` of one split, sorted by metadata file name."""
    meta_dir = _metadata_dir(root, split)
    rgb_dir = root / split / RGBS_DIR
    if not rgb_dir.is_dir():
        raise DatasetError(f"{rgb_dir}: image directory not found (expected <root>/{split}/{RGBS_DIR}/<stem>.png|jpg)")
    images: dict[str, Path] = {}
    for p in sorted(rgb_dir.iterdir()):
        if p.suffix in IMAGE_SUFFIXES:
            if p.stem in images:
                raise DatasetError(f"{rgb_dir}: two images for stem {p.stem!r} ({images[p.stem].name}, {p.name})")
            images[p.stem] = p
    metas = {p.stem: p for p in sorted(meta_dir.glob("*.pt"))}
    orphans = sorted(set(images) - set(metas))
    if orphans:
        raise DatasetError(f"{rgb_dir}: image(s) without metadata: {orphans[:5]} (expected {meta_dir}/<stem>.pt)")
    missing = sorted(set(metas) - set(images))
    if missing:
        raise DatasetError(f"{meta_dir}: metadata without image: {missing[:5]} (expected {rgb_dir}/<stem>{{{','.join(IMAGE_SUFFIXES)}}})")
    return [(stem, metas[stem], images[stem]) for stem in sorted(metas, key=lambda s: metas[s].name)]


def _read_mappings(path: Path) -> dict[str, str]:
    """``mappings.txt`` (optional): metadata file name -> original image name."""
    if not path.is_file():
        return {}
    out = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        original, sep, meta = line.rpartition(",")
        if not sep or not original or not meta.endswith(".pt"):
            raise DatasetError(f"{path}:{n}: expected 'original_name,metadata_name.pt', got {line!r}")
        out[meta.strip()] = original.strip()
    return out


def _depth_path(root: Path, split: str, stem: str, camera: PinholeCamera, side: SideInfo | None) -> Path | None:
    """The declared depth file of an image (header checked), or ``None`` without declared depth."""
    if side is None or not side.has_depth:
        return None
    path = root / split / DEPTH_DIR / f"{stem}.npy"
    if not path.is_file():
        raise DatasetError(f"{path}: depth file not found ({SIDE_FILE} declares depth for every image)")
    _read_depth(path, camera, mmap=True)
    return path


def _read_depth(path: Path, camera: PinholeCamera, mmap: bool) -> np.ndarray:
    """A depth ``.npy`` (memory-mapped: header only) checked to be float (H, W)."""
    try:
        depth = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path}: cannot read as a .npy array ({e})") from None
    if depth.shape != (camera.height, camera.width) or depth.dtype.kind != "f":
        raise DatasetError(f"{path}: expected a float array of shape {(camera.height, camera.width)}, got {depth.dtype} {depth.shape}")
    return depth
