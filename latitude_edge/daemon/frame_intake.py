"""Zenoh sample -> validated, undistorted :class:`~latitude_edge.daemon.localiser.Frame`.

Checks run cheapest first, and each failure raises :class:`FrameRejected` with one reason:

``oversize``        payload over ``max_payload_bytes`` (checked on the length, before any copy)
``malformed``       not a well-formed payload of the configured format (bad header, CDR, ...)
``no_attachment``   rmw_zenoh attachment required but missing or malformed
``bad_intrinsics``  non-finite or non-positive intrinsics / distortion in the payload
``wrong_size``      image size differs from the map's (``[frames] width/height``), the
                    camera's, or from what the header declares (read before decoding)
``stale``/``future``  capture time too old / too far ahead of the daemon clock
``out_of_order``    capture time not after the last accepted frame's
``decode_error``    truncated or corrupt image bytes, unsupported pixel encoding

Sequence-number gaps (latitude ``seq``, rmw_zenoh sequence) are counted in :attr:`dropped`:
frames the publisher sent that the daemon never got to (superseded in the ring or lost).
Distorted images are undistorted with ``cv2.remap`` and maps cached per camera.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Protocol

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..config import CameraSection, FramesSection
from ..links import frame_codec, ros_cdr
from ..links.clock import Clock
from .image_decode import ImageError, decode_compressed, decode_raw
from .localiser import Frame

_MAP_CACHE = 4
#: Every reason a frame can be rejected for, cheapest check first.
REASONS = ("oversize", "malformed", "no_attachment", "bad_intrinsics", "wrong_size", "stale", "future", "out_of_order", "decode_error")
_RAW_NAMES = {frame_codec.FrameEncoding.RGB8: "rgb8", frame_codec.FrameEncoding.BGR8: "bgr8", frame_codec.FrameEncoding.MONO8: "mono8"}


class Payload(Protocol):
    """What a Zenoh payload offers (``zenoh.ZBytes``): a length, and the bytes on demand."""

    def __len__(self) -> int: ...

    def to_bytes(self) -> bytes: ...


class FrameRejected(Exception):
    """A frame the daemon will not process; ``reason`` is one of the module's reasons."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class FrameIntake:
    """Stateful validator (it remembers the last accepted capture time and sequence number)."""

    def __init__(self, frames: FramesSection, camera: CameraSection, clock: Clock) -> None:
        self._cfg = frames
        self._camera = camera.to_camera() if camera.configured else None
        self._clock = clock
        self._last_usec: int | None = None
        self._last_seq: int | None = None
        self._maps: OrderedDict[PinholeCamera, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self.dropped = 0

    def accept(self, payload: Payload, attachment: Payload | None, source: str) -> Frame:
        """Validate and decode one sample; raises :class:`FrameRejected`."""
        size = len(payload)
        if size > self._cfg.max_payload_bytes:
            raise FrameRejected("oversize", f"{size} bytes > max_payload_bytes {self._cfg.max_payload_bytes}")
        data = payload.to_bytes()
        if self._cfg.format == "latitude":
            return self._accept_latitude(data, source)
        seq = -1
        if self._cfg.require_rmw_attachment:
            try:
                seq = ros_cdr.decode_rmw_attachment(None if attachment is None else attachment.to_bytes()).sequence
            except ros_cdr.CdrError as e:
                raise FrameRejected("no_attachment", str(e)) from None
        return self._accept_ros(data, seq, source)

    def _accept_latitude(self, data: bytes, source: str) -> Frame:
        try:
            header, pixels = frame_codec.decode_frame(data)
        except frame_codec.FrameFormatError as e:
            raise FrameRejected("malformed", str(e)) from None
        self._count_gap(header.seq, 1 << 32)
        try:
            camera = PinholeCamera.from_intrinsics(header.width, header.height, header.intrinsics, header.distortion)
        except ValueError as e:
            raise FrameRejected("bad_intrinsics", str(e)) from None
        self._check_size(camera)
        self._check_time(header.capture_usec)
        try:
            if header.encoding in _RAW_NAMES:
                rgb = decode_raw(pixels, camera.width, camera.height, _RAW_NAMES[header.encoding])
            else:
                rgb = decode_compressed(pixels, camera.width, camera.height)
        except ImageError as e:
            raise FrameRejected("wrong_size" if e.wrong_size else "decode_error", str(e)) from None
        return self._finish(rgb, camera, header.capture_usec, header.seq, source)

    def _accept_ros(self, data: bytes, seq: int, source: str) -> Frame:
        if seq >= 0:
            self._count_gap(seq, 1 << 63)
        camera = self._camera
        try:
            msg = ros_cdr.decode_image(data) if self._cfg.format == "ros_image" else ros_cdr.decode_compressed_image(data)
        except ros_cdr.CdrError as e:
            raise FrameRejected("malformed", str(e)) from None
        if isinstance(msg, ros_cdr.RosImage) and (msg.width, msg.height) != (camera.width, camera.height):
            raise FrameRejected("wrong_size", f"image is {msg.width}x{msg.height}, [camera] is {camera.width}x{camera.height}")
        self._check_time(msg.stamp_usec)
        try:
            if isinstance(msg, ros_cdr.RosImage):
                rgb = decode_raw(msg.data, msg.width, msg.height, msg.encoding, msg.step)
            else:
                rgb = decode_compressed(msg.data, camera.width, camera.height)
        except ImageError as e:
            raise FrameRejected("wrong_size" if e.wrong_size else "decode_error", str(e)) from None
        return self._finish(rgb, camera, msg.stamp_usec, seq, source)

    def _count_gap(self, seq: int, modulo: int) -> None:
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) % modulo
            if gap < modulo // 2:
                self.dropped += gap
        self._last_seq = seq

    def _check_size(self, camera: PinholeCamera) -> None:
        want = (self._cfg.width, self._cfg.height)
        if self._cfg.width and (camera.width, camera.height) != want:
            raise FrameRejected("wrong_size", f"image is {camera.width}x{camera.height}, the map expects {want[0]}x{want[1]}")

    def _check_time(self, usec: int) -> None:
        age_ms = (self._clock.now_us() - usec) / 1000.0
        if age_ms > self._cfg.max_age_ms:
            raise FrameRejected("stale", f"captured {age_ms:.0f} ms ago > max_age_ms {self._cfg.max_age_ms:g} (same [daemon] clock?)")
        if -age_ms > self._cfg.max_future_ms:
            raise FrameRejected("future", f"captured {-age_ms:.0f} ms in the future > max_future_ms {self._cfg.max_future_ms:g} (same [daemon] clock?)")
        if self._last_usec is not None and usec <= self._last_usec:
            raise FrameRejected("out_of_order", f"capture time {usec} is not after the last accepted {self._last_usec}")

    def _finish(self, rgb: np.ndarray, camera: PinholeCamera, usec: int, seq: int, source: str) -> Frame:
        if camera.has_distortion:
            if camera not in self._maps:
                self._maps[camera] = camera.undistort_maps()
                if len(self._maps) > _MAP_CACHE:
                    self._maps.popitem(last=False)
            map_x, map_y = self._maps[camera]
            rgb = cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR)
            camera = PinholeCamera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
        self._last_usec = usec
        return Frame(rgb, camera, usec, seq, source)
