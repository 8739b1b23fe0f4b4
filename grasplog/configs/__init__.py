"""Partial pipeline configs shipped with grasplog, which ``--config NAME`` takes by name
(``grasplog/configs/NAME.toml``; a file of that name in the working directory wins).

Kept apart from :mod:`grasplog.pipeline.config` so that the command line can list them
without importing the pipeline."""

from __future__ import annotations

from pathlib import Path
from typing import Final

__all__ = ["SHIPPED_CONFIGS_DIR", "shipped_configs"]

#: Where the shipped partial configs are.
SHIPPED_CONFIGS_DIR: Final = Path(__file__).resolve().parent


def shipped_configs() -> list[str]:
    """The names of the shipped partial configs (``grasplog/configs/NAME.toml``)."""
    return sorted(p.stem for p in SHIPPED_CONFIGS_DIR.glob("*.toml"))
