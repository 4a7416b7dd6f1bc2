"""SITL fixtures: the seed-0 city, one torch thread, and the demo assets (or a skip)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from latitude_edge.sim.city import City
from sitl_flights import ASSETS


@pytest.fixture(scope="session")
def city() -> City:
    return City.generate(0, "default")


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture()
def demo_assets() -> Path:
    """The demo assets, or a skip saying why (they are built by the lead: training takes an hour)."""
    if not (ASSETS / "manifest").exists():
        pytest.skip(f"demo assets missing: {ASSETS / 'manifest'} does not exist yet (the lead builds the map pack, "
                    "regressor.onnx and latitude-edge.toml; remove this skip once they land)")
    return ASSETS

