"""``latitude-export synth``: render a survey, a test flight or a video of the synthetic city into a dataset.

Output: the upstream Mega-NeRF layout (``latitude_edge.dataset``) with our side data (metric
depth, per-image lighting, geo-reference, city seed/preset, ``ray_altitude_range_m``) and a
``preview.png`` of a few frames. A test flight (split ``test``) reuses the ``coordinates.pt`` of
the survey given with ``--like`` so both share one normalisation. A video is a test flight
(same layout, side-file kind ``test-flight``) of consecutive frames: a stretch of a simulated
mission (:func:`latitude_export.survey.plan_video`) through the demo's camera mount
(``[mount]`` of the demo assets' ``latitude-edge.toml``) under the lighting ``latitude-edge demo``
flies in (:func:`latitude_edge.sim.world.flight_lighting`), the survey's camera.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
from matplotlib.figure import Figure

from latitude_edge.cli_common import UserError
from latitude_edge.commands.demo import ASSETS_DIR
from latitude_edge.config import ConfigError, load_config
from latitude_edge.dataset import Dataset, DatasetError, load_dataset
from latitude_edge.dataset.layout import COORDINATES_FILE, SIDE_FILE
from latitude_edge.dataset.metadata import parse_coordinates
from latitude_edge.dataset.side_file import SideInfo
from latitude_edge.dataset.torch_files import load_pt
from latitude_edge.frames import R_NED_DRB_SOUTH_BACK, GeoReference, Normalisation
from latitude_edge.sim.city import City
from latitude_edge.sim.city_renderer import render_rgbd
from latitude_edge.sim.demo_assets import CONFIG as ASSETS_CONFIG
from latitude_edge.sim.mission import PRESETS as MISSIONS
from latitude_edge.sim.world import CameraOptions, flight_lighting

from ..dataset_writer import DatasetWriter, normalisation_for_poses
from ..survey import (PRESETS, Shot, VideoSpec, altitude_range_m, ground_reach_m, plan_survey, plan_test_flight, plan_video,
                      tilt_deg)

HELP = "Render a survey (or a test flight) of the synthetic city into a Mega-NeRF dataset."

#: WGS84 origin of the synthetic city's metric map frame (Zurich), back = south, right = east.
SYNTH_GEO_REFERENCE = GeoReference(47.3769, 8.5417, 408.0, R_NED_DRB_SOUTH_BACK)
PREVIEW_FILE = "preview.png"
#: Kinds written as split ``test`` with the normalisation of the survey given with ``--like``.
TEST_KINDS = ("test-flight", "video")


@dataclass(frozen=True)
class SynthResult:
    """What :func:`synthesise` wrote: the dataset read back, the render time (seconds) and the
    largest finite depth of any pixel (metres; a NeRF's ``far`` must reach it)."""

    dataset: Dataset
    seconds: float
    max_depth_m: float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="city and flight seed (default 0)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default",
                        help="city and flight size: small (tests) or default (default)")
    parser.add_argument("--out", type=Path, required=True, help="new (or empty) output directory")
    parser.add_argument("--kind", choices=("survey", *TEST_KINDS), default="survey",
                        help="survey: train + val images; test-flight: a different flight, split test (needs --like); "
                             "video: consecutive frames of a simulated mission, split test (needs --like)")
    parser.add_argument("--like", type=Path, help="survey directory whose coordinates.pt the test flight or video reuses")
    parser.add_argument("--supersample", type=int, default=1,
                        help="renderer supersampling per axis (default 1: 2 costs about 4x the time)")
    parser.add_argument("--max-images", type=int, help="render only this many images, thinned evenly per split (smoke runs; "
                                                        "not for a video)")
    video = VideoSpec()
    parser.add_argument("--mission", choices=sorted(MISSIONS), default=video.mission,
                        help=f"video: the mission preset flown (default {video.mission})")
    parser.add_argument("--start-s", type=float, default=video.start_s, metavar="S",
                        help="video: first frame's flight time, seconds since the start hover began "
                             "(default: the hover's end + 8 s, at cruise speed)")
    parser.add_argument("--duration-s", type=float, default=video.duration_s, metavar="D",
                        help=f"video: seconds of flight filmed (default {video.duration_s:g})")
    parser.add_argument("--rate-hz", type=float, default=video.rate_hz, metavar="R",
                        help=f"video: frames per second (default {video.rate_hz:g})")


