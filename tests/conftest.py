"""Shared fixtures: small synthetic datasets rendered once per test session."""

from __future__ import annotations

import io
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_survey(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The seed-0 ``small`` survey (train + val, with depth and lighting), rendered once."""
    from latitude_export.commands.synth import synthesise

    out = tmp_path_factory.mktemp("survey") / "seed0-small"
    synthesise(0, "small", out, supersample=1, progress=io.StringIO())
    return out
