"""sensor_msgs/Image and sensor_msgs/CompressedImage in CDR, as ROS 2 cameras reach Zenoh.

zenoh-bridge-ros2dds forwards the raw DDS sample and rmw_zenoh publishes the same bytes: a
4-byte encapsulation header (``00 01`` CDR little-endian, ``00 00`` big-endian, then two option
bytes), then the message with every primitive aligned to its size counted from the byte after
the header::

    std_msgs/Header:  int32 sec, uint32 nanosec, string frame_id
    Image:            uint32 height, uint32 width, string encoding, uint8 is_bigendian,
                      uint32 step, uint8[] data
    CompressedImage:  string format, uint8[] data

Strings are a uint32 length that counts the terminating NUL, the bytes, then the NUL;
sequences are a uint32 count then the items. ``header.stamp`` is the acquisition time.

rmw_zenoh also attaches 33 bytes to each sample: int64 sequence number, int64 source time (ns
since the UNIX epoch), then the 16-byte publisher GID behind a one-byte length (16).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

_CDR_BE = b"\x00\x00"
_CDR_LE = b"\x00\x01"
_RMW_ATTACHMENT = struct.Struct("<qqB16s")


class CdrError(ValueError):
    """Bytes that are not the expected CDR message."""


@dataclass(frozen=True)
class RosImage:
    """A decoded sensor_msgs/Image; ``data`` is a view into the sample (no copy)."""

    stamp_usec: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview


@dataclass(frozen=True)
class RosCompressedImage:
    """A decoded sensor_msgs/CompressedImage (``format`` e.g. ``"jpeg"``, ``"png"``)."""

    stamp_usec: int
    frame_id: str
    format: str
    data: memoryview


@dataclass(frozen=True)
class RmwAttachment:
    """The rmw_zenoh sample attachment: publisher sequence number, source time (ns), GID."""

    sequence: int
    source_time_ns: int
    gid: bytes


class _Reader:
    """Sequential CDR reader; offsets for alignment count from the end of the 4-byte header."""

    def __init__(self, buf: memoryview, little: bool) -> None:
        self._buf = buf
        self._pos = 4
        self._order = "<" if little else ">"

    def _align(self, n: int) -> None:
        self._pos += (-(self._pos - 4)) % n

    def _take(self, n: int, what: str) -> memoryview:
        if n < 0 or self._pos + n > len(self._buf):
            raise CdrError(f"cdr: truncated while reading {what} ({len(self._buf)} bytes)")
        out = self._buf[self._pos:self._pos + n]
        self._pos += n
        return out

    def number(self, code: str, what: str) -> int:
        size = struct.calcsize(code)
        self._align(size)
        return struct.unpack(self._order + code, self._take(size, what))[0]

    def string(self, what: str) -> str:
        n = self.number("I", what)
        raw = self._take(n, what)
        if n == 0 or raw[-1] != 0:
            raise CdrError(f"cdr: {what} is not a NUL-terminated string")
        try:
            return bytes(raw[:-1]).decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError(f"cdr: {what} is not UTF-8") from None

    def octets(self, what: str) -> memoryview:
        return self._take(self.number("I", what), what)

    def stamp_usec(self) -> int:
        sec = self.number("i", "header.stamp.sec")
        nanosec = self.number("I", "header.stamp.nanosec")
        if nanosec >= 1_000_000_000:
            raise CdrError(f"cdr: header.stamp.nanosec {nanosec} is not below 1e9")
        return sec * 1_000_000 + nanosec // 1000


def _reader(payload: bytes | memoryview) -> _Reader:
    buf = memoryview(payload)
    if len(buf) < 4:
        raise CdrError(f"cdr: {len(buf)} bytes is shorter than the encapsulation header")
    kind = bytes(buf[:2])
    if kind not in (_CDR_LE, _CDR_BE):
        raise CdrError(f"cdr: encapsulation {kind.hex()} is not plain CDR (expected 0001 little- or 0000 big-endian)")
    return _Reader(buf, little=kind == _CDR_LE)


def decode_image(payload: bytes | memoryview) -> RosImage:
    """Decode sensor_msgs/Image; rejects ``step * height != len(data)`` and ``step`` too small."""
    r = _reader(payload)
    stamp = r.stamp_usec()
    frame_id = r.string("header.frame_id")
    height = r.number("I", "height")
    width = r.number("I", "width")
    encoding = r.string("encoding")
    is_bigendian = bool(r.number("B", "is_bigendian"))
    step = r.number("I", "step")
    data = r.octets("data")
    if step * height != len(data):
        raise CdrError(f"cdr: Image step {step} x height {height} != {len(data)} data bytes")
    if step < width:
        raise CdrError(f"cdr: Image step {step} is shorter than width {width}")
    return RosImage(stamp, frame_id, height, width, encoding, is_bigendian, step, data)


def decode_compressed_image(payload: bytes | memoryview) -> RosCompressedImage:
    """Decode sensor_msgs/CompressedImage."""
    r = _reader(payload)
    stamp = r.stamp_usec()
    frame_id = r.string("header.frame_id")
    fmt = r.string("format")
    data = r.octets("data")
    return RosCompressedImage(stamp, frame_id, fmt, data)


class _Writer:
    def __init__(self, little: bool) -> None:
        self._out = bytearray(_CDR_LE if little else _CDR_BE) + b"\x00\x00"
        self._order = "<" if little else ">"

    def number(self, code: str, value: int) -> None:
        size = struct.calcsize(code)
        self._out += b"\x00" * ((-(len(self._out) - 4)) % size)
        self._out += struct.pack(self._order + code, value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.number("I", len(raw))
        self._out += raw

    def octets(self, data: bytes) -> None:
        self.number("I", len(data))
        self._out += data

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.number("i", stamp_ns // 1_000_000_000)
        self.number("I", stamp_ns % 1_000_000_000)
        self.string(frame_id)


def encode_image(stamp_ns: int, frame_id: str, height: int, width: int, encoding: str, step: int, data: bytes,
                 *, is_bigendian: bool = False, little: bool = True) -> bytes:
    """sensor_msgs/Image as CDR with its encapsulation header (``stamp_ns`` since the epoch)."""
    w = _Writer(little)
    w.header(stamp_ns, frame_id)
    w.number("I", height)
    w.number("I", width)
    w.string(encoding)
    w.number("B", int(is_bigendian))
    w.number("I", step)
    w.octets(bytes(data))
    return bytes(w._out)


def encode_compressed_image(stamp_ns: int, frame_id: str, fmt: str, data: bytes, *, little: bool = True) -> bytes:
    """sensor_msgs/CompressedImage as CDR with its encapsulation header."""
    w = _Writer(little)
    w.header(stamp_ns, frame_id)
    w.string(fmt)
    w.octets(bytes(data))
    return bytes(w._out)


def decode_rmw_attachment(attachment: bytes | None) -> RmwAttachment:
    """Parse the 33-byte rmw_zenoh attachment; anything else raises :class:`CdrError`."""
    if attachment is None or len(attachment) != _RMW_ATTACHMENT.size:
        got = "none" if attachment is None else f"{len(attachment)} bytes"
        raise CdrError(f"rmw_zenoh attachment: expected {_RMW_ATTACHMENT.size} bytes, got {got}")
    seq, source_ns, gid_len, gid = _RMW_ATTACHMENT.unpack(attachment)
    if gid_len != 16:
        raise CdrError(f"rmw_zenoh attachment: GID length byte is {gid_len}, expected 16")
    return RmwAttachment(seq, source_ns, gid)


def encode_rmw_attachment(sequence: int, source_time_ns: int, gid: bytes) -> bytes:
    """The 33-byte rmw_zenoh attachment (for publishers that imitate rmw_zenoh)."""
    if len(gid) != 16:
        raise ValueError(f"gid: expected 16 bytes, got {len(gid)}")
    return _RMW_ATTACHMENT.pack(sequence, source_time_ns, 16, gid)
