"""Shared fixtures: a tiny session of every catalogue topic (helpers in session_samples)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings
from session_samples import write_tiny_session

os.environ.setdefault("RERUN_ANALYTICS", "0")

# The suite must give the same verdict on every run: hypothesis draws the same examples
# each time (explore new ones locally with --hypothesis-profile=explore).
settings.register_profile("repeatable", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile("repeatable")


@pytest.fixture
def tiny_session(tmp_path: Path) -> Path:
    """A complete session: 5 frames of every topic, calibration, pipeline, a URDF."""
    return write_tiny_session(tmp_path / "tiny.mcap")


@pytest.fixture
def session_factory(tmp_path: Path) -> Callable[..., Path]:
    """``factory(name, frames=5, seed=0, **SessionWriter args)`` → path of a new tiny session."""

    def make(name: str = "s.mcap", **kwargs: Any) -> Path:
        return write_tiny_session(tmp_path / name, **kwargs)

    return make
