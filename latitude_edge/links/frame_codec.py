"""The latitude camera-frame payload, version 1 (one Zenoh sample = one frame).

Layout (little-endian, 96-byte header, then ``data_len`` image bytes)::

    offset  type      field
    0       4 bytes   magic b"LTFR"
    4       uint16    version = 1
    6       uint8     encoding: 0 rgb8, 1 bgr8, 2 mono8 (raw, row-major, no padding), 3 jpeg, 4 png
    7       uint8     flags = 0 (reserved)
    8       uint32    seq: frame counter of the publisher (wraps); gaps count as dropped frames
    12      uint32    width   (pixels)
    16      uint32    height  (pixels)
    20      uint32    data_len (bytes after the header; the payload is exactly 96 + data_len)
    24      uint64    capture_usec: exposure time, microseconds, on the daemon's clock
    32      4 x f64   fx, fy, cx, cy of the raw image (pixels, pixel centres at +0.5)
    64      4 x f64   k1, k2, p1, p2 (OpenCV distortion of the raw image)
    96      bytes     image data

This module checks structure only (magic, version, lengths, encoding); whether the numbers make
sense (finite intrinsics, the expected size) is for the daemon to judge.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np

from ..camera import PinholeCamera

MAGIC = b"LTFR"
VERSION = 1
_HEADER = struct.Struct("<4sHBBIIIIQ4d4d")
HEADER_SIZE = _HEADER.size  # 96


class FrameEncoding(IntEnum):
    """How the image bytes are stored."""

    RGB8 = 0
    BGR8 = 1
    MONO8 = 2
    JPEG = 3
    PNG = 4

    @property
    def channels(self) -> int:
        """Channels of the raw encodings (1 or 3); compressed ones report 0."""
        return {FrameEncoding.RGB8: 3, FrameEncoding.BGR8: 3, FrameEncoding.MONO8: 1}.get(self, 0)


class FrameFormatError(ValueError):
    """A payload that is not a well-formed version-1 frame."""


@dataclass(frozen=True)
class FrameHeader:
    """The decoded header; intrinsics ``(fx, fy, cx, cy)`` and ``distortion`` as sent (unchecked)."""

    seq: int
    capture_usec: int
    width: int
    height: int
    encoding: FrameEncoding
    intrinsics: tuple[float, float, float, float]
    distortion: tuple[float, float, float, float]
    data_len: int


def encode_frame(seq: int, capture_usec: int, camera: PinholeCamera, encoding: FrameEncoding, data: bytes) -> bytes:
    """Header + ``data`` for a frame of ``camera``'s size (``data`` already in ``encoding``)."""
    header = _HEADER.pack(MAGIC, VERSION, int(encoding), 0, seq & 0xFFFFFFFF, camera.width, camera.height, len(data),
                          capture_usec, camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion)
    return header + bytes(data)


def encode_image_frame(seq: int, capture_usec: int, camera: PinholeCamera, rgb: np.ndarray,
                       encoding: FrameEncoding = FrameEncoding.JPEG, jpeg_quality: int = 90) -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as a frame (JPEG/PNG via OpenCV, or raw rgb8/bgr8)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.shape != (camera.height, camera.width, 3):
        raise ValueError(f"image: expected shape {(camera.height, camera.width, 3)} for the camera, got {rgb.shape}")
    if encoding == FrameEncoding.RGB8:
        data = rgb.tobytes()
    elif encoding == FrameEncoding.BGR8:
        data = rgb[..., ::-1].tobytes()
    elif encoding in (FrameEncoding.JPEG, FrameEncoding.PNG):
        ext, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]) if encoding == FrameEncoding.JPEG else (".png", [])
        ok, buf = cv2.imencode(ext, rgb[..., ::-1], params)
        if not ok:
            raise ValueError(f"image: OpenCV could not encode {encoding.name}")
        data = buf.tobytes()
    else:
        raise ValueError(f"encoding: encode_image_frame takes RGB images; {encoding.name} needs encode_frame")
    return encode_frame(seq, capture_usec, camera, encoding, data)


def decode_frame(payload: bytes | memoryview) -> tuple[FrameHeader, memoryview]:
    """Split a payload into its header and a view of the image bytes; raises :class:`FrameFormatError`."""
    view = memoryview(payload)
    if len(view) < HEADER_SIZE:
        raise FrameFormatError(f"frame: {len(view)} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, version, enc, flags, seq, width, height, data_len, usec, *nums = _HEADER.unpack_from(view)
    if magic != MAGIC:
        raise FrameFormatError(f"frame: bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise FrameFormatError(f"frame: version {version} is not supported (this daemon reads version {VERSION})")
    if flags != 0:
        raise FrameFormatError(f"frame: reserved flags must be 0, got {flags}")
    try:
        encoding = FrameEncoding(enc)
    except ValueError:
        raise FrameFormatError(f"frame: unknown encoding {enc}") from None
    if len(view) != HEADER_SIZE + data_len:
        raise FrameFormatError(f"frame: header says {data_len} data bytes, payload has {len(view) - HEADER_SIZE}")
    if width == 0 or height == 0:
        raise FrameFormatError(f"frame: image size {width}x{height} is empty")
    if encoding.channels and data_len != width * height * encoding.channels:
        raise FrameFormatError(f"frame: {encoding.name.lower()} {width}x{height} needs {width * height * encoding.channels} bytes, got {data_len}")
    header = FrameHeader(seq, usec, width, height, encoding, tuple(nums[:4]), tuple(nums[4:]), data_len)
    return header, view[HEADER_SIZE:]
