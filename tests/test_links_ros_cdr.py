"""sensor_msgs Image / CompressedImage CDR as zenoh-bridge-ros2dds and rmw_zenoh carry them."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from latitude_edge.links.ros_cdr import (
    CdrError,
    decode_compressed_image,
    decode_image,
    decode_rmw_attachment,
    encode_compressed_image,
    encode_image,
    encode_rmw_attachment,
)


def _hand_built_image() -> bytes:
    """A 2x3 rgb8 Image laid out byte by byte from the CDR rules (alignment after the 4-byte header)."""
    body = struct.pack("<iI", 12, 345_678_000)           # stamp: 8 bytes (offset 0..8)
    body += struct.pack("<I", 1) + b"\x00"                # frame_id "": length 1 incl. NUL (8..13)
    body += b"\x00" * 3                                   # pad to 16
    body += struct.pack("<II", 2, 3)                      # height, width (16..24)
    body += struct.pack("<I", 5) + b"rgb8\x00"            # encoding (24..33)
    body += b"\x00"                                       # is_bigendian (33)
    body += b"\x00" * 2                                   # pad to 36
    body += struct.pack("<I", 9)                          # step (36..40)
    body += struct.pack("<I", 18) + bytes(range(18))      # data (40..62)
    return b"\x00\x01\x00\x00" + body


def test_image_layout_matches_the_cdr_rules() -> None:
    raw = _hand_built_image()
    assert len(raw) == 66  # as rosbags serialises it (autopilot notes 5.7)
    assert encode_image(12_345_678_000, "", 2, 3, "rgb8", 9, bytes(range(18))) == raw
    msg = decode_image(raw)
    assert (msg.stamp_usec, msg.frame_id, msg.height, msg.width, msg.encoding, msg.step) == (12_345_678, "", 2, 3, "rgb8", 9)
    assert bytes(msg.data) == bytes(range(18))


@pytest.mark.parametrize("little", [True, False])
def test_round_trips_both_byte_orders(little: bool) -> None:
    raw = encode_image(1_700_000_000_987_654_321, "camera_optical", 4, 5, "bgr8", 16, bytes(64), little=little)
    assert raw[:2] == (b"\x00\x01" if little else b"\x00\x00")
    msg = decode_image(raw)
    assert (msg.stamp_usec, msg.frame_id, msg.width, msg.step, len(msg.data)) == (1_700_000_000_987_654, "camera_optical", 5, 16, 64)
    jpeg = encode_compressed_image(5_000_000_001, "cam", "jpeg", b"\xff\xd8abc", little=little)
    c = decode_compressed_image(jpeg)
    assert (c.stamp_usec, c.frame_id, c.format, bytes(c.data)) == (5_000_000, "cam", "jpeg", b"\xff\xd8abc")


def test_step_times_height_must_equal_the_data() -> None:
    with pytest.raises(CdrError, match="step 9 x height 2 != 17"):
        decode_image(encode_image(0, "", 2, 3, "rgb8", 9, bytes(17)))
    with pytest.raises(CdrError, match="step 2 is shorter than width 3"):
        decode_image(encode_image(0, "", 2, 3, "rgb8", 2, bytes(4)))


@pytest.mark.parametrize(
    "raw, message",
    [
        (b"\x00", "shorter than the encapsulation header"),
        (b"\x00\x02\x00\x00" + bytes(40), "not plain CDR"),
        (b"\x00\x01\x00\x00" + struct.pack("<iI", 0, 2_000_000_000) + bytes(30), "nanosec"),
        (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 100) + b"ab", "truncated while reading header.frame_id"),
        (b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 2) + b"ab", "not a NUL-terminated string"),
    ],
)
def test_malformed_cdr(raw: bytes, message: str) -> None:
    with pytest.raises(CdrError, match=message):
        decode_image(raw)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.integers(0, 65))
def test_every_truncation_is_rejected(n: int) -> None:
    with pytest.raises(CdrError):
        decode_image(_hand_built_image()[:n])


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.binary(max_size=120))
def test_random_bytes_raise_only_cdr_error(data: bytes) -> None:
    for decode in (decode_image, decode_compressed_image):
        try:
            decode(b"\x00\x01\x00\x00" + data)
        except CdrError:
            pass


def test_rmw_attachment() -> None:
    gid = bytes(range(16))
    raw = encode_rmw_attachment(42, 1_700_000_000_000_000_123, gid)
    assert len(raw) == 33 and raw[16] == 16
    att = decode_rmw_attachment(raw)
    assert (att.sequence, att.source_time_ns, att.gid) == (42, 1_700_000_000_000_000_123, gid)
    with pytest.raises(CdrError, match="expected 33 bytes, got none"):
        decode_rmw_attachment(None)
    with pytest.raises(CdrError, match="got 32 bytes"):
        decode_rmw_attachment(raw[:32])
    with pytest.raises(CdrError, match="GID length byte is 15"):
        decode_rmw_attachment(raw[:16] + b"\x0f" + raw[17:])
