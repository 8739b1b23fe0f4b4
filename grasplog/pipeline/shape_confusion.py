"""The shape classifier's confusion table, which ``classify.fused`` weighs a model against.

``counts[t][s]`` is how many validation objects of true subcategory ``t`` (rows, in
:data:`grasplog.types.SUBCATEGORIES` order) the shape classifier called ``s`` when it
classified one segmenter's masks. Smoothed and normalised per row it is the likelihood
``P(shape says s | truth t)``; the fused classifier multiplies it with the segmenter's
own probabilities (naive Bayes: the two are read from different evidence, the network's
pixels and the mask's geometry).

A table is a JSON file (``grasplog train fusion`` writes one) that keeps its provenance:
the segmenter's weights and sha256, the scenes, the shape classifier's parameters and
the command line. Shipped tables live in ``grasplog/models/`` beside the weights they
were fitted for. No torch here: the table is plain numbers.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from grasplog.errors import ModelError
from grasplog.types import SUBCATEGORIES, Subcategory

__all__ = [
    "FORMAT",
    "ShapeConfusion",
    "count_pairs",
    "load_shape_confusion",
    "save_shape_confusion",
]

FORMAT: Final = "grasplog-shape-confusion"
FORMAT_VERSION: Final = 1


@dataclass(frozen=True, slots=True)
class ShapeConfusion:
    """A loaded table: counts (truth rows × shape columns), its name, sha256 and provenance."""

    name: str
    counts: tuple[tuple[int, ...], ...]
    sha256: str
    provenance: Mapping[str, Any]

    def likelihood(self, smoothing: float) -> npt.NDArray[np.float64]:
        """``P(shape = s | truth = t)`` (7×7, rows sum to 1), ``smoothing`` added to every cell."""
        counts = np.asarray(self.counts, dtype=np.float64) + smoothing
        return np.asarray(counts / counts.sum(axis=1, keepdims=True), dtype=np.float64)

    @property
    def objects(self) -> int:
        """Objects counted."""
        return int(np.asarray(self.counts).sum())


def count_pairs(pairs: Iterable[tuple[Subcategory, Subcategory]]) -> tuple[tuple[int, ...], ...]:
    """The counts table of ``(truth, shape class)`` pairs."""
    index = {sub: i for i, sub in enumerate(SUBCATEGORIES)}
    counts = np.zeros((len(SUBCATEGORIES), len(SUBCATEGORIES)), dtype=np.int64)
    for truth, shape in pairs:
        counts[index[truth], index[shape]] += 1
    return tuple(tuple(int(c) for c in row) for row in counts)


def save_shape_confusion(path: Path, counts: Sequence[Sequence[int]], provenance: Mapping[str, Any]) -> str:
    """Write a table; returns the file's sha256."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "subcategories": list(SUBCATEGORIES),
        "rows": "truth",
        "columns": "shape classifier",
        "counts": "@COUNTS@",
        "provenance": dict(provenance),
    }
    # one row per line: the table reads as a table
    rows = ",\n  ".join(json.dumps(list(row)) for row in counts)
    text = json.dumps(payload, indent=1, sort_keys=True).replace('"@COUNTS@"', f"[\n  {rows}\n ]")
    data = (text + "\n").encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def _shipped_path(name: str) -> Path | None:
    candidate = resources.files("grasplog.models").joinpath(f"{name}.json")
    return Path(str(candidate)) if candidate.is_file() else None


def load_shape_confusion(name_or_path: str) -> ShapeConfusion:
    """A shipped table by name (``grasplog/models/NAME.json``) or a table file."""
    path = _shipped_path(name_or_path) if "/" not in name_or_path else None
    if path is None:
        path = Path(name_or_path).expanduser()
    if not path.is_file():
        msg = f"classify.confusion {name_or_path!r} is neither a shipped table (grasplog/models/*.json) nor a file; fit one with `grasplog train fusion -o table.json`"
        raise ModelError(msg)
    data = path.read_bytes()
    try:
        payload = json.loads(data)
    except json.JSONDecodeError as err:
        msg = f"{path} is not a shape-confusion table (invalid JSON: {err}); fit one with `grasplog train fusion`"
        raise ModelError(msg) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        msg = f"{path} is not a shape-confusion table (expected format {FORMAT!r}); fit one with `grasplog train fusion`"
        raise ModelError(msg)
    if payload.get("format_version") != FORMAT_VERSION or payload.get("subcategories") != list(SUBCATEGORIES):
        msg = f"{path} was written for other subcategories or by another grasplog version (format {payload.get('format_version')}, expected {FORMAT_VERSION}); refit it with `grasplog train fusion`"
        raise ModelError(msg)
    counts = payload.get("counts")
    n = len(SUBCATEGORIES)
    if (
        not isinstance(counts, list)
        or len(counts) != n
        or any(not isinstance(row, list) or len(row) != n for row in counts)
        or any(not isinstance(c, int) or c < 0 for row in counts for c in row)
    ):
        msg = f"{path}: counts must be a {n}×{n} table of non-negative integers; refit it with `grasplog train fusion`"
        raise ModelError(msg)
    return ShapeConfusion(
        name=path.stem,
        counts=tuple(tuple(row) for row in counts),
        sha256=hashlib.sha256(data).hexdigest(),
        provenance=payload.get("provenance", {}),
    )
