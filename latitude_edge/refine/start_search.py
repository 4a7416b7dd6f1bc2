"""A search over where the start looks, before the refinement (an addition to the paper).

From 8 m + 8 deg a start can be shifted and turned so that both move the image the same way
(on the demo map: 7 m to the right and turned 7 deg to the right, at 55 m above the ground):
its view is then misplaced by the equivalent of ~14 m, outside the basin of TDLF's first mask,
and the refinement walks away (2 of 12 starts, 4 and 11 m). Turning the start about its own
x (pitch) and y (yaw) axes moves its view up / down and left / right, so a grid of such turns
scored at the first mask finds one that puts the view back over the scene; the refinement
starts from it, with the camera centre unchanged, and resolves the shift-and-turn ambiguity
that remains.

Score: mean squared difference of the rendered and the observed colours with each channel
standardised (zero mean, unit variance over the pixels) in both: ``2 (1 - NCC)`` averaged over
the channels. It ignores any affine change of each channel, because the query's lighting has
not been fitted yet when the search runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import PinholeCamera
from ..geometry import so3_exp
from ..nerf.renderer import MapRenderer


@dataclass(frozen=True)
class StartSearch:
    """The search's outcome: ``c2w`` metric DRB (3, 4), the start turned by ``pitch_deg`` about
    its camera x axis then ``yaw_deg`` about its y axis (camera x right, y up); ``score`` and
    ``start_score`` the standardised error there and at the unturned start; ``candidates``
    scored, in ``seconds``."""

    c2w: np.ndarray
    pitch_deg: float
    yaw_deg: float
    score: float
    start_score: float
    candidates: int
    seconds: float

    def note(self) -> str:
        """One line for :attr:`RefineResult.notes`."""
        return (f"start search: turned the start by {self.pitch_deg:+g} deg pitch, {self.yaw_deg:+g} deg yaw "
                f"(standardised error {self.start_score:.4f} -> {self.score:.4f}, {self.candidates} candidates "
                f"in {self.seconds:.1f} s)")


def turned(c2w: np.ndarray, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Metric c2w (3, 4) with its rotation turned about its own camera x axis by ``pitch_deg``
    (positive: the view moves up) then its y axis by ``yaw_deg`` (positive: to the left);
    the centre is kept."""
    turn = so3_exp(torch.tensor([[math.radians(pitch_deg), 0.0, 0.0], [0.0, math.radians(yaw_deg), 0.0]],
                                dtype=torch.float64)).numpy()
    out = np.array(c2w, dtype=np.float64)
    out[:, :3] = out[:, :3] @ turn[0] @ turn[1]
    return out


def standardised_error(rendered: torch.Tensor, observed: torch.Tensor) -> float:
    """Mean squared difference of ``rendered`` and ``observed`` (N, 3) after standardising each
    channel of each over its N pixels (a flat channel is only centred)."""
    def standardise(x: torch.Tensor) -> torch.Tensor:
        centred = x - x.mean(0)
        return centred / centred.std(0).clamp_min(1e-6)
    return float(torch.mean((standardise(rendered) - standardise(observed)) ** 2))


def search_start(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                 observed: torch.Tensor, appearance: torch.Tensor, cells: list[int], xyz_band_weights: torch.Tensor,
                 dir_band_weights: torch.Tensor, half_width_deg: float, step_deg: float,
                 poll: Callable[[], None] | None = None) -> StartSearch:
    """Score turns of the metric c2w (3, 4) ``c2w`` by pitch and yaw on the grid
    ``-half_width_deg .. +half_width_deg`` in ``step_deg`` steps (each axis), rendering pixels
    ``uv`` (N, 2) through ``cells`` with ``appearance`` and the band weights given (the
    refinement's first mask), against ``observed`` (N, 3) colours in [0, 1]; returns the best
    (the unturned start on a tie). ``poll()``, when given, runs before each candidate (it may
    raise to abort)."""
    if not half_width_deg > 0 or not step_deg > 0:
        raise ValueError(f"start search: expected a positive half-width and step, got {half_width_deg!r}, {step_deg!r}")
    poll = poll if poll is not None else (lambda: None)
    t0 = time.perf_counter()
    n = int(math.floor(half_width_deg / step_deg + 1e-9))
    offsets = [k * step_deg for k in range(-n, n + 1)]

    def score(pitch: float, yaw: float) -> float:
        poll()
        with torch.no_grad():
            rgb, _ = renderer.render_pixels(camera, torch.as_tensor(turned(c2w, pitch, yaw)), uv, appearance,
                                            xyz_band_weights=xyz_band_weights, dir_band_weights=dir_band_weights,
                                            cells=cells)
        return standardised_error(rgb, observed)

    scores = {(p, y): score(p, y) for p in offsets for y in offsets}
    start_score = scores[(0.0, 0.0)]
    (pitch, yaw), best = min(scores.items(), key=lambda kv: (kv[1], abs(kv[0][0]) + abs(kv[0][1])))
    return StartSearch(turned(c2w, pitch, yaw), pitch, yaw, best, start_score, len(scores), time.perf_counter() - t0)
