"""The simulated camera: renders the true view of the vehicle's camera and publishes it on Zenoh.

It behaves like a camera driver at ``rate_hz``: frame ``k`` is exposed at flight time
``k / rate_hz`` (the capture stamp, on the daemon clock) and published ``readout_ms`` later,
once its image exists; ``seq`` is the tick number ``k``, so ticks the renderer could not make
show up as sequence gaps (dropped frames), as with a real driver. The flight is scripted, so
one thread renders frames *ahead* of their exposure instants (up to ``LOOKAHEAD_FRAMES``
waiting, which absorbs render-time spikes) and another releases each at its publish time;
when rendering cannot keep up, ticks are skipped (and counted), never published late with a
shifted stamp.

Pose of the camera (metric DRB map frame, c2w with axes x right, y up, z back)::

    R_drb_cam = R_ned_drb^T @ R_ned_body @ R_body_camera
    t_drb     = R_ned_drb^T @ (p_ned + R_ned_body @ t_body_camera)

from the vehicle state (local NED, body FRD), the config's ``[mount]`` and ``[geo_reference]``.
Images come from the city renderer (ideal pinhole, no distortion) under the given lighting,
optionally rendered at ``render_scale`` times the resolution and resized (bilinear) to the
camera's size, to trade sharpness for rate on small machines.

Payloads: our frame format (:mod:`latitude_edge.links.frame_codec`, JPEG by default) or
sensor_msgs/Image CDR (``ros_image``, rgb8, ``header.stamp`` = capture time), as
zenoh-bridge-ros2dds would deliver it. :func:`garbage_frames` makes a burst of malformed
payloads for fault tests.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zenoh

from ..camera import PinholeCamera
from ..config import MountSection
from ..frames import GeoReference
from ..links import frame_codec, ros_cdr
from .city import City
from .camera_view import fit_to_camera, render_view
from .lighting import Lighting
from .prerender import RenderedView
from .sim_clock import SimClock
from .vehicle import Trajectory

FRAME_FORMATS = ("latitude", "ros_image")
#: How many rendered frames may wait for their publish time (absorbs render-time spikes).
LOOKAHEAD_FRAMES = 3
#: Render scales :meth:`CameraPublisher.choose_render_scale` tries, best first.
RENDER_SCALES = (1.0, 0.75, 0.5, 0.35, 0.25)
_EMA = 0.3


def camera_c2w(position_ned_m: np.ndarray, r_ned_body: np.ndarray, mount: MountSection, geo: GeoReference) -> np.ndarray:
    """The camera's c2w (3, 4) in metric DRB for a vehicle at ``position_ned_m`` with ``r_ned_body``."""
    r_ned_body = np.asarray(r_ned_body, dtype=np.float64)
    r_drb_ned = geo.r_ned_drb.T
    r = r_drb_ned @ r_ned_body @ np.asarray(mount.r_body_camera, dtype=np.float64)
    t = r_drb_ned @ (np.asarray(position_ned_m, dtype=np.float64) + r_ned_body @ np.asarray(mount.t_body_camera_m, dtype=np.float64))
    return np.concatenate([r, t[:, None]], 1)


def encode_payload(fmt: str, seq: int, capture_usec: int, camera: PinholeCamera, image: np.ndarray, frame_id: str = "camera") -> bytes:
    """One frame as ``latitude`` (JPEG) or ``ros_image`` (sensor_msgs/Image rgb8 CDR) bytes."""
    if fmt == "latitude":
        return frame_codec.encode_image_frame(seq, capture_usec, camera, image, frame_codec.FrameEncoding.JPEG)
    if fmt == "ros_image":
        return ros_cdr.encode_image(capture_usec * 1000, frame_id, camera.height, camera.width, "rgb8", 3 * camera.width,
                                    np.ascontiguousarray(image).tobytes())
    raise ValueError(f"frame format: expected one of {list(FRAME_FORMATS)}, got {fmt!r}")


