"""Shared fixtures: a tiny session of every catalogue topic (helpers in session_samples)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from session_samples import write_tiny_session

os.environ.setdefault("RERUN_ANALYTICS", "0")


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