def run(args: argparse.Namespace) -> int:
    video = VideoSpec(args.mission, args.start_s, args.duration_s, args.rate_hz)
    result = synthesise(args.seed, args.preset, args.out, args.kind, args.like, args.supersample, args.max_images, video=video)
    ds = result.dataset
    counts = ", ".join(f"{len(ds.split(s))} {s}" for s in ("train", "val", "test") if ds.split(s))
    cam = ds.records[0].camera
    n = ds.normalisation
    print(f"wrote {ds.root}: {args.kind} of city seed {args.seed} ({args.preset}), {counts} images at {cam.width}x{cam.height}")
    print(f"  coordinates.pt: origin_drb {np.round(n.origin_drb, 2).tolist()} m, pose_scale_factor {n.pose_scale_factor:.2f} m")
    print(f"  ray_altitude_range_m {np.round(ds.ray_altitude_range_m, 2).tolist()}, longest ray {result.max_depth_m:.1f} m = "
          f"{result.max_depth_m / n.pose_scale_factor:.2f} normalised units (upstream far: 2)")
    print(f"  depth and lighting per image in {SIDE_FILE}; preview {ds.root / PREVIEW_FILE}")
    print(f"  rendered in {result.seconds:.1f} s ({len(ds) / max(result.seconds, 1e-9):.2f} images/s, supersample {args.supersample})")
    return 0


def synthesise(seed: int, preset: str, out: Path, kind: str = "survey", like: Path | None = None,
               supersample: int = 1, max_images: int | None = None, progress: TextIO = sys.stderr,
               video: VideoSpec = VideoSpec()) -> SynthResult:
    """Generate city ``seed``/``preset``, plan the flight, render and write it to ``out``.

    ``kind`` "survey" writes train + val with a fresh normalisation; "test-flight" and "video"
    (the stretch ``video`` of a mission, see :func:`_video_shots`) write split test with the
    normalisation of the survey at ``like`` (same city required). Returns the dataset read back
    with :func:`load_dataset` (so the output is checked) and the render time.
    """
    if preset not in PRESETS:
        raise UserError(f"--preset: expected one of {sorted(PRESETS)}, got {preset!r}")
    if supersample < 1 or (max_images is not None and max_images < 2):
        raise UserError("--supersample must be >= 1 and --max-images >= 2")
    if kind == "video" and max_images is not None:
        raise UserError("--max-images thins frames apart, a video needs them consecutive: use --duration-s / --rate-hz")
    flight = PRESETS[preset]
    city = City.generate(seed, preset)
    if kind == "survey":
        shots = plan_survey(city, flight, seed)
    elif kind == "test-flight":
        shots = plan_test_flight(city, flight, seed)
    elif kind == "video":
        shots = _video_shots(video)
    else:
        raise UserError(f"--kind: expected survey, test-flight or video, got {kind!r}")
    shots = _thinned(shots, max_images) if max_images else shots
    if kind in TEST_KINDS:
        if like is None:
            raise UserError(f"--kind {kind} needs --like SURVEY_DIR (the survey whose normalisation it shares)")
        normalisation = _survey_normalisation(Path(like), seed, preset)
    else:
        normalisation = normalisation_for_poses(np.stack([s.c2w for s in shots]), ground_reach_m(shots, flight.camera()))
    side = SideInfo(kind="survey" if kind == "survey" else "test-flight", geo_reference=SYNTH_GEO_REFERENCE, city_seed=seed, city_preset=preset,
                    ray_altitude_range_m=altitude_range_m(city.max_height_m), has_depth=True)
    try:
        writer = DatasetWriter(Path(out), normalisation, side)
    except FileExistsError as e:
        raise UserError(str(e)) from None
    camera = flight.camera()
    start, max_depth, bar = time.monotonic(), 0.0, _Progress(progress, len(shots))
    for i, shot in enumerate(shots):
        rgb, depth = render_rgbd(city, camera, shot.c2w, shot.lighting, supersample=supersample)
        max_depth = max(max_depth, float(depth[np.isfinite(depth)].max(initial=0.0)))
        try:
            writer.add(shot.name, shot.split, camera, shot.c2w, rgb, depth, shot.lighting.to_dict(), shot.original_name,
                       shot.capture_group)
        except ValueError as e:
            raise UserError(str(e)) from None
        bar.update(i + 1)
    seconds = time.monotonic() - start
    writer.close()
    dataset = load_dataset(Path(out), ("test",) if kind in TEST_KINDS else ("train", "val"))
    write_preview(dataset, Path(out) / PREVIEW_FILE)
    return SynthResult(dataset, seconds, max_depth)


