"""The latitude frame payload: layout, round trips, and rejection of malformed bytes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from latitude_edge.camera import PinholeCamera
from latitude_edge.links.frame_codec import (
    HEADER_SIZE,
    FrameEncoding,
    FrameFormatError,
    decode_frame,
    encode_frame,
    encode_image_frame,
)

CAM = PinholeCamera(8, 6, 7.0, 7.5, 4.0, 3.0, (0.01, -0.02, 0.001, 0.002))


def test_header_layout_is_the_documented_one() -> None:
    payload = encode_frame(7, 1_700_000_000_123_456, CAM, FrameEncoding.RGB8, bytes(8 * 6 * 3))
    assert HEADER_SIZE == 96 and len(payload) == 96 + 144
    assert payload[:4] == b"LTFR"
    version, enc, flags, seq, w, h, n, usec = struct.unpack_from("<HBBIIIIQ", payload, 4)
    assert (version, enc, flags, seq, w, h, n, usec) == (1, 0, 0, 7, 8, 6, 144, 1_700_000_000_123_456)
    assert struct.unpack_from("<8d", payload, 32) == (7.0, 7.5, 4.0, 3.0, 0.01, -0.02, 0.001, 0.002)


@pytest.mark.parametrize("encoding", [FrameEncoding.RGB8, FrameEncoding.BGR8, FrameEncoding.PNG, FrameEncoding.JPEG])
def test_round_trip(encoding: FrameEncoding) -> None:
    rgb = np.random.default_rng(1).integers(0, 255, (6, 8, 3), dtype=np.uint8)
    header, data = decode_frame(encode_image_frame(3, 42, CAM, rgb, encoding))
    assert (header.seq, header.capture_usec, header.width, header.height, header.encoding) == (3, 42, 8, 6, encoding)
    assert header.intrinsics == (7.0, 7.5, 4.0, 3.0) and header.distortion == CAM.distortion
    assert header.data_len == len(data)
    if encoding == FrameEncoding.RGB8:
        assert bytes(data) == rgb.tobytes()
    if encoding == FrameEncoding.BGR8:
        assert bytes(data) == rgb[..., ::-1].tobytes()


def _good() -> bytes:
    return encode_frame(1, 2, CAM, FrameEncoding.MONO8, bytes(48))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda b: b[:50], "shorter than the 96-byte header"),
        (lambda b: b"XXXX" + b[4:], "bad magic"),
        (lambda b: b[:4] + struct.pack("<H", 2) + b[6:], "version 2 is not supported"),
        (lambda b: b[:6] + bytes([9]) + b[7:], "unknown encoding 9"),
        (lambda b: b[:7] + bytes([1]) + b[8:], "reserved flags"),
        (lambda b: b[:-1], "header says 48 data bytes, payload has 47"),
        (lambda b: b + b"\x00", "header says 48 data bytes, payload has 49"),
        (lambda b: b[:12] + struct.pack("<I", 0) + b[16:], "is empty"),
    ],
)
def test_malformed_payloads_are_rejected(mutate, message: str) -> None:
    with pytest.raises(FrameFormatError, match=message):
        decode_frame(mutate(_good()))


def test_raw_size_must_match_the_declared_image() -> None:
    payload = encode_frame(1, 2, CAM, FrameEncoding.RGB8, bytes(10))
    with pytest.raises(FrameFormatError, match="rgb8 8x6 needs 144 bytes, got 10"):
        decode_frame(payload)


def test_image_shape_must_match_the_camera() -> None:
    with pytest.raises(ValueError, match=r"expected shape \(6, 8, 3\)"):
        encode_image_frame(1, 2, CAM, np.zeros((5, 8, 3), np.uint8))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_frame_format_error(data: bytes) -> None:
    try:
        decode_frame(data)
    except FrameFormatError:
        pass


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.integers(0, HEADER_SIZE + 47))
def test_every_truncation_is_rejected(n: int) -> None:
    with pytest.raises(FrameFormatError):
        decode_frame(_good()[:n])
