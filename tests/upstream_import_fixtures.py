"""Upstream-format fixtures for the import tests: TorchScript containers, params.pt,
coordinates.pt, training configs, raw checkpoints, and an independent reference renderer.

The modules below mimic upstream's ``NeRF`` / ``Embedding`` / ``MegaNeRFContainer`` *names and
shapes* (``docs/upstream.md`` §1.1, §1.3, §1.5): ``sub_module_<i>.xyz_encodings.<j>.0.weight``,
``embedding_a``, ``xyz_encoding_final``, ``dir_a_encoding.0``, ``sigma``, ``rgb``; container
attributes ``centroids``, ``grid_dim`` (int32), ``min_position``, ``max_position``,
``need_viewdir``, ``need_appearance_embedding``, ``cluster_2d``. The LATITUDE variant adds the
scalar ``progress`` parameters and, like the real files, calls ``.cuda()`` in the compiled
forward, so any forward call on CPU fails. Nothing here imports ``latitude_edge.nerf``: the
reference renderer implements upstream's equations (rays with +0.5 pixel centres, altitude
clipping, linear + deterministic inverse-CDF samples composited together, PE, MLP, shifted
softplus, inverse-distance routing with the boundary margin) in plain torch.
"""

from __future__ import annotations

import math
import random
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

# --- the scene, in normalised DRB (metric = normalised * SCALE + ORIGIN) ---------------------
ORIGIN = np.array([-16.0, 32.0, 48.0])
SCALE = 64.0
ALTITUDE_N = (-0.25, 0.125)  # [top, ground] normalised down coordinates
ALTITUDE_M = tuple(a * SCALE + ORIGIN[0] for a in ALTITUDE_N)  # (-32, -8) metres
NEAR_M = 1.0
CENTROIDS_2X2 = np.array([[0, -0.25, -0.25], [0, -0.25, 0.25], [0, 0.25, -0.25], [0, 0.25, 0.25]], np.float32)
IMAGE_NAMES = ["000000.jpg", "000001.jpg", "000002.jpg", "000003.jpg", "000004.jpg"]


@dataclass(frozen=True)
class Arch:
    """Upstream NeRF options: PE bands, trunk, appearance (colour width = layer_dim // 2 as upstream)."""

    xyz_bands: int = 3
    dir_bands: int = 2
    layers: int = 4
    layer_dim: int = 16
    skips: tuple[int, ...] = (2,)
    appearance_dim: int = 4
    appearance_count: int = len(IMAGE_NAMES)


SMALL = Arch()
PAPER = Arch(12, 4, 8, 256, (4,), 48, len(IMAGE_NAMES))


class Embedding(nn.Module):
    """Upstream ``Embedding``: ``[x, sin(2^k x), cos(2^k x) ...]``, ``freq_bands`` a plain attribute."""

    def __init__(self, bands: int) -> None:
        super().__init__()
        self.bands = bands
        self.freq_bands = 2 ** torch.linspace(0, bands - 1, bands)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = [x]
        for k in range(self.bands):
            out += [torch.sin(self.freq_bands[k] * x), torch.cos(self.freq_bands[k] * x)]
        return torch.cat(out, -1)