def garbage_frames(rng: np.random.Generator, good: bytes, now_usec: int, last_capture_usec: int) -> list[tuple[str, bytes]]:
    """Malformed or unacceptable variants of the latitude payload ``good``, each with the daemon's
    expected rejection reason: ``malformed`` (truncated, bad magic, random bytes, bad version,
    wrong length, empty), ``decode_error`` (corrupt JPEG), ``stale``/``future`` (capture 2 s
    off ``now_usec``) and ``out_of_order`` (the stamp of the last frame again)."""
    header, data = frame_codec.decode_frame(good)
    camera = PinholeCamera.from_intrinsics(header.width, header.height, header.intrinsics, header.distortion)
    data = bytes(data)
    restamped = lambda usec: frame_codec.encode_frame(header.seq, usec, camera, header.encoding, data)  # noqa: E731
    corrupt = bytearray(data)
    corrupt[2:] = rng.integers(0, 256, len(corrupt) - 2, dtype=np.uint8).tobytes()  # keep the JPEG SOI marker
    bad_version = bytearray(good)
    bad_version[4:6] = (99).to_bytes(2, "little")
    return [
        ("malformed", good[: len(good) // 2]),
        ("malformed", b"XXXX" + good[4:]),
        ("malformed", rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()),
        ("malformed", bytes(bad_version)),
        ("malformed", good + b"\x00" * 10),
        ("malformed", b""),
        ("decode_error", frame_codec.encode_frame(header.seq, now_usec, camera, header.encoding, bytes(corrupt))),
        ("stale", restamped(now_usec - 2_000_000)),
        ("future", restamped(now_usec + 2_000_000)),
        ("out_of_order", restamped(last_capture_usec)),
    ]


@dataclass(frozen=True)
class FrameRecord:
    """A published frame: tick ``seq``, capture and publish times (daemon clock, us), render ms."""

    seq: int
    capture_usec: int
    publish_usec: int
    render_ms: float


class CameraPublisher:
    """Two threads rendering and publishing frames on ``key`` until :meth:`stop`.

    ``off``: flight-time intervals ``[start, end)`` (us) in which the camera delivers nothing;
    ``bursts``: flight times (us) after which a burst of :func:`garbage_frames` is published.
    """

    def __init__(self, session: zenoh.Session, key: str, city: City, camera: PinholeCamera, trajectory: Trajectory,
                 clock: SimClock, geo: GeoReference, mount: MountSection, lighting: Lighting, rate_hz: float = 10.0,
                 render_scale: float = 1.0, frame_format: str = "latitude", readout_ms: float = 20.0,
                 off: Sequence[tuple[int, int]] = (), bursts: Sequence[int] = (), seed: int = 0) -> None:
        if frame_format not in FRAME_FORMATS:
            raise ValueError(f"frame format: expected one of {list(FRAME_FORMATS)}, got {frame_format!r}")
        if camera.has_distortion:
            raise ValueError("camera: the simulated camera renders ideal pinhole images; its distortion must be zero")
        if not (0 < rate_hz <= 60 and 0 < render_scale <= 1 and readout_ms >= 0):
            raise ValueError(f"camera: expected 0 < rate_hz <= 60, 0 < render_scale <= 1, readout_ms >= 0; got "
                             f"{rate_hz}, {render_scale}, {readout_ms}")
        if bursts and frame_format != "latitude":
            raise ValueError("camera: garbage bursts are made from latitude-format frames")
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._city, self.camera, self._trajectory, self._clock = city, camera, trajectory, clock
        self._geo, self._mount, self._lighting = geo, mount, lighting
        self.rate_hz, self.render_scale, self.frame_format = float(rate_hz), float(render_scale), frame_format
        self._readout_us = round(readout_ms * 1000)
        self._period_us = round(1e6 / rate_hz)
        self._off = [(int(a), int(b)) for a, b in off]
        self._bursts = sorted(int(t) for t in bursts)
        self._rng = np.random.default_rng([seed, 23])
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.frames: list[FrameRecord] = []
        self.skipped_ticks = 0
        self.garbage_sent: list[str] = []
        self._render_ema_us: float | None = None
        self._views: dict[int, RenderedView] | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=LOOKAHEAD_FRAMES)
        self._threads = [threading.Thread(target=self._render_loop, name="camera-render", daemon=True),
                         threading.Thread(target=self._publish_loop, name="camera-publish", daemon=True)]

    def warm_up(self, frames: int = 2) -> float:
        """Render the first tick's view ``frames`` times (the renderer builds its caches on the
        first call); returns the last render time in ms, which seeds the scheduler's estimate."""
        c2w = self._tick_c2w(0)
        for _ in range(frames):
            t0 = time.perf_counter()
            render_view(self._city, self.camera, c2w, self._lighting, self.render_scale)
            self._render_ema_us = (time.perf_counter() - t0) * 1e6
        return self._render_ema_us / 1000.0

    def view_poses(self, duration_s: float) -> list[tuple[int, np.ndarray]]:
        """``(tick, camera c2w)`` of every tick the camera exposes in the first ``duration_s``
        seconds of flight, plus the render-ahead margin (ticks in ``off`` intervals excluded)."""
        last = int(np.ceil(duration_s * 1e6 / self._period_us)) + LOOKAHEAD_FRAMES
        return [(k, self._tick_c2w(k)) for k in range(last + 1) if not self._is_off(k * self._period_us)]

    def use_views(self, views: dict[int, RenderedView]) -> None:
        """Publish these pre-rendered views (by tick, at :attr:`render_scale`; see
        :mod:`.prerender`) instead of rendering live; the camera stops after the last one."""
        if self._threads[0].is_alive():
            raise RuntimeError("CameraPublisher.use_views: call it before start()")
        expected = self.camera.scaled(self.render_scale)
        for k, view in views.items():
            if view.image.shape != (expected.height, expected.width, 3) or view.image.dtype != np.uint8:
                raise ValueError(f"pre-rendered view {k}: expected ({expected.height}, {expected.width}, 3) uint8 at render "
                                 f"scale {self.render_scale:g}, got {view.image.shape} {view.image.dtype}")
        self._views = dict(views)

    def choose_render_scale(self, budget_ms: float, scales: Sequence[float] = RENDER_SCALES) -> float:
        """Use the largest of ``scales`` whose warm-up render takes at most ``budget_ms`` (else
        the last one); returns it. Timings on a shared machine are noisy: this is a heuristic."""
        for scale in scales:
            self.render_scale = float(scale)
            if self.warm_up() <= budget_ms:
                break
        return self.render_scale

    def start(self) -> None:
        """Start publishing (the flight clock must have started)."""
        if self._clock.start_us is None:
            raise RuntimeError("CameraPublisher.start: start the SimClock first")
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        """Stop after the current frame and undeclare the publisher (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=30.0)
        if self._pub is not None:
            self._pub.undeclare()
            self._pub = None

    def stats(self) -> dict:
        """Frames published, ticks skipped, render time p50/p95 (ms), garbage payloads sent."""
        with self._lock:
            render = np.array([f.render_ms for f in self.frames])
            return {"frames": len(self.frames), "skipped_ticks": self.skipped_ticks, "garbage": len(self.garbage_sent),
                    "render_ms_p50": float(np.percentile(render, 50)) if render.size else None,
                    "render_ms_p95": float(np.percentile(render, 95)) if render.size else None,
                    "rate_hz": self.rate_hz, "render_scale": self.render_scale, "prerendered": self._views is not None}

    def _is_off(self, sim_us: int) -> bool:
        return any(a <= sim_us < b for a, b in self._off)

    def _next_tick(self, after: int) -> int:
        """The first tick after ``after`` whose frame can still be ready by its publish time."""
        ready = self._clock.sim_us() + (self._render_ema_us or 0.0) - self._readout_us
        k = max(after + 1, int(np.ceil(ready / self._period_us)))
        if after >= 0:
            with self._lock:
                self.skipped_ticks += sum(not self._is_off(j * self._period_us) for j in range(after + 1, k))
        return k

    def _render_loop(self) -> None:
        """Render ticks ahead of time into the queue (at most ``LOOKAHEAD_FRAMES`` waiting)."""
        k = self._next_tick(-1)
        while not self._stop.is_set():
            sim_us = k * self._period_us
            if self._is_off(sim_us):
                k += 1
                continue
            t0 = time.perf_counter()
            view = self._view(k)
            if view is None:
                return  # the pre-rendered footage ends here
            image, render_ms = view
            capture = self._clock.daemon_us(sim_us)
            payload = encode_payload(self.frame_format, k, capture, self.camera, image)
            cost_us = (time.perf_counter() - t0) * 1e6  # what delays this tick's frame, for the scheduler
            self._render_ema_us = cost_us if self._render_ema_us is None else (1 - _EMA) * self._render_ema_us + _EMA * cost_us
            while not self._stop.is_set():
                try:
                    self._queue.put((k, capture, payload, render_ms), timeout=0.05)
                    break
                except queue.Full:
                    continue
            k = self._next_tick(k)

    def _view(self, k: int) -> tuple[np.ndarray, float] | None:
        """Tick ``k``'s image (camera size) and its render time (ms): pre-rendered if views were
        given (``None`` past their end), else rendered now."""
        if self._views is not None:
            view = self._views.get(k)
            return None if view is None else (fit_to_camera(view.image, self.camera), view.render_ms)
        c2w = self._tick_c2w(k)
        t0 = time.perf_counter()
        image = render_view(self._city, self.camera, c2w, self._lighting, self.render_scale)
        return image, (time.perf_counter() - t0) * 1e3

    def _tick_c2w(self, k: int) -> np.ndarray:
        """The camera's c2w (3, 4, metric DRB) at tick ``k``'s exposure."""
        state = self._trajectory.state(k * self._period_us)
        return camera_c2w(state.position_ned_m, state.r_ned_body, self._mount, self._geo)

    def _publish_loop(self) -> None:
        """Release each rendered frame ``readout_ms`` after its exposure; drop it when too late."""
        while not self._stop.is_set():
            try:
                k, capture, payload, render_ms = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            publish_at = capture + self._readout_us
            if self._clock.now_us() > publish_at + self._period_us // 2:
                with self._lock:
                    self.skipped_ticks += 1  # too late for its tick: a real driver would have dropped it
                continue
            if self._stop.wait(max(0.0, (publish_at - self._clock.now_us()) * 1e-6)):
                return
            self._pub.put(payload)
            with self._lock:
                self.frames.append(FrameRecord(k, capture, self._clock.now_us(), render_ms))
            while self._bursts and self._bursts[0] <= k * self._period_us:
                self._bursts.pop(0)
                self._burst(payload, capture)

    def _burst(self, good: bytes, capture_usec: int) -> None:
        for reason, payload in garbage_frames(self._rng, good, self._clock.now_us(), capture_usec):
            if self._stop.wait(0.005):
                return
            self._pub.put(payload)
            with self._lock:
                self.garbage_sent.append(reason)
