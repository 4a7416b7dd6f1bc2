"""Keyframes for direct tracking: sparse RGB-D samples of the map at a reference pose.

A keyframe is made once (render once) and aligned to many frames. Its pixels come in *patches*:
``S x S`` level-0 pixel blocks, ``S = 2^(levels - 1)``, aligned to the coarsest pyramid grid, so
that each patch is one coarsest-level pixel and nests exactly into the box pyramid of
:mod:`.pyramid`. The reference of a level-l point is the mean of a ``2^l x 2^l`` block of rendered
samples (intensity and 3D point), which is what the observed image's level-l pixel averages too:
the coarse levels compare like with like without rendering more rays.

Selection (:func:`select_patches`): each patch is scored by its image-gradient energy summed over
the pyramid levels of a *guide* image (the observed frame at the keyframe pose); candidates are
3 x 3 local maxima of that score (non-max suppression) above ``min_score``; the best candidate of
each cell of a grid over the image comes first (spread), then the remaining ones by score.

Frames and units: ``c2w`` is the metric DRB keyframe pose (3, 4), camera axes x right, y up,
z back; points are in that camera frame, metres (depth along the optical axis is ``-z``); pixel
coordinates ``uv`` (column, row) are level-0 with centres at +0.5; intensities are luma in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..camera import PinholeCamera
from ..nerf.precision import check_precision, field_precision
from ..nerf.renderer import MapRenderer
from .pyramid import Pyramid, luma


@dataclass(frozen=True)
class KeyframeConfig:
    """How keyframes are made (defaults: 2048 rays at most, 4 levels for a 480 x 240 frame,
    whose coarsest level of 8-pixel blocks gives a basin of about 5 pixels).

    ``levels``: pyramid levels (patch side ``2^(levels - 1)`` pixels); ``patches``: at most this
    many patches, so at most ``patches * 4^(levels - 1)`` rays are rendered; ``min_score``: the
    least summed RMS gradient (intensity per level pixel) of a patch; ``max_plane_deviation``:
    a patch is dropped when the inverse depths of its rays deviate from their best affine
    function of (u, v) (what a plane gives) by more than this fraction of their mean: a depth
    edge, where occlusion and parallax break the warp; so is a patch with a ray of
    non-finite depth (sky) or one longer than ``max_depth_m``. ``precision``: of the map
    field's matrix products in the render (:mod:`latitude_edge.nerf.precision`).
    """

    levels: int = 4
    patches: int = 32
    min_score: float = 0.01
    max_plane_deviation: float = 0.03
    max_depth_m: float = 2000.0
    precision: str = "float32"

    def __post_init__(self) -> None:
        for name in ("levels", "patches"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"keyframe.{name}: expected a positive integer, got {v!r}")
        for name in ("min_score", "max_plane_deviation", "max_depth_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"keyframe.{name}: expected a non-negative number, got {v!r}")
        check_precision(self.precision, "keyframe.precision")

    @property
    def patch_size(self) -> int:
        """Patch side in level-0 pixels."""
        return 1 << (self.levels - 1)


@dataclass(frozen=True)
class KeyframeLevel:
    """Reference points of one pyramid level: ``points`` (N, 3) float64 keyframe-camera metres,
    ``intensity`` (N,) float64 luma, ``uv`` (N, 2) float64 level-0 pixel coordinates they were
    rendered at (block centres)."""

    points: np.ndarray
    intensity: np.ndarray
    uv: np.ndarray


@dataclass(frozen=True)
class Keyframe:
    """Reference of the aligner: metric DRB pose ``c2w`` (3, 4) float64, ``levels`` (level 0,
    the finest, first) and the number of ``rays`` rendered to make it."""

    c2w: np.ndarray
    levels: tuple[KeyframeLevel, ...]
    rays: int

    @property
    def point_counts(self) -> tuple[int, ...]:
        """Points per level, finest first."""
        return tuple(len(level.intensity) for level in self.levels)


def _morton_offsets(side: int) -> np.ndarray:
    """(side^2, 2) (column, row) offsets of a side x side block in Z order, so that every run
    of 4^l consecutive offsets is an aligned 2^l x 2^l sub-block."""
    k = np.arange(side * side)
    col = np.zeros_like(k)
    row = np.zeros_like(k)
    for bit in range(side.bit_length()):
        col |= ((k >> (2 * bit)) & 1) << bit
        row |= ((k >> (2 * bit + 1)) & 1) << bit
    return np.stack([col, row], -1)


def _plane_deviation(inverse_depth: np.ndarray, side: int) -> np.ndarray:
    """Per patch (P,): max |1/z - affine fit in (u, v)| / mean(1/z) of its (P, side^2) rays."""
    offsets = _morton_offsets(side).astype(np.float64)
    design = np.concatenate([np.ones((side * side, 1)), offsets], 1)
    fit = inverse_depth @ np.linalg.pinv(design).T @ design.T
    return np.abs(inverse_depth - fit).max(1) / inverse_depth.mean(1)


def select_patches(guide: Pyramid, config: KeyframeConfig) -> np.ndarray:
    """Patches (P, 2) int (column, row) in coarsest-level pixels, best first, P <= config.patches.

    ``guide`` needs at least ``config.levels`` levels. Patches on the first coarse row and
    column and on the last two are never chosen (their coarse samples would start outside the
    region where :func:`~.pyramid.sample` is valid).
    """
    if len(guide.levels) < config.levels:
        raise ValueError(f"guide pyramid: expected at least {config.levels} levels, got {len(guide.levels)}")
    top = guide.levels[config.levels - 1]
    score = np.zeros((top.height, top.width))
    for level in range(config.levels):
        s = 1 << (config.levels - 1 - level)
        energy = guide.levels[level].gradient_energy[: top.height * s, : top.width * s]
        score += np.sqrt(energy.reshape(top.height, s, top.width, s).mean(axis=(1, 3)))
    eligible = np.zeros_like(score, dtype=bool)
    eligible[1:-2, 1:-2] = True
    eligible &= score >= config.min_score
    local_max = score >= cv2.dilate(score.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.float64)
    rows, cols = np.nonzero(eligible)
    if rows.size == 0:
        return np.zeros((0, 2), np.intp)
    s = score[rows, cols]
    is_max = local_max[rows, cols]
    ny = max(1, int(round(np.sqrt(config.patches * top.height / top.width))))
    nx = max(1, int(round(config.patches / ny)))
    cell = (rows * ny // top.height) * nx + cols * nx // top.width
    # Rank 0: the best local maximum of each grid cell; 1: the other maxima; 2: the rest.
    maxima = np.flatnonzero(is_max)
    maxima = maxima[np.lexsort((-s[maxima], cell[maxima]))]
    _, first = np.unique(cell[maxima], return_index=True)
    rank = np.where(is_max, 1, 2)
    rank[maxima[first]] = 0
    ranked = np.lexsort((-s, rank))
    pick = ranked[: config.patches]
    return np.stack([cols[pick], rows[pick]], -1)


def patch_pixels(patches: np.ndarray, config: KeyframeConfig) -> np.ndarray:
    """Level-0 pixel centres (P * S^2, 2) float64 of ``patches`` (P, 2), patch by patch in Z order."""
    side = config.patch_size
    px = patches[:, None, :] * side + _morton_offsets(side)[None]
    return px.reshape(-1, 2).astype(np.float64) + 0.5


def keyframe_pixels(guide: Pyramid, config: KeyframeConfig) -> np.ndarray:
    """The pixels (R, 2) to render for a keyframe whose guide image is ``guide``."""
    return patch_pixels(select_patches(guide, config), config)


def reproject_guide(guide: Pyramid, camera: PinholeCamera, c2w_frame: np.ndarray, c2w_view: np.ndarray,
                    depth_m: float) -> Pyramid:
    """``guide`` (the pyramid of the frame seen from metric DRB ``c2w_frame`` (3, 4)) as it would
    look from ``c2w_view`` (3, 4): a guide for a keyframe rendered ahead of the frame.

    The scene is taken as the plane ``depth_m`` metres in front of the view (along its optical
    axis), so the two images are related by that plane's homography: a nadir camera over a city
    sees mostly ground, and the guide only picks where the texture is. Meant for small moves
    (the plane in front of both cameras); lens distortion is ignored. Pixels the frame did not
    see repeat its border (they add no gradient across it); the pyramid has ``guide``'s levels
    and size.
    """
    if not (np.isfinite(depth_m) and depth_m > 0):
        raise ValueError(f"guide reprojection depth_m: expected a positive number of metres, got {depth_m!r}")
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    unproject = np.array([[1 / fx, 0, -cx / fx], [0, -1 / fy, cy / fy], [0, 0, -1.0]])  # pixel -> ray at unit depth (x right, y up, z back)
    project = np.array([[fx, 0, -cx], [0, -fy, -cy], [0, 0, -1.0]])  # camera point -> homogeneous pixel
    frame, view = np.asarray(c2w_frame, dtype=np.float64), np.asarray(c2w_view, dtype=np.float64)
    frame_r, view_r = frame[:, :3], view[:, :3]
    shift = view_r.T @ (view[:, 3] - frame[:, 3])  # the view's centre from the frame's, view axes
    plane = np.eye(3) + np.outer(shift, [0.0, 0.0, -1.0 / depth_m])  # p + shift for the view's points on the plane z = -depth
    view_to_frame = project @ frame_r.T @ view_r @ plane @ unproject
    centres = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])  # OpenCV pixel centres at integers, ours at +0.5
    h = np.linalg.inv(centres) @ view_to_frame @ centres
    w, height = guide.size
    warped = cv2.warpPerspective(guide.levels[0].intensity, h, (w, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    return Pyramid.build(warped, len(guide.levels), "reprojected guide")


def keyframe_from_samples(camera: PinholeCamera, c2w: np.ndarray, uv: np.ndarray, rgb: np.ndarray,
                          depth_m: np.ndarray, config: KeyframeConfig) -> Keyframe:
    """Build a keyframe from rendered samples at :func:`keyframe_pixels` ``uv`` (R, 2).

    ``rgb`` (R, 3) in [0, 1] and ``depth_m`` (R,) metres *along each ray* (as
    :meth:`MapRenderer.render_pixels` and the city renderer give), pose ``c2w`` (3, 4) metric
    DRB. A patch with a ray of non-finite, non-positive or too long depth, or over a depth edge
    (see :class:`KeyframeConfig`), is dropped from every level.
    """
    pose = np.asarray(c2w, dtype=np.float64)
    if pose.shape != (3, 4) or not np.isfinite(pose).all():
        raise ValueError(f"keyframe c2w: expected a finite (3, 4) pose, got shape {pose.shape}")
    uv = np.asarray(uv, dtype=np.float64)
    rgb = np.asarray(rgb, dtype=np.float64)
    depth = np.asarray(depth_m, dtype=np.float64)
    block = config.patch_size ** 2
    r = uv.shape[0]
    if uv.shape != (r, 2) or r % block:
        raise ValueError(f"keyframe uv: expected (P * {block}, 2) patch pixels, got shape {uv.shape}")
    if rgb.shape != (r, 3) or depth.shape != (r,):
        raise ValueError(f"keyframe samples: expected rgb ({r}, 3) and depth ({r},), got {rgb.shape} and {depth.shape}")
    dirs = camera.directions_camera(torch.from_numpy(uv)).numpy()
    ok = np.isfinite(depth) & (depth > 0) & (depth <= config.max_depth_m)
    points = dirs * np.where(ok, depth, 1.0)[:, None]
    z = -points[:, 2].reshape(-1, block)
    keep = ok.reshape(-1, block).all(1) & (z.min(1) > 0)
    keep &= _plane_deviation(1.0 / np.where(keep[:, None], z, 1.0), config.patch_size) <= config.max_plane_deviation
    points = points.reshape(-1, block, 3)[keep].reshape(-1, 3)
    intensity = luma(np.clip(rgb, 0.0, 1.0)).reshape(-1, block)[keep].reshape(-1)
    uv = uv.reshape(-1, block, 2)[keep].reshape(-1, 2)
    levels = []
    for level in range(config.levels):
        n = 4 ** level
        levels.append(KeyframeLevel(points.reshape(-1, n, 3).mean(1), intensity.reshape(-1, n).mean(1),
                                    uv.reshape(-1, n, 2).mean(1)))
    return Keyframe(pose, tuple(levels), r)


def keyframe_from_rgbd(camera: PinholeCamera, c2w: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray,
                       config: KeyframeConfig = KeyframeConfig()) -> Keyframe:
    """Keyframe from a dense RGB-D image at ``c2w`` (3, 4) metric DRB (the image is its own guide).

    ``rgb`` (H, W, 3) uint8 or float in [0, 1], ``depth_m`` (H, W) metres along each ray
    (``inf`` = sky), H x W = the camera's size; e.g. :func:`latitude_edge.sim.city_renderer.render_rgbd`.
    """
    _check_size(camera, rgb, "keyframe rgb")
    depth = np.asarray(depth_m)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"keyframe depth: expected shape {(camera.height, camera.width)}, got {depth.shape}")
    uv = keyframe_pixels(Pyramid.build(rgb, config.levels, "keyframe rgb"), config)
    col, row = (uv - 0.5).astype(np.intp).T
    colours = np.asarray(rgb)[row, col]
    colours = colours / 255.0 if colours.dtype == np.uint8 else colours
    return keyframe_from_samples(camera, c2w, uv, colours, depth[row, col], config)


@torch.no_grad()
def render_keyframe(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, guide: Pyramid,
                    appearance: int | torch.Tensor, config: KeyframeConfig = KeyframeConfig(),
                    cells: list[int] | None = None) -> Keyframe:
    """Keyframe rendered through the map at ``c2w`` (3, 4) metric DRB, pixels chosen on ``guide``
    (the pyramid of the observed frame at that pose, same size as ``camera``).

    One :meth:`MapRenderer.render_pixels` call at ``config.precision``, no gradients;
    ``appearance`` and ``cells`` are passed on (an embedding index or vector; the cells to route
    through, default all).
    """
    s = config.patch_size
    if guide.size != (camera.width // s * s, camera.height // s * s):
        raise ValueError(f"keyframe guide: expected a pyramid of a {camera.width}x{camera.height} image, got level 0 {guide.size}")
    uv = keyframe_pixels(guide, config)
    pose = torch.as_tensor(np.asarray(c2w, dtype=np.float64))
    with field_precision(config.precision):
        rgb, depth = renderer.render_pixels(camera, pose, torch.from_numpy(uv), appearance, cells=cells)
    return keyframe_from_samples(camera, c2w, uv, rgb.double().cpu().numpy(), depth.double().cpu().numpy(), config)


def _check_size(camera: PinholeCamera, image: np.ndarray, where: str) -> None:
    shape = np.shape(image)
    if len(shape) < 2 or shape[:2] != (camera.height, camera.width):
        raise ValueError(f"{where}: expected a {camera.width}x{camera.height} image, got shape {shape}")
