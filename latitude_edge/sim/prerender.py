"""A scripted flight's camera views, rendered before takeoff on worker processes.

A real camera costs the companion computer nothing. The simulated one ray-casts the city on
the same cores as the daemon: on the 2-core development machine, at 15 Hz, about 0.7 of a core
even at 0.35 of the camera's resolution, which both starves the daemon and blurs the frames
(upsampled from 168 x 84). The flight is scripted, so every tick's view can be rendered up
front, at a scale the live budget could never afford, and published at its exposure time like
a live render (:meth:`~.camera_publisher.CameraPublisher.use_views`).

Workers are *spawned* processes (the caller holds threads and a Zenoh session, which ``fork``
does not carry safely); each receives the city once. Views are kept at the render scale
(uint8, ``camera.scaled(render_scale)`` size) and resized to the camera at publish time, so a
3-minute flight at 15 Hz holds about 930 MB at full scale (230 MB at 0.5).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..camera import PinholeCamera
from .camera_view import render_native
from .city import City
from .lighting import Lighting

#: Ticks handed to a worker at a time (amortises the inter-process transfer).
_CHUNK = 8


@dataclass(frozen=True)
class RenderedView:
    """One tick's view: ``image`` (h, w, 3) uint8 at the render scale, and how long it took (ms)."""

    image: np.ndarray
    render_ms: float


# Per-worker scene, set once by _init_worker (a spawned process starts empty).
_SCENE: tuple[City, PinholeCamera, Lighting, float] | None = None


def _init_worker(city: City, camera: PinholeCamera, lighting: Lighting, render_scale: float) -> None:
    global _SCENE
    _SCENE = (city, camera, lighting, render_scale)


def _render_one(c2w: np.ndarray) -> RenderedView:
    assert _SCENE is not None, "prerender worker used before its initialiser ran"
    city, camera, lighting, scale = _SCENE
    t0 = time.perf_counter()
    image = render_native(city, camera, c2w, lighting, scale)
    return RenderedView(image, (time.perf_counter() - t0) * 1e3)


def prerender_views(city: City, camera: PinholeCamera, poses: Sequence[tuple[int, np.ndarray]], lighting: Lighting,
                    render_scale: float, workers: int = 2,
                    progress: Callable[[int, int], None] | None = None) -> dict[int, RenderedView]:
    """Render ``poses`` (tick, camera c2w (3, 4) metric DRB) of ``camera`` at ``render_scale``
    under ``lighting`` on ``workers`` processes; returns the views by tick.
    ``progress(done, total)`` is called as results arrive (in tick order)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"prerender workers: expected a positive integer, got {workers!r}")
    if not 0 < render_scale <= 1:
        raise ValueError(f"prerender render_scale: expected 0 < scale <= 1, got {render_scale!r}")
    ticks = [int(k) for k, _ in poses]
    if len(set(ticks)) != len(ticks):
        raise ValueError("prerender poses: ticks must be unique")
    views: dict[int, RenderedView] = {}
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                             initargs=(city, camera, lighting, float(render_scale))) as pool:
        for i, view in enumerate(pool.map(_render_one, [np.asarray(c2w, dtype=np.float64) for _, c2w in poses],
                                          chunksize=_CHUNK)):
            views[ticks[i]] = view
            if progress is not None:
                progress(i + 1, len(ticks))
    return views
