"""Image bytes -> (H, W, 3) uint8 RGB, checking the size *before* decoding.

JPEG and PNG dimensions are read from their headers (SOFn segment, IHDR chunk) so a
wrong-sized or decompression-bomb image is refused without allocating its pixels. Raw rows may
be padded (``step`` bytes per row, as sensor_msgs/Image allows).
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); not DHT/JPG/DAC.
_JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD9)})
_RAW_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


class ImageError(ValueError):
    """Bytes that are not a decodable image; ``wrong_size`` tells a size mismatch apart."""

    def __init__(self, message: str, wrong_size: bool = False) -> None:
        super().__init__(message)
        self.wrong_size = wrong_size


def compressed_size(data: bytes | memoryview) -> tuple[int, int]:
    """``(width, height)`` from a JPEG or PNG header, without decoding."""
    buf = bytes(data[:64]) if bytes(data[:8]) == _PNG_SIGNATURE else None
    if buf is not None:
        if len(buf) < 24 or buf[12:16] != b"IHDR":
            raise ImageError("png: missing IHDR chunk")
        return struct.unpack(">II", buf[16:24])
    view = memoryview(data)
    if bytes(view[:2]) != b"\xff\xd8":
        raise ImageError("image: neither a JPEG (FFD8) nor a PNG signature")
    pos = 2
    while pos + 4 <= len(view):
        if view[pos] != 0xFF:
            raise ImageError(f"jpeg: expected a marker at byte {pos}")
        marker = view[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        (length,) = struct.unpack(">H", view[pos + 2:pos + 4])
        if marker in _JPEG_SOF:
            if pos + 9 > len(view):
                break
            height, width = struct.unpack(">HH", view[pos + 5:pos + 9])
            return width, height
        if marker == 0xDA or length < 2:
            break
        pos += 2 + length
    raise ImageError("jpeg: no frame header (SOF) before the image data")


def decode_compressed(data: bytes | memoryview, width: int, height: int) -> np.ndarray:
    """Decode a JPEG/PNG that must be ``width x height`` into (H, W, 3) uint8 RGB."""
    w, h = compressed_size(data)
    if (w, h) != (width, height):
        raise ImageError(f"image is {w}x{h}, expected {width}x{height}", wrong_size=True)
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ImageError("image: OpenCV could not decode it (truncated or corrupt)")
    if bgr.shape[:2] != (height, width):
        raise ImageError(f"image decoded to {bgr.shape[1]}x{bgr.shape[0]}, expected {width}x{height}", wrong_size=True)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_raw(data: bytes | memoryview, width: int, height: int, encoding: str, step: int | None = None) -> np.ndarray:
    """Raw pixels (``rgb8``, ``bgr8``, ``mono8``, ``rgba8``, ``bgra8``; ``step`` bytes per row) -> RGB."""
    channels = _RAW_CHANNELS.get(encoding)
    if channels is None:
        raise ImageError(f"image: unsupported raw encoding {encoding!r} (expected one of {sorted(_RAW_CHANNELS)})")
    step = width * channels if step is None else step
    if step < width * channels or len(data) != step * height:
        raise ImageError(f"image: {encoding} {width}x{height} with step {step} needs {step * height} bytes, got {len(data)}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :width * channels]
    pixels = rows.reshape(height, width, channels)
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=2)
    if encoding.startswith("bgr"):
        return np.ascontiguousarray(pixels[..., 2::-1])
    return np.ascontiguousarray(pixels[..., :3])
