"""Import of an upstream LATITUDE/DFNet pose-regressor checkpoint (``docs/upstream.md`` §5, §9.14).

Upstream saves ``torch.save(model.state_dict())`` of DFNet: ``encoder.*`` (torchvision VGG16
features, indices 0-30), ``fc_pose`` Linear(512 -> 12) after a global average pool, and the
unused hypercolumn ``adaptation_layers.adapt_layer_{0,1,2}`` (taps conv1_2, conv3_3, conv5_3:
Conv1x1(C -> 64), ReLU, Conv5x5(64 -> 128), BatchNorm). Input: RGB in [0, 1], ImageNet
normalisation inside. Output: the row-major 3x4 ``[R | t]`` c2w (camera right, up, back) in
the DRB world, ``t`` in **metres relative to** ``origin_drb`` (``coordinates.pt``).

:class:`DFNetPrior` converts that output to the prior contract (:mod:`latitude_edge.prior`):
``position = t + origin_drb`` (metric DRB) and the unit quaternion (w >= 0) of the rotation
closest to the raw 3x3 block ``M`` in the Frobenius norm with det +1, i.e. the SVD projection
with the determinant fix ``U diag(1, 1, det(U V^T)) V^T`` (upstream takes ``U V^T`` without the
check, which is a reflection when det(U V^T) = -1). ONNX has no SVD, so the graph computes the
same rotation as a quaternion: ``tr(R(q)^T M) = q^T K(M) q`` for unit ``q`` with the symmetric
4x4 ``K`` of :func:`procrustes_matrix` (Bar-Itzhack 2000, Horn 1987), so the maximiser is the
eigenvector of K's largest eigenvalue, found by repeated squaring of ``K + c I`` (``c`` >= the
spectral radius makes it positive semi-definite) with renormalisation; 20 squarings raise the
eigenvalue ratio to the power 2^20. Ties (a degenerate ``M``) have no unique answer anyway.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from latitude_edge.dataset.metadata import parse_coordinates
from latitude_edge.dataset.torch_files import load_pt
from latitude_edge.frames import Normalisation
from latitude_edge.geometry import quat_normalize

from .backbones import vgg16_features
from .network import IMAGENET_MEAN, IMAGENET_STD

#: Channel counts of DFNet's hypercolumn taps (VGG16 indices 2, 14, 28).
ADAPTATION_CHANNELS = (64, 256, 512)
ADAPTATION_PREFIX = "adaptation_layers."
SQUARINGS = 20


class _AdaptationLayers(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        for i, c in enumerate(ADAPTATION_CHANNELS):
            self.add_module(f"adapt_layer_{i}", nn.Sequential(
                nn.Conv2d(c, 64, 1), nn.ReLU(), nn.Conv2d(64, 128, 5, padding=2), nn.BatchNorm2d(128)))


class DFNetLayout(nn.Module):
    """DFNet with upstream parameter names; ``forward`` gives the raw (N, 12) row-major 3x4 pose.

    ``adaptation_layers=True`` adds the (unused) hypercolumn layers, as in upstream files.
    """

    def __init__(self, adaptation_layers: bool = False) -> None:
        super().__init__()
        self.encoder = vgg16_features()
        if adaptation_layers:
            self.adaptation_layers = _AdaptationLayers()
        self.fc_pose = nn.Linear(512, 12)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """float32 (N, 3, H, W) RGB in [0, 1] -> (N, 12)."""
        features = self.encoder((image - self.mean) / self.std)
        return self.fc_pose(features.mean(dim=(2, 3)))


def procrustes_matrix(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) ``M`` -> symmetric (..., 4, 4) ``K`` with ``tr(R(q)^T M) = q^T K q`` for unit
    ``q = (w, x, y, z)``."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    rows = [
        [m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01],
        [m21 - m12, m00 - m11 - m22, m01 + m10, m02 + m20],
        [m02 - m20, m01 + m10, -m00 + m11 - m22, m12 + m21],
        [m10 - m01, m02 + m20, m12 + m21, -m00 - m11 + m22],
    ]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def closest_rotation_quaternion(m: torch.Tensor, squarings: int = SQUARINGS) -> torch.Tensor:
    """Unit quaternion (N, 4), ``w >= 0``, of the rotation nearest to each (N, 3, 3) ``M``
    (Frobenius norm, det +1; see the module docstring). Export-friendly (matmuls, argmax)."""
    k = procrustes_matrix(m)
    shift = torch.linalg.matrix_norm(k)[:, None, None] + 1e-12
    a = k + shift * torch.eye(4, dtype=m.dtype, device=m.device)
    for _ in range(squarings):
        a = a @ a
        a = a / torch.linalg.matrix_norm(a)[:, None, None].clamp_min(1e-30)
    # a ~ v v^T now: its column with the largest diagonal entry is the best-conditioned copy of v.
    column = torch.diagonal(a, dim1=-2, dim2=-1).argmax(-1)
    v = torch.gather(a, 2, column[:, None, None].expand(-1, 4, 1))[..., 0]
    return quat_normalize(v)


class DFNetPrior(nn.Module):
    """DFNet weights behind the prior contract: image -> (position (N, 3) metric DRB metres,
    quaternion (N, 4) unit ``(w, x, y, z)`` c2w)."""

    def __init__(self, network: DFNetLayout, origin_drb: torch.Tensor) -> None:
        super().__init__()
        self.network = network
        self.register_buffer("origin_drb", torch.as_tensor(origin_drb, dtype=torch.float32).reshape(3))

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """See the class docstring."""
        return raw_pose_to_contract(self.network(image), self.origin_drb)


def raw_pose_to_contract(raw: torch.Tensor, origin_drb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """DFNet output (N, 12) (row-major 3x4, t metres relative to ``origin_drb`` (3,)) ->
    (metric DRB position (N, 3), unit quaternion (N, 4) of the projected rotation)."""
    pose = raw.reshape(-1, 3, 4)
    return pose[:, :, 3] + origin_drb, closest_rotation_quaternion(pose[:, :, :3])


def _expected_shapes() -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):
        layout = DFNetLayout(adaptation_layers=True)
    return {k: tuple(v.shape) for k, v in layout.state_dict().items()}


def load_dfnet_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a DFNet ``state_dict`` file (``torch.load(weights_only=True)``), strip a DDP
    ``module.`` prefix, check every key and shape, drop ``adaptation_layers.*``; errors name
    the file and the key."""
    where = str(path)
    state = load_pt(Path(path), where)
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{where}: expected a plain DFNet state dict (name -> tensor), got {type(state).__name__}")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    expected = _expected_shapes()
    unknown = sorted(set(state) - set(expected))
    if unknown:
        raise ValueError(f"{where}: unexpected key(s) {unknown[:5]} for a DFNet state dict (encoder.*, fc_pose.*, adaptation_layers.*)")
    for k, v in state.items():
        if tuple(v.shape) != expected[k]:
            raise ValueError(f"{where}: key {k!r}: expected shape {list(expected[k])}, got {list(v.shape)}")
    missing = sorted(k for k in expected if k not in state and not k.startswith(ADAPTATION_PREFIX))
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing[:5]} of the DFNet state dict")
    return {k: v.float() for k, v in state.items() if not k.startswith(ADAPTATION_PREFIX)}


def load_coordinates(path: str | Path) -> Normalisation:
    """Upstream ``coordinates.pt`` -> :class:`~latitude_edge.frames.Normalisation`."""
    return parse_coordinates(load_pt(Path(path), str(path)), str(path))


def dfnet_prior(checkpoint: str | Path, coordinates: str | Path) -> DFNetPrior:
    """The contract model of a DFNet checkpoint and its dataset's ``coordinates.pt`` (eval mode)."""
    network = DFNetLayout()
    network.load_state_dict(load_dfnet_state_dict(checkpoint))
    return DFNetPrior(network, torch.as_tensor(load_coordinates(coordinates).origin_drb)).eval()
