"""Weights and fitted tables shipped with grasplog (data, and how to find it; see
MODELS.md and models.json)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["shipped_fitted_for", "shipped_json_path"]


def shipped_json_path(name: str) -> Path | None:
    """``grasplog/models/<name>.json`` when shipped, else None."""
    candidate = resources.files(__name__).joinpath(f"{name}.json")
    return Path(str(candidate)) if candidate.is_file() else None


def shipped_fitted_for(
    prefix: str,
    provenance: Callable[[str], Mapping[str, Any]],
    segmenter_sha256: str,
    heap_sha256: str | None,
) -> str | None:
    """The first shipped ``<prefix>*.json`` (by name) whose ``provenance(name)`` records
    these segmenter and heap weights (``heap_sha256`` None: fitted without a heap pass),
    or None."""
    names = sorted(
        entry.name[: -len(".json")]
        for entry in resources.files(__name__).iterdir()
        if entry.name.startswith(prefix) and entry.name.endswith(".json")
    )
    for name in names:
        fitted = provenance(name)
        if (fitted.get("segmenter_sha256"), fitted.get("heap_sha256")) == (segmenter_sha256, heap_sha256):
            return name
    return None
