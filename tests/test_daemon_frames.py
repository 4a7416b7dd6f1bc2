"""Frame intake: every rejection reason, decoding of each format, undistortion, drop counting."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import zenoh

from daemon_fixtures import CAMERA, now_us
from latitude_edge.camera import PinholeCamera
from latitude_edge.config import CameraSection, FramesSection
from latitude_edge.daemon.frame_intake import FrameIntake, FrameRejected
from latitude_edge.daemon.image_decode import ImageError, compressed_size
from latitude_edge.links.clock import Clock
from latitude_edge.links.frame_codec import FrameEncoding, encode_frame, encode_image_frame
from latitude_edge.links.ros_cdr import encode_compressed_image, encode_image, encode_rmw_attachment

RNG = np.random.default_rng(3)
IMAGE = RNG.integers(0, 255, (CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
ROS_CAMERA = CameraSection(64, 48, 60.0, 60.0, 32.0, 24.0)


def _intake(**frames) -> FrameIntake:
    return FrameIntake(FramesSection(**frames), ROS_CAMERA, Clock("unix"))


def _z(b: bytes) -> zenoh.ZBytes:
    return zenoh.ZBytes(b)


def _frame(seq: int = 1, usec: int | None = None, camera: PinholeCamera = CAMERA, encoding=FrameEncoding.PNG, image=IMAGE) -> bytes:
    return encode_image_frame(seq, now_us() if usec is None else usec, camera, image, encoding)


def _reason(intake: FrameIntake, payload: bytes, attachment: bytes | None = None) -> str:
    with pytest.raises(FrameRejected) as info:
        intake.accept(_z(payload), None if attachment is None else _z(attachment), "k")
    return info.value.reason


@pytest.mark.parametrize("encoding", [FrameEncoding.PNG, FrameEncoding.RGB8, FrameEncoding.BGR8])
def test_lossless_frames_decode_exactly(encoding: FrameEncoding) -> None:
    frame = _intake().accept(_z(_frame(encoding=encoding)), None, "cam/frame")
    assert frame.image.dtype == np.uint8 and np.array_equal(frame.image, IMAGE)
    assert frame.camera == CAMERA and frame.seq == 1 and frame.source == "cam/frame"


def test_mono_and_jpeg_frames() -> None:
    gray = IMAGE[..., 0].copy()
    payload = encode_frame(1, now_us(), CAMERA, FrameEncoding.MONO8, gray.tobytes())
    frame = _intake().accept(_z(payload), None, "k")
    assert np.array_equal(frame.image, np.repeat(gray[..., None], 3, 2))
    smooth = np.tile(np.linspace(0, 255, 64, dtype=np.uint8)[None, :, None], (48, 1, 3))
    frame = _intake().accept(_z(_frame(2, encoding=FrameEncoding.JPEG, image=smooth)), None, "k")
    assert np.abs(frame.image.astype(int) - smooth).mean() < 3


def test_distorted_frames_are_undistorted_with_cached_maps() -> None:
    cam = PinholeCamera(64, 48, 60.0, 60.0, 32.0, 24.0, (-0.2, 0.05, 0.001, -0.001))
    intake = _intake()
    frame = intake.accept(_z(_frame(camera=cam)), None, "k")
    map_x, map_y = cam.undistort_maps()
    assert np.array_equal(frame.image, cv2.remap(IMAGE, map_x, map_y, cv2.INTER_LINEAR))
    assert not frame.camera.has_distortion and frame.camera.intrinsics.tolist() == cam.intrinsics.tolist()
    intake.accept(_z(_frame(2, camera=cam)), None, "k")
    assert len(intake._maps) == 1


class _Huge:
    """A payload that is large and must never be copied."""

    def __len__(self) -> int:
        return 100 * 1024 * 1024

    def to_bytes(self) -> bytes:
        raise AssertionError("an oversize payload was copied")


def test_oversize_is_rejected_on_its_length_alone() -> None:
    with pytest.raises(FrameRejected) as info:
        _intake().accept(_Huge(), None, "k")
    assert info.value.reason == "oversize" and "104857600 bytes" in info.value.detail


def test_rejection_reasons() -> None:
    intake = _intake(width=64, height=48)
    png = _frame()
    assert _reason(intake, b"garbage") == "malformed"
    assert _reason(intake, png[:-10]) == "malformed"  # shorter than its header says
    header_only = encode_frame(1, now_us(), CAMERA, FrameEncoding.JPEG, b"\x00" * 100)
    assert _reason(intake, header_only) == "decode_error"  # garbage where the JPEG should be
    jpeg = _frame(encoding=FrameEncoding.JPEG)
    data = jpeg[96:]
    truncated = encode_frame(1, now_us(), CAMERA, FrameEncoding.JPEG, data[: len(data) // 2])
    assert _reason(intake, truncated) == "decode_error"
    small = PinholeCamera(32, 24, 30.0, 30.0, 16.0, 12.0)
    small_image = IMAGE[:24, :32]
    assert _reason(intake, _frame(camera=small, image=small_image)) == "wrong_size"  # the map expects 64x48
    liar = encode_frame(1, now_us(), CAMERA, FrameEncoding.PNG, _frame(camera=small, image=small_image)[96:])
    assert _reason(_intake(), liar) == "wrong_size"  # header says 64x48, the PNG is 32x24
    nan = bytearray(png)
    nan[32:40] = np.float64(np.nan).tobytes()  # fx = NaN
    assert _reason(intake, bytes(nan)) == "bad_intrinsics"
    assert _reason(intake, _frame(usec=now_us() - 2_000_000)) == "stale"
    assert _reason(intake, _frame(usec=now_us() + 2_000_000)) == "future"


def test_capture_times_must_increase() -> None:
    intake, t = _intake(), now_us()
    intake.accept(_z(_frame(1, t)), None, "k")
    assert _reason(intake, _frame(2, t)) == "out_of_order"
    assert _reason(intake, _frame(3, t - 1000)) == "out_of_order"
    assert intake.accept(_z(_frame(4, t + 1000)), None, "k").capture_usec == t + 1000


def test_sequence_gaps_count_as_dropped() -> None:
    intake, t = _intake(), now_us()
    for k, seq in enumerate([10, 11, 15, 16]):
        intake.accept(_z(_frame(seq, t + k * 1000)), None, "k")
    assert intake.dropped == 3
    intake.accept(_z(_frame(0, t + 5000)), None, "k")  # a restarted publisher: backwards, no gap
    assert intake.dropped == 3
    intake.accept(_z(_frame(2**32 - 2, t + 6000)), None, "k")  # far "ahead" = backwards mod 2^32: no gap
    intake.accept(_z(_frame(1, t + 7000)), None, "k")  # across the wrap: 2^32 - 1 and 0 were dropped
    assert intake.dropped == 5


def test_ros_image_with_padded_rows_and_bgr() -> None:
    step = 64 * 3 + 8
    rows = np.zeros((48, step), np.uint8)
    rows[:, : 64 * 3] = IMAGE[..., ::-1].reshape(48, -1)
    raw = encode_image(now_us() * 1000, "cam", 48, 64, "bgr8", step, rows.tobytes())
    frame = _intake(format="ros_image").accept(_z(raw), None, "camera/image_raw")
    assert np.array_equal(frame.image, IMAGE) and frame.seq == -1
    assert frame.camera == ROS_CAMERA.to_camera()


def test_ros_rejections() -> None:
    intake = _intake(format="ros_image")
    assert _reason(intake, b"\x00\x01\x00\x00junk") == "malformed"
    wrong = encode_image(now_us() * 1000, "", 24, 32, "rgb8", 96, bytes(96 * 24))
    assert _reason(intake, wrong) == "wrong_size"
    depth = encode_image(now_us() * 1000, "", 48, 64, "16UC1", 128, bytes(128 * 48))
    assert _reason(intake, depth) == "decode_error"
    old = encode_image((now_us() - 3_000_000) * 1000, "", 48, 64, "rgb8", 192, bytes(192 * 48))
    assert _reason(intake, old) == "stale"


def test_ros_compressed_and_rmw_attachment() -> None:
    ok, jpeg = cv2.imencode(".jpg", IMAGE[..., ::-1])
    intake = _intake(format="ros_compressed_image", require_rmw_attachment=True)
    gid = bytes(16)
    t = now_us()
    msg = encode_compressed_image(t * 1000, "cam", "jpeg", jpeg.tobytes())
    assert _reason(intake, msg) == "no_attachment"
    frame = intake.accept(_z(msg), _z(encode_rmw_attachment(7, t * 1000, gid)), "k")
    assert frame.seq == 7 and frame.image.shape == (48, 64, 3)
    msg2 = encode_compressed_image((t + 1000) * 1000, "cam", "jpeg", jpeg.tobytes())
    intake.accept(_z(msg2), _z(encode_rmw_attachment(10, (t + 1000) * 1000, gid)), "k")
    assert intake.dropped == 2


def test_compressed_size_reads_headers_only() -> None:
    ok, png = cv2.imencode(".png", IMAGE)
    ok, jpeg = cv2.imencode(".jpg", IMAGE)
    assert compressed_size(png.tobytes()) == (64, 48) == compressed_size(jpeg.tobytes())
    assert compressed_size(jpeg.tobytes()[:700]) == (64, 48)  # the SOF segment comes early
    for bad in (b"", b"\xff\xd8", b"\xff\xd8\xff\xda\x00\x02", b"\x89PNG\r\n\x1a\n" + bytes(8), b"GIF89a"):
        with pytest.raises(ImageError):
            compressed_size(bad)
