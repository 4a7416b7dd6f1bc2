"""The pose regressor network (paper section IV-B) and its JSON-serialisable configuration.

``PoseRegressor(image) -> (position, quaternion)``:

- ``image``: float32 (N, 3, H, W) RGB in [0, 1]; ``(image - mean) / std`` happens inside.
- backbone (:mod:`.backbones`) -> pooling -> 4 fully connected layers
  (``F -> fc_dims[0] -> fc_dims[1] -> fc_dims[2] -> 7``, ReLU between) -> ``(h_p, h_q)``.
  Pooling (``head``): ``"gap"`` averages the (N, C, H', W') feature map over the image
  (``F = C``; where things are in the view is lost), ``"flatten"`` keeps the whole map
  (``F = C * H' * W'``, e.g. 512 x 2 x 4 at 120 x 60 input; fixed input size).
- ``position`` (N, 3): **metric DRB metres**, ``position_origin_m + position_scale_m * h_p``.
  The head thus regresses a normalised position (``position_origin_m`` / ``position_scale_m``
  are the dataset's ``origin_drb`` / ``pose_scale_factor``: outputs of order 1), while the
  network's output and the loss (:mod:`.loss`) are in metres, so the paper's gamma (250, which
  weighs a unit-quaternion chord distance against metres) keeps its meaning.
- ``quaternion`` (N, 4): ``h_q`` normalised to unit length with ``w >= 0``, ``(w, x, y, z)`` of
  the camera-to-world rotation (camera axes x right, y up, z back).

This output is already the onboard ONNX contract (:mod:`latitude_edge.prior`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

from latitude_edge.geometry import quat_normalize

from .backbones import build_backbone

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
HEADS = ("gap", "flatten")


@dataclass(frozen=True)
class RegressorConfig:
    """Architecture (backbone, its width and normalisation layers, ``head`` pooling), input size
    (pixels), input normalisation and position scaling (metres)."""

    backbone: str = "mobile"
    backbone_width: float = 0.5
    input_height: int = 240
    input_width: int = 480
    fc_dims: tuple[int, int, int] = (1024, 512, 256)
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    position_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_scale_m: float = 1.0
    head: str = "gap"
    backbone_norm: str = "batch"

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"regressor.head: expected one of {list(HEADS)}, got {self.head!r}")
        for name in ("input_height", "input_width"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"regressor.{name}: expected a positive integer, got {v!r}")
        for name, n in (("fc_dims", 3), ("mean", 3), ("std", 3), ("position_origin_m", 3)):
            v = tuple(getattr(self, name))
            if len(v) != n:
                raise ValueError(f"regressor.{name}: expected {n} values, got {list(v)}")
            object.__setattr__(self, name, v)
        if any(int(d) < 1 for d in self.fc_dims) or any(s <= 0 for s in self.std) or not self.position_scale_m > 0:
            raise ValueError("regressor: fc_dims, std and position_scale_m must be positive")

    @classmethod
    def paper(cls, **overrides: Any) -> "RegressorConfig":
        """The paper's network: VGG16 features, 480 x 240 input, ImageNet normalisation."""
        return cls(**{"backbone": "vgg16", "backbone_width": 1.0, **overrides})

    @classmethod
    def edge(cls, **overrides: Any) -> "RegressorConfig":
        """The light edge network: MobileNet-like at width 0.5 (512 channels) with GroupNorm
        (batch-independent, see :mod:`.backbones`), 480 x 240."""
        return cls(**{"backbone": "mobile", "backbone_width": 0.5, "fc_dims": (512, 256, 128), "backbone_norm": "group",
                      **overrides})

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "regressor") -> "RegressorConfig":
        """Inverse of :meth:`to_dict`; errors name ``where`` and the key. ``head`` and
        ``backbone_norm`` may be absent (documents written before they existed: the defaults)."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"{where}: unknown key(s) {sorted(set(d) - known)}")
        missing = sorted(known - set(d) - {"head", "backbone_norm"})
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


class PoseRegressor(nn.Module):
    """Image (N, 3, H, W) in [0, 1] -> metric DRB position (N, 3) and unit quaternion (N, 4)."""

    def __init__(self, config: RegressorConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone, channels = build_backbone(config.backbone, config.backbone_width, config.backbone_norm)
        dims = (channels * self._feature_cells(), *config.fc_dims)
        layers: list[nn.Module] = []
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(d_in, d_out), nn.ReLU(inplace=True)]
        self.head = nn.Sequential(*layers, nn.Linear(dims[-1], 7))
        self.register_buffer("mean", torch.tensor(config.mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(config.std, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("position_origin", torch.tensor(config.position_origin_m, dtype=torch.float32))
        self.position_scale = float(config.position_scale_m)

    @torch.no_grad()
    def _feature_cells(self) -> int:
        """``H' * W'`` of the backbone's feature map at the input size for ``"flatten"``, else 1."""
        if self.config.head == "gap":
            return 1
        self.backbone.eval()  # a probe forward must not touch the BatchNorm statistics
        shape = self.backbone(torch.zeros(1, 3, self.config.input_height, self.config.input_width)).shape
        self.backbone.train()
        return int(shape[2] * shape[3])

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """See the module docstring; returns ``(position_m, quaternion_wxyz)``."""
        features = self.backbone((image - self.mean) / self.std)
        pooled = features.mean(dim=(2, 3)) if self.config.head == "gap" else features.flatten(1)
        out = self.head(pooled)
        position = self.position_origin + self.position_scale * out[:, :3]
        return position, quat_normalize(out[:, 3:])

    @torch.no_grad()
    def init_output(self, position_m: torch.Tensor, quaternion: torch.Tensor) -> None:
        """Start from a given pose: set the last layer's bias so that a zero feature vector maps
        to ``position_m`` (3,) metres and ``quaternion`` (4,) (e.g. the training-set mean pose)."""
        last = self.head[-1]
        last.bias[:3] = (position_m.to(last.bias) - self.position_origin) / self.position_scale
        last.bias[3:] = quaternion.to(last.bias) / quaternion.norm()
