"""Convolutional feature extractors for the pose regressor.

Both take a normalised image batch (N, 3, H, W) and return a feature map (N, C, H', W');
the regressor pools it globally, so any input size works.

- :func:`vgg16_features`: VGG16 configuration "D" built by hand with the module indices of
  ``torchvision.models.vgg16().features`` (convs at 0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24,
  26, 28; ReLUs after each; max-pools at 4, 9, 16, 23, 30), so DFNet's ``encoder.<i>.*`` state
  dict keys load unchanged. 512 output channels, stride 32.
- :func:`mobile_features`: a MobileNet-v1-like stack of depthwise-separable blocks
  (3x3 depthwise + norm + ReLU6, 1x1 pointwise + norm + ReLU6) meant to be trained from scratch
  on the edge; ``width`` scales every channel count. ``round(1024 * width)`` output channels,
  stride 32. ``norm``: ``"batch"`` (BatchNorm) or ``"group"`` (GroupNorm, up to 8 groups).
  BatchNorm at the regressor's batch size (8) and its last feature maps (2 x 4 at 120 x 60)
  normalises over 64 values per channel: the network learns to depend on its batch-mates, and
  in eval mode (running statistics, unbiased variance) it computes another function (measured
  on 8 memorised images: 0.34 m in train mode, 17.6 m in eval mode; ``tests/test_regressor_overfit.py``).
  GroupNorm normalises each image on its own, so training and inference compute the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from torch import nn

NORMS = ("batch", "group")
_MAX_GROUPS = 8

_VGG16_CFG: tuple[int | str, ...] = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")

# (output channels at width 1, stride) of each depthwise-separable block after the stem.
_MOBILE_BLOCKS: tuple[tuple[int, int], ...] = (
    (64, 1), (128, 2), (128, 1), (256, 2), (256, 1), (512, 2),
    (512, 1), (512, 1), (512, 1), (1024, 2), (1024, 1),
)
_MOBILE_STEM = 32


def vgg16_features() -> nn.Sequential:
    """VGG16 conv features with torchvision's indices (31 modules, pool5 included)."""
    layers: list[nn.Module] = []
    channels = 3
    for item in _VGG16_CFG:
        if item == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
        else:
            layers += [nn.Conv2d(channels, int(item), kernel_size=3, padding=1), nn.ReLU(inplace=True)]
            channels = int(item)
    return nn.Sequential(*layers)


def _norm(channels: int, norm: str) -> nn.Module:
    return nn.BatchNorm2d(channels) if norm == "batch" else nn.GroupNorm(math.gcd(channels, _MAX_GROUPS), channels)


def _conv_norm(c_in: int, c_out: int, kernel: int, stride: int, norm: str, groups: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, groups=groups, bias=False),
        _norm(c_out, norm),
        nn.ReLU6(inplace=True),
    ]


def mobile_features(width: float = 1.0, norm: str = "batch") -> nn.Sequential:
    """MobileNet-like features; ``width`` > 0 multiplies every channel count (minimum 8);
    ``norm`` is ``"batch"`` or ``"group"``."""
    if not width > 0:
        raise ValueError(f"backbone width: expected a positive multiplier, got {width!r}")
    if norm not in NORMS:
        raise ValueError(f"backbone norm: expected one of {list(NORMS)}, got {norm!r}")
    scale = lambda c: max(8, round(c * width))  # noqa: E731
    layers = _conv_norm(3, scale(_MOBILE_STEM), 3, 2, norm)
    channels = scale(_MOBILE_STEM)
    for c_out, stride in _MOBILE_BLOCKS:
        layers += _conv_norm(channels, channels, 3, stride, norm, groups=channels)
        layers += _conv_norm(channels, scale(c_out), 1, 1, norm)
        channels = scale(c_out)
    return nn.Sequential(*layers)


BACKBONES: dict[str, Callable[[float, str], nn.Sequential]] = {
    "vgg16": lambda width, norm: vgg16_features(),
    "mobile": mobile_features,
}


def output_channels(features: nn.Sequential) -> int:
    """Channel count of the feature map that ``features`` produces (its last conv's outputs)."""
    convs = [m for m in features.modules() if isinstance(m, nn.Conv2d)]
    if not convs:
        raise ValueError("backbone has no Conv2d layer")
    return convs[-1].out_channels


def build_backbone(name: str, width: float = 1.0, norm: str = "batch") -> tuple[nn.Sequential, int]:
    """Backbone ``name`` (``"vgg16"`` or ``"mobile"``; ``width`` and ``norm`` apply to ``mobile``
    only) and its output channel count."""
    if name not in BACKBONES:
        raise ValueError(f"backbone: expected one of {sorted(BACKBONES)}, got {name!r}")
    if name == "vgg16" and width != 1.0:
        raise ValueError(f"backbone_width: vgg16 has a fixed width (1.0), got {width!r}")
    if name == "vgg16" and norm != "batch":
        raise ValueError(f"backbone_norm: vgg16 has no normalisation layers (use the default), got {norm!r}")
    features = BACKBONES[name](width, norm)
    return features, output_channels(features)
