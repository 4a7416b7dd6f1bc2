"""Image files of a dataset: size from the header (no decoding), and decoding to float RGB.

Sizes are ``(width, height)`` in pixels. RGB arrays are float32 (H, W, 3) in [0, 1].
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from .layout import DatasetError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (baseline, progressive, lossless, ...): all but DHT, JPG, DAC.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
#: Markers without a length field.
_JPEG_STANDALONE = frozenset(range(0xD0, 0xDA)) | {0x01}


def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of a PNG or JPEG read from its header; :class:`DatasetError` otherwise."""
    with open(path, "rb") as f:
        head = f.read(24)
        if head.startswith(_PNG_SIGNATURE) and head[12:16] == b"IHDR":
            return struct.unpack(">II", head[16:24])
        if head.startswith(b"\xff\xd8"):
            f.seek(2)
            return _jpeg_size(f, path)
    raise DatasetError(f"{path}: not a PNG or JPEG file")


def _jpeg_size(f, path: Path) -> tuple[int, int]:
    while True:
        byte = f.read(1)
        if not byte:
            break
        if byte != b"\xff":
            continue
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes
            marker = f.read(1)
        if not marker:
            break
        code = marker[0]
        if code in _JPEG_STANDALONE or code == 0x00:
            continue
        length_bytes = f.read(2)
        if len(length_bytes) < 2:
            break
        (length,) = struct.unpack(">H", length_bytes)
        if code in _JPEG_SOF:
            sof = f.read(5)
            if len(sof) < 5:
                break
            height, width = struct.unpack(">HH", sof[1:5])
            return width, height
        f.seek(length - 2, 1)
    raise DatasetError(f"{path}: JPEG without a readable frame header")


def read_rgb(path: Path) -> np.ndarray:
    """Decode an 8- or 16-bit PNG/JPEG (grey, RGB or RGBA) -> float32 (H, W, 3) RGB in [0, 1]."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot decode image")
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype)
    if scale is None:
        raise DatasetError(f"{path}: expected 8- or 16-bit pixels, got {img.dtype}")
    if img.ndim == 2:
        img = img[:, :, None].repeat(3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    return (img[:, :, ::-1].astype(np.float32) / np.float32(scale)).copy()


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize float RGB (H, W, 3) to ``width x height``: area filter when shrinking, else Lanczos.

    Upstream resizes mismatched images with PIL's LANCZOS; results differ slightly from it.
    """
    shrink = width < rgb.shape[1] or height < rgb.shape[0]
    out = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LANCZOS4)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Encode float RGB (H, W, 3) in [0, 1] as an 8-bit lossless PNG (rounded, clipped)."""
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{path}: expected an (H, W, 3) RGB array, got shape {arr.shape}")
    u8 = np.round(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)
    if not cv2.imwrite(str(path), np.ascontiguousarray(u8[:, :, ::-1])):
        raise OSError(f"{path}: cannot write PNG")
