"""Which rays train which cell: upstream ``create_cluster_masks.py`` (upstream.md §2.7).

Sample points uniformly between each ray's (altitude-clipped) near and far bounds, compute at
every point the ratio of the distance to a cell's centroid over the distance to the nearest
centroid, and take its minimum along the ray; the ray belongs to every cell whose minimum ratio
is at most ``boundary_margin``. Distances follow the routing rule (altitude ignored only with
``cluster_2d``), so training masks and rendering agree.
"""

from __future__ import annotations

import torch

from latitude_edge.nerf.config import CellLayout, SamplingConfig
from latitude_edge.nerf.sampling import ray_bounds

#: Rays per chunk (keeps the (rays x samples x cells) distance tensor near 64 MB).
_CHUNK = 1 << 13


def assign_rays(origins: torch.Tensor, dirs: torch.Tensor, sampling: SamplingConfig, layout: CellLayout,
                samples: int = 256) -> torch.Tensor:
    """(R, C) bool: ray r trains cell c. ``origins``/``dirs`` (R, 3) normalised DRB, unit dirs.

    Upstream uses 1000 samples per ray; ``samples`` trades exactness at cell borders for time.
    """
    centroids = torch.as_tensor(layout.centroids, dtype=torch.float32)
    start = 1 if layout.cluster_2d else 0
    t = torch.linspace(0, 1, samples)
    out = []
    for s in range(0, origins.shape[0], _CHUNK):
        o, d = origins[s:s + _CHUNK].float(), dirs[s:s + _CHUNK].float()
        near, far = ray_bounds(o, d, sampling)
        depth = near[:, None] + (far - near)[:, None] * t[None, :]
        pts = o[:, None, :] + d[:, None, :] * depth[..., None]
        dist = torch.cdist(pts[..., start:3].reshape(-1, 3 - start), centroids[:, start:]).reshape(pts.shape[0], samples, -1)
        ratio = dist / dist.min(-1, keepdim=True).values.clamp_min(1e-8)
        out.append(ratio.min(1).values <= layout.boundary_margin)
    return torch.cat(out)
