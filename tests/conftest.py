"""Shared fixtures: small synthetic datasets rendered once per test session, and the logger put back after each test."""

from __future__ import annotations

import io
import logging
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _restore_logger():
    """``configure_logging`` (the eventlog tests, an in-process ``serve``) changes the process-wide
    ``latitude_edge`` logger, binding it to this test's captured stderr: put it back, so that a later
    test's threads do not log into a closed stream."""
    logger = logging.getLogger("latitude_edge")
    saved = (list(logger.handlers), logger.level, logger.propagate)
    yield
    logger.handlers[:], logger.level, logger.propagate = saved


@pytest.fixture(scope="session")
def small_survey(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The seed-0 ``small`` survey (train + val, with depth and lighting), rendered once."""
    from latitude_export.commands.synth import synthesise

    out = tmp_path_factory.mktemp("survey") / "seed0-small"
    synthesise(0, "small", out, supersample=1, progress=io.StringIO())
    return out
