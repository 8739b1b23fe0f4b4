"""Fixtures of the replay tests: the replaytest stages and a recorded session."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from replay_helpers import register_stages, replaytest_config, write_session


@pytest.fixture
def replaytest_stages() -> Iterator[None]:
    yield from register_stages()


@pytest.fixture
def session(tmp_path: Path, replaytest_stages: None) -> Path:
    """A six-frame session recorded with the replaytest stages (outputs on every frame)."""
    return write_session(tmp_path / "session.mcap", replaytest_config())
