"""A tiny seeded pose regressor (16 x 32 input), its ONNX export, and a one-thread torch fixture,
for the regressor/prior tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from latitude_edge.prior import PriorContract
from latitude_export.regressor.network import PoseRegressor, RegressorConfig
from latitude_export.regressor.onnx_export import export_prior

TINY_CONFIG = RegressorConfig.edge(input_height=16, input_width=32, backbone_width=0.125, fc_dims=(16, 16, 8),
                                   position_origin_m=(-40.0, 5.0, -5.0), position_scale_m=100.0)


def tiny_regressor(seed: int = 0) -> PoseRegressor:
    """Random weights (seeded), eval mode; BN statistics perturbed so they matter."""
    torch.manual_seed(seed)
    model = PoseRegressor(TINY_CONFIG)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    return model.eval()


def tiny_contract() -> PriorContract:
    """The contract of :func:`tiny_regressor`."""
    c = TINY_CONFIG
    return PriorContract(c.input_height, c.input_width, c.mean, c.std, "tiny test regressor")


def export_tiny(path: Path, seed: int = 0) -> tuple[PoseRegressor, Path]:
    """Export :func:`tiny_regressor` to ``path``; returns the model and the path."""
    model = tiny_regressor(seed)
    return model, export_prior(model, path, tiny_contract())


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Run a test with one torch thread (two on a busy 2-core machine are many times slower)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
