"""Ray-cast RGB-D renderer of the procedural city.

Frames and units: metric DRB map frame (x down, y right = east, z back = south), metres; c2w is
3x4 ``[R | t]`` with camera axes x right, y up, z back (:class:`~latitude_edge.camera.PinholeCamera`
rays, pixel centres at +0.5). Depth is the metric distance along the *unit* ray direction (the
same definition as a NeRF's expected depth ``sum w_i t_i``), ``+inf`` where the ray sees sky.

Each ray finds its nearest solid (:mod:`.city_raycast`) or the ground plane ``x = 0``, takes the
procedural albedo of the surface (:mod:`.city_textures`), filtered over the pixel's footprint,
and is shaded by :class:`~.lighting.Lighting` (Lambert, optional cast shadows by a secondary ray
toward the sun). Rays are processed in chunks of ``CHUNK_RAYS``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from latitude_edge.camera import PinholeCamera

from . import city_textures as tex
from .city import City, Material
from .city_raycast import KIND_BOX, KIND_ELLIPSOID, KIND_NONE, Hits, PackedCity, box_slabs, cast, packed, per_city, render_threads
from .lighting import Lighting

CHUNK_RAYS = 1 << 16
_SHADOW_OFFSET_M = 0.02


def _as_tensor(a: np.ndarray | torch.Tensor) -> torch.Tensor:
    return (a if isinstance(a, torch.Tensor) else torch.from_numpy(np.asarray(a))).to(torch.float32)


def _ground_t(o: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Distance to the ground plane x = 0 (``inf`` for rays that never reach it)."""
    t = -o[:, 0] / d[:, 0].clamp_min(1e-12)
    return torch.where((d[:, 0] > 1e-9) & (o[:, 0] < 0), t, torch.full_like(t, torch.inf))


