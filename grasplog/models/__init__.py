"""Weights and fitted tables shipped with grasplog (data, and how to find it; see
MODELS.md and models.json)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from grasplog.errors import ModelError

__all__ = ["read_fitted_json", "shipped_fitted_for", "shipped_json_path"]


def shipped_json_path(name: str) -> Path | None:
    """``grasplog/models/<name>.json`` when shipped, else None."""
    candidate = resources.files(__name__).joinpath(f"{name}.json")
    return Path(str(candidate)) if candidate.is_file() else None


def shipped_fitted_for(
    prefix: str,
    provenance: Callable[[str], Mapping[str, Any]],
    segmenter_sha256: str,
    heap_sha256: str | None,
    accept: Callable[[Mapping[str, Any]], bool] | None = None,
) -> str | None:
    """The first shipped ``<prefix>*.json`` (by name) whose ``provenance(name)`` records
    these segmenter and heap weights (``heap_sha256`` None: fitted without a heap pass)
    and that ``accept`` accepts (when given), or None."""
    names = sorted(
        entry.name[: -len(".json")]
        for entry in resources.files(__name__).iterdir()
        if entry.name.startswith(prefix) and entry.name.endswith(".json")
    )
    for name in names:
        fitted = provenance(name)
        if (fitted.get("segmenter_sha256"), fitted.get("heap_sha256")) == (
            segmenter_sha256,
            heap_sha256,
        ) and (accept is None or accept(fitted)):
            return name
    return None


def read_fitted_json(
    name_or_path: str,
    *,
    prefix: str,
    key: str,
    noun: str,
    kind: str,
    fmt: str,
    fix: str,
    version: int | None = None,
) -> tuple[Path, bytes, dict[str, Any]]:
    """(path, bytes, payload) of a fitted JSON file: a shipped one by name (``<prefix>...``,
    without a ``/``) or a file, checked to be JSON of format ``fmt`` (and, when given, of
    ``format_version`` ``version``). ``key`` (the config key naming it), ``noun`` (what it
    is) and ``fix`` (how to make one) go in the errors."""
    path = (
        shipped_json_path(name_or_path)
        if "/" not in name_or_path and name_or_path.startswith(prefix)
        else None
    )
    if path is None:
        path = Path(name_or_path).expanduser()
    if not path.is_file():
        msg = f"{key} {name_or_path!r} is neither a shipped {kind} (grasplog/models/{prefix}*.json) nor a file; {fix}"
        raise ModelError(msg)
    data = path.read_bytes()
    try:
        payload = json.loads(data)
    except json.JSONDecodeError as err:
        msg = f"{path} is not a {noun} (invalid JSON: {err}); {fix}"
        raise ModelError(msg) from err
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        msg = f"{path} is not a {noun} (expected format {fmt!r}); {fix}"
        raise ModelError(msg)
    if version is not None and payload.get("format_version") != version:
        msg = f"{path} was written by another grasplog version (format {payload.get('format_version')}, expected {version}); {fix}"
        raise ModelError(msg)
    return path, data, payload


def write_fitted_json(path: Path, payload: Mapping[str, Any]) -> str:
    """Write a fitted model's ``payload`` as sorted, indented JSON (the same payload, the
    same bytes); returns the file's sha256."""
    data = (json.dumps(payload, indent=1, sort_keys=True) + "\n").encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()