def write_preview(dataset: Dataset, path: Path, count: int = 6) -> None:
    """PNG of up to ``count`` frames, half the most nadir and half the most oblique, evenly
    spread along the flight, titled with name, altitude (m) and tilt off nadir (deg)."""
    tilts = np.array([tilt_deg(r.c2w_metric) for r in dataset.records])
    order = np.argsort(tilts, kind="stable")
    pools = [order[: len(order) // 2], order[len(order) // 2:]]
    picks = []
    for pool, k in zip(pools, (count // 2, count - count // 2)):
        pool = np.sort(pool)
        picks += pool[np.round(np.linspace(0, len(pool) - 1, min(k, len(pool)))).astype(int)].tolist()
    cols = min(3, len(picks))
    rows = math.ceil(len(picks) / cols)
    cam = dataset.records[0].camera
    fig = Figure(figsize=(cols * 4.0, rows * (4.0 * cam.height / cam.width + 0.4)))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), picks):
        r = dataset.records[i]
        ax.imshow(dataset.load_rgb(r))
        ax.set_title(f"{r.split}/{r.name}  alt {-r.c2w_metric[0, 3]:.0f} m  tilt {tilts[i]:.0f}\N{DEGREE SIGN}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _video_shots(video: VideoSpec) -> list[Shot]:
    """The shots of ``video`` through the demo assets' camera mount, under the demo flight's lighting."""
    path = ASSETS_DIR / ASSETS_CONFIG
    try:
        mount = load_config(path).mount
        return plan_video(video, mount, SYNTH_GEO_REFERENCE, flight_lighting(CameraOptions().lighting_seed))
    except (ConfigError, ValueError) as e:
        raise UserError(f"--kind video: {e}") from None


def _thinned(shots: list[Shot], limit: int) -> list[Shot]:
    """About ``limit`` shots, evenly spread within each split, at least one per split."""
    out = []
    for split in dict.fromkeys(s.split for s in shots):
        group = [s for s in shots if s.split == split]
        k = max(1, round(limit * len(group) / len(shots)))
        out += [group[i] for i in np.unique(np.round(np.linspace(0, len(group) - 1, k)).astype(int))]
    return sorted(out, key=lambda s: s.name)


def _survey_normalisation(like: Path, seed: int, preset: str) -> Normalisation:
    """The normalisation of the survey at ``like``, after checking it shows the same city."""
    side_path = like / SIDE_FILE
    if not side_path.is_file():
        raise UserError(f"--like {like}: no {SIDE_FILE}; expected a survey written by 'latitude-export synth'")
    path = like / COORDINATES_FILE
    try:
        side = SideInfo.read(side_path)
        normalisation = parse_coordinates(load_pt(path, str(path)), str(path))
    except DatasetError as e:
        raise UserError(f"--like {like}: {e}") from None
    if side.kind != "survey" or (side.city_seed, side.city_preset) != (seed, preset):
        raise UserError(f"--like {like}: a {side.kind} of city seed {side.city_seed} ({side.city_preset}); "
                        f"expected a survey of seed {seed} ({preset})")
    return normalisation


class _Progress:
    """Progress line on ``stream``: count/total, images/s and ETA; overwritten in place on a
    terminal, else one line every ``LOG_EVERY_S`` seconds and at the end."""

    LOG_EVERY_S = 15.0

    def __init__(self, stream: TextIO, total: int) -> None:
        self.stream, self.total = stream, total
        self.start = self.last = time.monotonic()

    def update(self, done: int) -> None:
        now = time.monotonic()
        tty = self.stream.isatty()
        if not (tty or done == self.total or now - self.last >= self.LOG_EVERY_S):
            return
        self.last = now
        rate = done / max(now - self.start, 1e-9)
        line = f"synth: {done}/{self.total} images  {rate:.2f} images/s  ETA {(self.total - done) / rate:.0f} s"
        self.stream.write(f"\r{line}" if tty else f"{line}\n")
        if tty and done == self.total:
            self.stream.write("\n")
        self.stream.flush()