def _surfaces(city: City, pc: PackedCity, o: torch.Tensor, d: torch.Tensor, hits: Hits, depth: torch.Tensor,
              pixel_angle: float, footprint_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Albedo (N, 3) and unit normal (N, 3) of the surface each (non-sky) ray hits."""
    tt = per_city(city, tex.TextureTables.from_city)
    n = o.shape[0]
    p = o + d * depth[:, None]
    albedo, normal = torch.zeros(n, 3), torch.zeros(n, 3)
    normal[:, 0] = -1.0

    def width(idx: torch.Tensor, cos: torch.Tensor) -> torch.Tensor:
        w = footprint_m + pixel_angle * depth[idx]
        return (w / cos.abs().clamp_min(0.25)).clamp_min(tex.W_MIN_M)

    g = torch.nonzero((hits.kind == KIND_NONE) & torch.isfinite(depth)).squeeze(1)
    if g.numel():
        albedo[g] = tex.ground_albedo(tt, p[g, 1], p[g, 2], width(g, d[g, 0]))
    e = torch.nonzero(hits.kind == KIND_ELLIPSOID).squeeze(1)
    if e.numel():
        k = hits.index[e]
        ell = pc.ell_table[:, k].T
        nrm = (p[e] - ell[:, :3]) * ell[:, 3:] ** 2
        nrm = nrm / nrm.norm(dim=-1, keepdim=True)
        w = width(e, (nrm * d[e]).sum(-1))
        normal[e] = tex.foliage_normal(nrm, p[e], w, tt.salt)
        albedo[e] = tex.foliage_albedo(pc.ell_colour[k], p[e], -nrm[:, 0], w, tt.salt)
    b = torch.nonzero(hits.kind == KIND_BOX).squeeze(1)
    if b.numel():
        normal[b], albedo[b] = _box_surfaces(tt, pc, hits.index[b], o[b], d[b], p[b], width, b)
    return albedo, normal


def _box_surfaces(tt, pc: PackedCity, k, o, d, p, width, rows):
    """Normals and albedo of box hits: boxes ``k`` (M,), rays ``o, d`` and points ``p`` (M, 3),
    ``width(rows, cos)`` the texture filter width of those ``rows`` of the caller."""
    _, axis, e = box_slabs(pc, k, o.T.contiguous(), d.T.contiguous())
    cy, cz, hy, hz, cos, sin, xc, hx = pc.box_table[:, k]
    dy, dz = p[:, 1] - cy, p[:, 2] - cz
    ly, lz = cos * dy + sin * dz, cos * dz - sin * dy
    along = torch.where(axis == 1, e[0], e[1])
    sign = -torch.sign(torch.where(axis == 0, d[:, 0], along))
    top = axis == 0
    nrm = torch.zeros_like(p)
    nrm[:, 0] = torch.where(top, sign, torch.zeros_like(sign))
    ny_loc = torch.where(axis == 1, sign, torch.zeros_like(sign))
    nz_loc = torch.where(axis == 2, sign, torch.zeros_like(sign))
    nrm[:, 1] = cos * ny_loc - sin * nz_loc
    nrm[:, 2] = sin * ny_loc + cos * nz_loc
    u = torch.where(axis == 1, lz + hz, ly + hy)
    length = torch.where(axis == 1, 2 * hz, 2 * hy)
    face = (axis - 1).clamp_min(0) * 2 + (sign > 0).long()
    alt = -p[:, 0]
    bottom, top_m = -xc - hx, hx - xc
    w = width(rows, (nrm * d).sum(-1))
    colour = pc.box_colour[k]
    mat = pc.box_material[k]
    out = torch.zeros_like(p)

    def fill(m: torch.Tensor, fn) -> None:
        i = torch.nonzero(m).squeeze(1)
        if i.numel():
            out[i] = fn(i)

    owner = pc.box_owner[k]
    fill((mat == Material.BUILDING) & top, lambda i: tex.roof_albedo(tt, owner[i], ly[i], lz[i], hy[i], hz[i], w[i]))
    fill((mat == Material.BUILDING) & ~top, lambda i: tex.facade_albedo(tt, owner[i], face[i], u[i], length[i], alt[i], top_m[i], w[i]))
    fill(mat == Material.ROOF_UNIT, lambda i: tex.unit_albedo(colour[i], top[i], ly[i], lz[i], hy[i], hz[i], alt[i], w[i]))
    fill(mat == Material.ROOF_HOUSING, lambda i: tex.housing_albedo(colour[i], top[i], face[i] == 3, u[i], length[i], alt[i], bottom[i], w[i], tt.salt))
    fill(mat == Material.CAR, lambda i: tex.car_albedo(colour[i], top[i], bottom[i] > 0.5, alt[i], bottom[i], w[i]))
    fill(mat == Material.TRUNK, lambda i: tex.bark_albedo(p[i], w[i], tt.salt))
    fill(mat == Material.PROP, lambda i: tex.plain_albedo(colour[i], p[i], w[i], tt.salt))
    return nrm, out


def _render_chunk(city: City, o, d, lighting: Lighting, pixel_angle: float, footprint_m: float):
    pc = packed(city)
    t_ground = _ground_t(o, d)
    hits = cast(pc, o, d, t_ground)
    depth = torch.where(torch.isfinite(hits.t), hits.t, t_ground)
    rgb = torch.empty_like(d)
    finite = torch.isfinite(depth)
    sky = torch.nonzero(~finite).squeeze(1)
    if sky.numel():
        rgb[sky] = lighting.sky(d[sky])
    solid = torch.nonzero(finite).squeeze(1)
    if solid.numel():
        sub = Hits(hits.t[solid], hits.kind[solid], hits.index[solid])
        albedo, normal = _surfaces(city, pc, o[solid], d[solid], sub, depth[solid], pixel_angle, footprint_m)
        visible = None
        if lighting.shadows:
            sun = torch.tensor(lighting.sun_direction(), dtype=torch.float32)
            visible = torch.ones(solid.numel())
            lit = torch.nonzero(normal @ sun > 0).squeeze(1)
            if lit.numel():
                start = o[solid[lit]] + d[solid[lit]] * depth[solid[lit], None] + _SHADOW_OFFSET_M * normal[lit]
                blocked = torch.isfinite(cast(pc, start, sun.expand(lit.numel(), 3).contiguous()).t)
                visible[lit] = (~blocked).float()
        rgb[solid] = lighting.shade(albedo, normal, visible)
    return rgb, depth


def render_rays(city: City, origins: np.ndarray | torch.Tensor, dirs: np.ndarray | torch.Tensor, lighting: Lighting,
                pixel_angle_rad: float = 0.0, footprint_m: float = 0.0) -> tuple:
    """Colour and depth of rays ``origins`` (N, 3), ``dirs`` (N, 3) (normalised here) in metric DRB.

    Texture filter width on a surface at distance t: ``footprint_m + pixel_angle_rad * t``
    metres (divided by the cosine of incidence); leave both 0 for point samples. Returns
    ``rgb`` (N, 3) in [0, 1] and ``depth`` (N,) metres (``inf`` = sky), float32, as torch
    tensors when ``origins`` is one, else as numpy arrays.
    """
    as_torch = isinstance(origins, torch.Tensor)
    o, d = _as_tensor(origins), _as_tensor(dirs)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"render_rays: expected origins and dirs of shape (N, 3), got {tuple(o.shape)} and {tuple(d.shape)}")
    d = d / d.norm(dim=-1, keepdim=True)
    rgbs, depths = [], []
    with torch.inference_mode(), render_threads():
        for s in range(0, o.shape[0], CHUNK_RAYS):
            rgb, depth = _render_chunk(city, o[s:s + CHUNK_RAYS], d[s:s + CHUNK_RAYS], lighting, pixel_angle_rad, footprint_m)
            rgbs.append(rgb)
            depths.append(depth)
    rgb = torch.cat(rgbs) if rgbs else torch.zeros(0, 3)
    depth = torch.cat(depths) if depths else torch.zeros(0)
    return (rgb, depth) if as_torch else (rgb.numpy(), depth.numpy())


def ray_depth(city: City, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Depth only (N,) metres (``inf`` = sky) of rays ``origins, dirs`` (N, 3) (normalised
    here, as in :func:`render_rays`), metric DRB."""
    out = []
    with torch.inference_mode(), render_threads():
        for s in range(0, origins.shape[0], CHUNK_RAYS):
            o, d = origins[s:s + CHUNK_RAYS].float(), dirs[s:s + CHUNK_RAYS].float()
            d = d / d.norm(dim=-1, keepdim=True)
            t_ground = _ground_t(o, d)
            t = cast(packed(city), o, d, t_ground).t
            out.append(torch.where(torch.isfinite(t), t, t_ground))
    return torch.cat(out) if out else torch.zeros(0)


def render_rgbd(city: City, camera: PinholeCamera, c2w: np.ndarray | torch.Tensor, lighting: Lighting,
                supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Render the (undistorted) image of ``camera`` at metric DRB pose ``c2w`` (3, 4).

    ``supersample`` s > 1 averages an s x s grid of sub-pixel rays per pixel (the rays of
    ``camera.scaled(s)``) for the colour; depth is always that of the pixel-centre ray.
    Returns ``rgb`` (H, W, 3) float32 in [0, 1] and ``depth`` (H, W) float32 metres (inf = sky).
    """
    pose = _as_tensor(c2w)
    if pose.shape != (3, 4) or not torch.isfinite(pose).all():
        raise ValueError(f"c2w: expected a finite (3, 4) pose, got shape {tuple(pose.shape)}")
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise ValueError(f"supersample: expected a positive integer, got {supersample!r}")
    s = int(supersample)
    h, w = camera.height, camera.width
    o, d = camera.rays(pose)
    if s == 1:
        rgb, depth = render_rays(city, o, d, lighting, pixel_angle_rad=1.0 / camera.fx)
    else:
        fine = camera.scaled(s)
        fo, fd = fine.rays(pose)
        rgb_f, _ = render_rays(city, fo, fd, lighting, pixel_angle_rad=1.0 / fine.fx)
        rgb = rgb_f.reshape(h, s, w, s, 3).mean((1, 3))
        depth = ray_depth(city, o, d)
    return rgb.reshape(h, w, 3).numpy(), depth.reshape(h, w).numpy()


#: Lighting of :func:`render_top_view`: a high sun, no shadows.
TOP_VIEW_LIGHTING = Lighting(sun_azimuth_deg=160.0, sun_elevation_deg=65.0, exposure=1.0, ambient=0.4)


def render_top_view(city: City, resolution_m: float) -> np.ndarray:
    """Orthographic nadir RGB (H, W, 3) float32 of ``[-extent, extent]^2`` (see :meth:`City.top_view`)."""
    if not (np.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution_m: expected a positive number, got {resolution_m!r}")
    n = int(np.ceil(2 * city.extent_m / resolution_m))
    centres = -city.extent_m + (np.arange(n) + 0.5) * resolution_m
    zz, yy = np.meshgrid(centres, centres, indexing="ij")  # rows: z (north at the top), columns: y
    top = packed(city).top + 5.0
    o = torch.tensor(np.stack([np.full(zz.size, -top), yy.ravel(), zz.ravel()], -1), dtype=torch.float32)
    d = torch.tensor([[1.0, 0.0, 0.0]]).expand(zz.size, 3).contiguous()
    rgb, _ = render_rays(city, o, d, TOP_VIEW_LIGHTING, footprint_m=resolution_m)
    return rgb.reshape(n, n, 3).numpy()


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (-1.0, 0.0, 0.0)) -> np.ndarray:
    """c2w (3, 4) float64 of a camera at ``eye`` looking at ``target`` (metric DRB), image up
    as close to ``up`` as possible (default: altitude up; for a nadir view pass e.g. north
    ``(0, 0, -1)``)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    if np.linalg.norm(back) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("look_at: 'up' is parallel to the viewing direction; pass another up vector")
    right /= np.linalg.norm(right)
    return np.concatenate([np.stack([right, np.cross(back, right), back], 1), eye[:, None]], 1)


def save_preview(city: City, path: str | Path, supersample: int = 2) -> Path:
    """Write a PNG of six views of ``city`` (nadir and oblique at 40-90 m, one with cast
    shadows, and the top view) to ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cam = PinholeCamera(480, 320, 400.0, 400.0, 240.0, 160.0)
    e = city.extent_m
    sunny = Lighting(sun_azimuth_deg=200.0, sun_elevation_deg=45.0, exposure=1.05, ambient=0.35)
    views = [
        ("nadir, 60 m", look_at((-60, 0.12 * e, -0.1 * e), (0, 0.12 * e, -0.1 * e), (0, 0, -1)), sunny),
        ("nadir, 90 m, shadows", look_at((-90, -0.4 * e, 0.3 * e), (0, -0.4 * e, 0.3 * e), (0, 0, -1)),
         Lighting(**{**sunny.to_dict(), "shadows": True})),
        ("oblique 45 deg, 50 m", look_at((-50, -0.6 * e, 0.6 * e), (0, -0.6 * e + 35, 0.6 * e - 35)), sunny),
        ("oblique, 40 m", look_at((-40, 0.7 * e, 0.7 * e), (-5, 0.2 * e, 0.1 * e)), Lighting(90.0, 40.0, 1.0, (1.05, 1.0, 0.93), 0.35, True)),
        ("oblique 60 deg, 80 m", look_at((-80, 0.0, 0.8 * e), (0, 0.0, 0.8 * e - 46)), Lighting(320.0, 60.0, 0.9, (0.95, 1.0, 1.08), 0.4)),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.2))
    for ax, (title, c2w, light) in zip(axes.flat, views):
        rgb, _ = render_rgbd(city, cam, c2w, light, supersample)
        ax.imshow(rgb)
        ax.set_title(title)
        ax.axis("off")
    ax = axes.flat[-1]
    ax.imshow(city.top_view(max(0.5, 2 * e / 720)), extent=(-e, e, e, -e))
    ax.set_title(f"top view ({2 * e:.0f} m; y east right, z south down)")
    ax.set_xlabel("y (m)")
    ax.set_ylabel("z (m)")
    fig.suptitle(f"procedural city seed {city.seed} ({city.preset}): {len(city.buildings)} buildings, {len(city.trees)} trees")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