class LatitudeEmbedding(nn.Module):
    """LATITUDE's ``Embedding``: a ``progress`` parameter, a cosine band window and ``.cuda()``."""

    def __init__(self, bands: int) -> None:
        super().__init__()
        self.bands = bands
        self.freq_bands = 2 ** torch.linspace(0, bands - 1, bands)
        self.progress = nn.Parameter(torch.tensor(1.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = [x]
        alpha = (self.progress + 0.7) * self.bands
        for k in range(self.bands):
            w = (1 - torch.cos(math.pi * torch.clamp(alpha - k, 0.0, 1.0))) / 2
            out += [w * torch.sin(self.freq_bands[k] * x), w * torch.cos(self.freq_bands[k] * x)]
        return torch.cat(out, -1).cuda()


class NeRF(nn.Module):
    """Upstream ``NeRF`` parameter names and shapes (input row ``[xyz, dir, appearance index]``)."""

    def __init__(self, arch: Arch, latitude: bool, xyz_dim: int = 3) -> None:
        super().__init__()
        emb = LatitudeEmbedding if latitude else Embedding
        self.embedding_xyz = emb(arch.xyz_bands)
        self.embedding_dir = emb(arch.dir_bands)
        self.xyz_dim = xyz_dim
        self.skips = list(arch.skips)
        xyz_pe = xyz_dim * (1 + 2 * arch.xyz_bands)
        dir_pe = 3 * (1 + 2 * arch.dir_bands)
        w = arch.layer_dim
        self.xyz_encodings = nn.ModuleList(
            nn.Sequential(nn.Linear(xyz_pe if i == 0 else w + (xyz_pe if i in arch.skips else 0), w), nn.ReLU(True))
            for i in range(arch.layers))
        self.embedding_a = nn.Embedding(arch.appearance_count, arch.appearance_dim)
        self.xyz_encoding_final = nn.Linear(w, w)
        self.dir_a_encoding = nn.Sequential(nn.Linear(w + dir_pe + arch.appearance_dim, w // 2), nn.ReLU(True))
        self.sigma = nn.Linear(w, 1)
        self.rgb = nn.Linear(w // 2, 3)
        with torch.no_grad():
            self.sigma.bias.add_(2.0)  # a visibly dense field

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pe = self.embedding_xyz(x[:, :self.xyz_dim])
        h = pe
        for i, layer in enumerate(self.xyz_encodings):
            if i in self.skips:
                h = torch.cat([pe, h], -1)
            h = layer(h)
        sigma = torch.nn.functional.softplus(self.sigma(h) - 1)
        a = self.embedding_a(x[:, -1].long())
        c = self.dir_a_encoding(torch.cat([self.xyz_encoding_final(h), self.embedding_dir(x[:, self.xyz_dim:self.xyz_dim + 3]), a], -1))
        return torch.cat([torch.sigmoid(self.rgb(c)), sigma], -1)


class Container(nn.Module):
    """Upstream ``MegaNeRFContainer``: children and plain attributes only."""

    def __init__(self, subs: list[nn.Module], bg_subs: list[nn.Module], centroids: torch.Tensor, grid_dim: torch.Tensor,
                 min_position: torch.Tensor, max_position: torch.Tensor, need_viewdir: bool,
                 need_appearance_embedding: bool, cluster_2d: bool) -> None:
        super().__init__()
        for i, m in enumerate(subs):
            setattr(self, f"sub_module_{i}", m)
        for i, m in enumerate(bg_subs):
            setattr(self, f"bg_sub_module_{i}", m)
        self.centroids = centroids
        self.grid_dim = grid_dim
        self.min_position = min_position
        self.max_position = max_position
        self.need_viewdir = need_viewdir
        self.need_appearance_embedding = need_appearance_embedding
        self.cluster_2d = cluster_2d

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.sub_module_0(x)


def make_cells(count: int, arch: Arch = SMALL, latitude: bool = False, seed: int = 0) -> list[NeRF]:
    """``count`` seeded random upstream NeRFs."""
    torch.manual_seed(seed)
    return [NeRF(arch, latitude).eval() for _ in range(count)]


def save_container(path: Path, cells: list[nn.Module], centroids: np.ndarray, grid_dim: tuple[int, int],
                   bg_cells: list[nn.Module] = (), cluster_2d: bool = False, placeholder: bool = False) -> Path:
    """``torch.jit.save(torch.jit.script(container))`` as ``merge_submodules.py`` does.

    ``placeholder``: ``convert_to_container.py``'s min 0 / max 1 positions.
    """
    lo, hi = (torch.zeros(3), torch.ones(3)) if placeholder else (torch.tensor([-0.6, -0.5, -0.5]), torch.tensor([-0.4, 0.5, 0.5]))
    c = Container(list(cells), list(bg_cells), torch.as_tensor(centroids, dtype=torch.float32), torch.IntTensor(list(grid_dim)),
                  lo, hi, True, True, cluster_2d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        torch.jit.save(torch.jit.script(c.eval()), str(path))
    return path


def save_params(path: Path, centroids: np.ndarray, grid_dim: tuple[int, int], cluster_2d: bool = False,
                drop: tuple[str, ...] = (), **overrides) -> Path:
    """``params.pt`` with upstream types (0-d tensors in ray_altitude_range, Python floats, lists),
    ``overrides`` replacing values and the keys in ``drop`` left out."""
    d = {
        "origin_drb": torch.tensor(ORIGIN, dtype=torch.float32),
        "pose_scale_factor": SCALE,
        "ray_altitude_range": [torch.tensor(a) for a in ALTITUDE_N],
        "near": NEAR_M / SCALE,
        "far": 2.0,
        "centroids": torch.as_tensor(centroids, dtype=torch.float32),
        "grid_dim": list(grid_dim),
        "min_position": torch.tensor([-0.6, -0.5, -0.5]),
        "max_position": torch.tensor([-0.4, 0.5, 0.5]),
        "cluster_2d": cluster_2d,
    }
    d.update(overrides)
    torch.save({k: v for k, v in d.items() if k not in drop}, path)
    return path


def save_coordinates(path: Path, drop: tuple[str, ...] = ()) -> Path:
    """The dataset's ``coordinates.pt`` without the keys in ``drop``."""
    d = {"origin_drb": torch.tensor(ORIGIN, dtype=torch.float32), "pose_scale_factor": SCALE}
    torch.save({k: v for k, v in d.items() if k not in drop}, path)
    return path


def config_text(arch: Arch = SMALL, coarse: int = 16, fine: int = 24, extra: str = "") -> str:
    """A LATITUDE-style training config in configargparse ``key: value`` form."""
    return (
        "# LATITUDE-style config\n"
        f"ray_altitude_range: [{ALTITUDE_M[0]:g}, {ALTITUDE_M[1]:g}]\n"
        f"coarse_samples: {coarse}\nfine_samples: {fine}\n"
        f"pos_xyz_dim: {arch.xyz_bands}\npos_dir_dim: {arch.dir_bands}\nlayers: {arch.layers}\n"
        f"skip_layers: [{', '.join(str(s) for s in arch.skips)}]\nlayer_dim: {arch.layer_dim}\n"
        f"appearance_dim: {arch.appearance_dim}\n"
        "no_ellipse_bounds: True\nno_bg_nerf: True\n"
        "train_iterations: 183000\n" + extra
    )


def image_indices_text(names: list[str] = IMAGE_NAMES) -> str:
    """``image_indices.txt``: ``index,filename`` lines."""
    return "".join(f"{i},{n}\n" for i, n in enumerate(names))


def save_training_checkpoint(path: Path, cell: nn.Module, ddp: bool = True, bg: nn.Module | None = None) -> Path:
    """An upstream ``<iter>.pt``: state dicts (``module.`` prefix under DDP), optimiser, RNG state."""
    prefix = "module." if ddp else ""
    d = {
        "model_state_dict": {prefix + k: v for k, v in cell.state_dict().items()},
        "optimizers": {"nerf": torch.optim.Adam(cell.parameters(), lr=5e-4).state_dict()},
        "scaler": {},
        "iteration": 150000,
        "dataset_index": 0,
        "torch_random_state": torch.get_rng_state(),
        "np_random_state": np.random.RandomState(0).get_state(),
        "random_state": random.Random(0).getstate(),
    }
    if bg is not None:
        d["bg_model_state_dict"] = bg.state_dict()
    torch.save(d, path)
    return path


@dataclass
class UpstreamDir:
    """Paths of one fixture's upstream files."""

    root: Path
    container: Path | None = None
    params: Path | None = None
    coordinates: Path | None = None
    config: Path | None = None
    image_indices: Path | None = None
    cells: list[NeRF] = field(default_factory=list)


def write_upstream_dir(root: Path, cells: list[NeRF], centroids: np.ndarray, grid_dim: tuple[int, int],
                       arch: Arch = SMALL, cluster_2d: bool = False, config: str | None = None) -> UpstreamDir:
    """Container, params.pt, coordinates.pt, training.yaml and image_indices.txt under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "training.yaml").write_text(config_text(arch) if config is None else config)
    (root / "image_indices.txt").write_text(image_indices_text())
    return UpstreamDir(root, save_container(root / "merged.pt", cells, centroids, grid_dim, cluster_2d=cluster_2d),
                       save_params(root / "params.pt", centroids, grid_dim, cluster_2d), save_coordinates(root / "coordinates.pt"),
                       root / "training.yaml", root / "image_indices.txt", cells)


# --- independent reference of upstream's rendering equations ---------------------------------

@dataclass(frozen=True)
class Camera:
    """Pinhole ``[fx, fy, cx, cy]`` at ``width x height`` pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (radians)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


#: Camera z (back) along DRB -x (up), so the camera looks down; x right along DRB y.
R_LOOK_DOWN = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def poses_normalised() -> list[np.ndarray]:
    """Two normalised c2w (3, 4): above the slab looking obliquely down; inside it, near horizontal."""
    above = np.hstack([rotation(0.0, 0.5, 0.3) @ R_LOOK_DOWN, [[-0.625], [0.125], [-0.0625]]])
    inside = np.hstack([rotation(0.2, 1.3, -0.4) @ R_LOOK_DOWN, [[-0.125], [-0.1875], [0.25]]])
    return [above, inside]


def to_metric(c2w_n: np.ndarray) -> np.ndarray:
    """Normalised c2w -> metric DRB c2w (metres)."""
    out = c2w_n.copy()
    out[:, 3] = c2w_n[:, 3] * SCALE + ORIGIN
    return out


def ref_rays(camera: Camera, c2w_n: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Upstream ``get_rays`` with pixel centres (+0.5), row-major, computed in float64 -> float32."""
    i, j = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5, indexing="xy")
    d = np.stack([(i - camera.cx) / camera.fx, -(j - camera.cy) / camera.fy, -np.ones_like(i)], -1).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    d = d @ c2w_n[:, :3].T
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(c2w_n[:, 3], d.shape)
    return torch.tensor(o, dtype=torch.float32), torch.tensor(d, dtype=torch.float32)


def ref_bounds(o: torch.Tensor, d: torch.Tensor, near: float, far: float, altitude: tuple[float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """Default near/far, then the top/ground plane truncation for downward rays above them."""
    n = torch.full((o.shape[0],), near)
    f = torch.full((o.shape[0],), far)
    top, ground = altitude
    down = d[:, 0] > 0
    hit_top = down & (o[:, 0] < top)
    n = torch.where(hit_top, torch.clamp((top - o[:, 0]) / torch.where(hit_top, d[:, 0], 1.0), min=near), n)
    hit_ground = down & (o[:, 0] < ground)
    f = torch.where(hit_ground, torch.clamp((ground - o[:, 0]) / torch.where(hit_ground, d[:, 0], 1.0), max=far), f)
    return n, torch.maximum(n, f)


def ref_pe(x: torch.Tensor, bands: int) -> torch.Tensor:
    parts = [x]
    for k in range(bands):
        parts.append(torch.sin((2.0 ** k) * x))
        parts.append(torch.cos((2.0 ** k) * x))
    return torch.cat(parts, 1)


def ref_nerf(sd: dict[str, torch.Tensor], x: torch.Tensor, d: torch.Tensor, appearance: int, arch: Arch) -> tuple[torch.Tensor, torch.Tensor]:
    """One upstream NeRF on points ``x`` (N, 3), dirs ``d`` (N, 3): rgb (N, 3), sigma (N,)."""
    def lin(key: str, h: torch.Tensor) -> torch.Tensor:
        return h @ sd[key + ".weight"].T + sd[key + ".bias"]

    pe = ref_pe(x, arch.xyz_bands)
    h = pe
    for i in range(arch.layers):
        if i in arch.skips:
            h = torch.cat([pe, h], 1)
        h = torch.relu(lin(f"xyz_encodings.{i}.0", h))
    raw = lin("sigma", h)[:, 0] - 1
    sigma = torch.where(raw > 20, raw, torch.log1p(torch.exp(torch.clamp(raw, max=20))))  # softplus(x - 1), threshold 20
    app = sd["embedding_a.weight"][appearance].expand(x.shape[0], -1)
    c = torch.relu(lin("dir_a_encoding.0", torch.cat([lin("xyz_encoding_final", h), ref_pe(d, arch.dir_bands), app], 1)))
    return torch.sigmoid(lin("rgb", c)), sigma


def ref_field(cells: list[dict[str, torch.Tensor]], centroids: np.ndarray, margin: float, cluster_2d: bool,
              x: torch.Tensor, d: torch.Tensor, appearance: int, arch: Arch) -> tuple[torch.Tensor, torch.Tensor]:
    """Upstream ``MegaNeRF.forward``: inverse-distance weights over cells within margin x nearest, blended after activation."""
    c = torch.tensor(centroids, dtype=torch.float32)
    s = 1 if cluster_2d else 0
    dist = ((x[:, None, s:] - c[None, :, s:]) ** 2).sum(-1).sqrt()
    inv = 1.0 / (dist + 1e-8)
    if margin > 1:
        inv = torch.where(dist > margin * dist.min(1, keepdim=True).values, torch.zeros_like(inv), inv)
        w = inv / inv.sum(1, keepdim=True)
    else:
        w = torch.nn.functional.one_hot(dist.argmin(1), len(cells)).float()
    rgb, sigma = torch.zeros(x.shape[0], 3), torch.zeros(x.shape[0])
    for k, sd in enumerate(cells):
        r, g = ref_nerf(sd, x, d, appearance, arch)
        rgb = rgb + w[:, k:k + 1] * r
        sigma = sigma + w[:, k] * g
    return rgb, sigma


def ref_weights(z: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    delta = torch.cat([z[:, 1:] - z[:, :-1], torch.full_like(z[:, :1], 1e10)], 1)
    alpha = 1 - torch.exp(-delta * sigma)
    trans = torch.cat([torch.ones_like(alpha[:, :1]), torch.cumprod(1 - alpha + 1e-8, 1)[:, :-1]], 1)
    return alpha * trans


def ref_fine(z: torch.Tensor, weights: torch.Tensor, n: int) -> torch.Tensor:
    """Deterministic inverse-CDF samples on the coarse mid-points with weights[1:-1] + 1e-8."""
    bins = 0.5 * (z[:, 1:] + z[:, :-1])
    p = weights[:, 1:-1] + 1e-8
    cdf = torch.cat([torch.zeros_like(p[:, :1]), torch.cumsum(p / p.sum(1, keepdim=True), 1)], 1)
    u = torch.linspace(0, 1, n).expand(z.shape[0], n)
    count = (cdf[:, None, :] <= u[:, :, None]).sum(-1)  # entries <= u: the bin above u
    lo = torch.clamp(count - 1, min=0)
    hi = torch.clamp(count, max=bins.shape[1] - 1)
    c_lo, c_hi = cdf.gather(1, lo), cdf.gather(1, hi)
    b_lo, b_hi = bins.gather(1, lo), bins.gather(1, hi)
    denom = torch.where(c_hi - c_lo < 1e-8, torch.ones_like(c_lo), c_hi - c_lo)
    return b_lo + (u - c_lo) / denom * (b_hi - b_lo)


@torch.no_grad()
def ref_render(cells: list[dict[str, torch.Tensor]], centroids: np.ndarray, camera: Camera, c2w_n: np.ndarray,
               coarse: int, fine: int, appearance: int = 0, arch: Arch = SMALL, margin: float = 1.15,
               cluster_2d: bool = False, near: float = NEAR_M / SCALE, far: float = 2.0,
               altitude: tuple[float, float] = ALTITUDE_N) -> tuple[torch.Tensor, torch.Tensor]:
    """Upstream eval-mode render: rgb (H*W, 3) and depth (H*W,) in normalised units along the ray."""
    o, d = ref_rays(camera, c2w_n)
    n, f = ref_bounds(o, d, near, far, altitude)
    s = torch.linspace(0, 1, coarse)
    z = n[:, None] + (f - n)[:, None] * s

    def query(depths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (o[:, None] + d[:, None] * depths[..., None]).reshape(-1, 3)
        dirs = d[:, None].expand(-1, depths.shape[1], -1).reshape(-1, 3)
        rgb, sigma = ref_field(cells, centroids, margin, cluster_2d, x, dirs, appearance, arch)
        return rgb.reshape(*depths.shape, 3), sigma.reshape(depths.shape)

    rgb_c, sigma_c = query(z)
    z_f = ref_fine(z, ref_weights(z, sigma_c), fine)
    rgb_f, sigma_f = query(z_f)
    z_all, order = torch.sort(torch.cat([z, z_f], 1), 1)
    rgb_all = torch.cat([rgb_c, rgb_f], 1).gather(1, order[..., None].expand(-1, -1, 3))
    w = ref_weights(z_all, torch.cat([sigma_c, sigma_f], 1).gather(1, order))
    return (w[..., None] * rgb_all).sum(1), (w * z_all).sum(1)
