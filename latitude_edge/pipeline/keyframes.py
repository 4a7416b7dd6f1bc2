"""Keyframe rendering that can be interrupted, and the worker thread that renews keyframes.

A keyframe (:mod:`latitude_edge.tracking.keyframe`) is rendered in chunks of rays; ``poll()``
runs before each chunk (it may raise to abort, e.g. on shutdown, or report progress to the
daemon's watchdog). :class:`KeyframeWorker` renders the tracker's keyframe requests
on its own thread while the daemon thread keeps tracking against the old keyframe; a job
belongs to a *generation* (one track), and a job of a dropped track aborts at its next chunk
and its result is discarded (the tracker's :class:`~latitude_edge.tracking.KeyframeRequest`
becomes such a job). Poses are metric DRB c2w (3, 4).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

import numpy as np
import torch

from ..camera import PinholeCamera
from ..nerf.precision import field_precision
from ..nerf.renderer import MapRenderer
from ..tracking import Keyframe, KeyframeConfig, Pyramid, keyframe_from_samples, keyframe_pixels


class Cancelled(Exception):
    """Raised by a ``poll`` callback to abort a render or a refinement."""


#: ``pixels(uv) -> (rgb, depth_m)``: colours (N, 3) and depths (N,) float64 at level-0 pixels ``uv``
#: (N, 2) of one camera at one pose: :func:`field_pixels` here, or a render process
#: (:class:`~latitude_edge.pipeline.render_process.RenderProcess`).
PixelRenderer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def field_pixels(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, appearance: int | torch.Tensor,
                 precision: str) -> PixelRenderer:
    """Pixels of ``camera`` at metric DRB ``c2w`` (3, 4) rendered in this process through
    ``renderer`` with ``appearance``, the field's matrix products at ``precision``."""
    pose = torch.as_tensor(np.asarray(c2w, dtype=np.float64))

    @torch.no_grad()
    def render(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with field_precision(precision):
            rgb, depth = renderer.render_pixels(camera, pose, torch.as_tensor(np.asarray(uv, dtype=np.float64)), appearance)
        return rgb.double().numpy(), depth.double().numpy()

    return render


def render_keyframe_polled(pixels: PixelRenderer, camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid,
                           config: KeyframeConfig, chunk_rays: int, poll: Callable[[], None]) -> Keyframe:
    """The keyframe of :func:`latitude_edge.tracking.render_keyframe` at metric DRB ``c2w``
    (pixels chosen on ``guide``, the pyramid of the frame there), rendered by ``pixels`` (of
    ``camera`` at ``c2w``, at ``config.precision``) ``chunk_rays`` rays per call with ``poll()``
    before each call."""
    uv = keyframe_pixels(guide, config)
    rgb, depth = [], []
    for start in range(0, uv.shape[0], chunk_rays):
        poll()
        c, d = pixels(uv[start:start + chunk_rays])
        rgb.append(c)
        depth.append(d)
    if not rgb:
        raise ValueError("keyframe: the guide image has no textured patch to render")
    return keyframe_from_samples(camera, c2w, uv, np.concatenate(rgb), np.concatenate(depth), config)


#: ``job(poll) -> Keyframe``: a render the worker runs, calling ``poll()`` between chunks.
RenderJob = Callable[[Callable[[], None]], Keyframe]

#: Finished renders whose timings :class:`KeyframeWorker` keeps.
TIMING_WINDOW = 512


class KeyframeWorker:
    """One background thread rendering one keyframe at a time (see the module docstring).

    ``torch_threads``: torch intra-op threads set on the worker thread. The wall-clock and
    CPU seconds of the last :data:`TIMING_WINDOW` finished renders are kept (:meth:`timings`):
    their ratio shows how much the other threads and processes delayed them. ``cpu_clock`` is
    read on the worker thread around each job (default: the thread's CPU time; a job that
    renders in another process adds that process's).
    """

    def __init__(self, torch_threads: int = 1, cpu_clock: Callable[[], float] = time.thread_time) -> None:
        self._torch_threads = torch_threads
        self._cpu_clock = cpu_clock
        self._timings: collections.deque[tuple[float, float]] = collections.deque(maxlen=TIMING_WINDOW)
        self._cv = threading.Condition()
        self._job: tuple[int, RenderJob] | None = None
        self._busy = False
        self._done: tuple[int, Keyframe | None, BaseException | None] | None = None
        self._generation = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="latitude-keyframes", daemon=True)
        self._thread.start()

    def cancel(self) -> int:
        """Start a new generation: a running job aborts at its next chunk, pending and finished
        results are dropped. Returns the new generation."""
        with self._cv:
            self._generation += 1
            self._job = None
            self._done = None
            return self._generation

    def submit(self, generation: int, job: RenderJob) -> None:
        """Queue ``job`` for ``generation`` (replacing a queued one); ignored for an old generation."""
        with self._cv:
            if generation == self._generation and not self._closed:
                self._job = (generation, job)
                self._cv.notify_all()

    def take(self, generation: int) -> Keyframe | None:
        """The keyframe finished for ``generation`` since the last call, or ``None``; re-raises
        the error of a failed render (e.g. ``TilePackError``) once."""
        with self._cv:
            done, self._done = self._done, None
        if done is None or done[0] != generation:
            return None
        if done[2] is not None:
            raise done[2]
        return done[1]

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no job is queued or running; False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: self._job is None and not self._busy, timeout_s)

    def close(self) -> None:
        """Stop the thread (a running job aborts at its next chunk)."""
        with self._cv:
            self._closed = True
            self._generation += 1
            self._job = None
            self._cv.notify_all()
        self._thread.join(timeout=5.0)

    def timings(self) -> list[tuple[float, float]]:
        """``(wall_s, cpu_s)`` of the last finished renders (cancelled and failed ones excluded), oldest first."""
        with self._cv:
            return list(self._timings)

    def _poll(self, generation: int) -> None:
        if generation != self._generation:
            raise Cancelled

    def _run(self) -> None:
        torch.set_num_threads(self._torch_threads)
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._job is not None or self._closed)
                if self._closed:
                    return
                generation, job = self._job
                self._job = None
                self._busy = True
            keyframe, error = None, None
            wall, cpu = time.perf_counter(), self._cpu_clock()
            try:
                keyframe = job(lambda: self._poll(generation))
            except Cancelled:
                pass
            except Exception as e:  # handed to the daemon thread by take()
                error = e
            with self._cv:
                if keyframe is not None:
                    self._timings.append((time.perf_counter() - wall, self._cpu_clock() - cpu))
                self._busy = False
                if generation == self._generation and (keyframe is not None or error is not None):
                    self._done = (generation, keyframe, error)
                self._cv.notify_all()
