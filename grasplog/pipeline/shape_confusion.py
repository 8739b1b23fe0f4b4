"""The shape classifier's confusion table, which ``classify.fused`` weighs a model against.

``counts[c][t][s]`` is how many validation objects of true subcategory ``t`` (rows, in
:data:`grasplog.types.SUBCATEGORIES` order) the shape classifier called ``s`` when it
classified one segmenter's masks, in context ``c``: ``alone`` (the mask touches no
other detection's) or ``crowded``. Smoothed and normalised per row it is the likelihood
``P(shape says s | truth t, context c)``; the fused classifier multiplies it with the
segmenter's own probabilities (naive Bayes: the two are read from different evidence,
the network's pixels and the mask's geometry). The context matters because an outline
is only as good as it is complete: a bottle half under another has notches and holes
that make the shape rules call it a mug 13 times in 100, an isolated one almost never.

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
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ModelError
from grasplog.models import read_fitted_json, shipped_fitted_for
from grasplog.types import SUBCATEGORIES, Subcategory

__all__ = [
    "CONTEXTS",
    "FORMAT",
    "ShapeConfusion",
    "count_pairs",
    "detection_contexts",
    "load_shape_confusion",
    "save_shape_confusion",
]

FORMAT: Final = "grasplog-shape-confusion"
FORMAT_VERSION: Final = 2
#: Where an object is: its mask touches no other detection's (``alone``) or it does.
CONTEXTS: Final[tuple[str, ...]] = ("alone", "crowded")
#: Masks closer than this (px) touch.
TOUCH_PX: Final = 3


@dataclass(frozen=True, slots=True)
class ShapeConfusion:
    """A loaded table: counts per context (truth rows × shape columns), name, sha256, provenance."""

    name: str
    counts: Mapping[str, tuple[tuple[int, ...], ...]]
    sha256: str
    provenance: Mapping[str, Any]

    def likelihood(self, smoothing: float, context: str) -> npt.NDArray[np.float64]:
        """``P(shape = s | truth = t, context)`` (7×7, rows sum to 1), ``smoothing`` added to every cell."""
        counts = np.asarray(self.counts[context], dtype=np.float64) + smoothing
        return np.asarray(counts / counts.sum(axis=1, keepdims=True), dtype=np.float64)

    @property
    def objects(self) -> int:
        """Objects counted."""
        return int(sum(np.asarray(table).sum() for table in self.counts.values()))


Table = tuple[tuple[int, ...], ...]


def count_pairs(
    triples: Iterable[tuple[str, Subcategory, Subcategory]],
) -> dict[str, Table]:
    """The counts tables of ``(context, truth, shape class)`` triples."""
    index = {sub: i for i, sub in enumerate(SUBCATEGORIES)}
    n = len(SUBCATEGORIES)
    counts = {c: np.zeros((n, n), dtype=np.int64) for c in CONTEXTS}
    for context, truth, shape in triples:
        counts[context][index[truth], index[shape]] += 1
    return {c: tuple(tuple(int(v) for v in row) for row in table) for c, table in counts.items()}


def detection_contexts(
    masks: Sequence[npt.NDArray[np.bool_]], boxes: Sequence[tuple[int, int, int, int]]
) -> list[str]:
    """``alone`` or ``crowded`` for each mask: whether it comes within TOUCH_PX of another."""
    kernel = np.ones((2 * TOUCH_PX + 1,) * 2, np.uint8)
    crowded = [False] * len(masks)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        # mask i grown by TOUCH_PX inside its box grown as much (once, when a box comes near)
        gx0, gy0 = max(0, x0 - TOUCH_PX), max(0, y0 - TOUCH_PX)
        gx1, gy1 = x1 + TOUCH_PX, y1 + TOUCH_PX
        grown: npt.NDArray[np.bool_] | None = None
        for j in range(i + 1, len(masks)):
            if crowded[i] and crowded[j]:
                continue
            a0, b0, a1, b1 = boxes[j]
            if a0 >= gx1 or a1 <= gx0 or b0 >= gy1 or b1 <= gy0:
                continue
            if grown is None:
                grown = cv2.dilate(masks[i][gy0:gy1, gx0:gx1].astype(np.uint8), kernel).astype(bool)
            if np.any(grown & masks[j][gy0:gy1, gx0:gx1]):
                crowded[i] = crowded[j] = True
    return ["crowded" if c else "alone" for c in crowded]


def save_shape_confusion(path: Path, counts: Mapping[str, Table], provenance: Mapping[str, Any]) -> str:
    """Write a table; returns the file's sha256."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "subcategories": list(SUBCATEGORIES),
        "rows": "truth",
        "columns": "shape classifier",
        "contexts": list(CONTEXTS),
        "counts": {c: f"@COUNTS-{c}@" for c in CONTEXTS},
        "provenance": dict(provenance),
    }
    text = json.dumps(payload, indent=1, sort_keys=True)
    for c in CONTEXTS:
        # one row per line: the table reads as a table
        rows = ",\n   ".join(json.dumps(list(row)) for row in counts[c])
        text = text.replace(f'"@COUNTS-{c}@"', f"[\n   {rows}\n  ]")
    data = (text + "\n").encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def shipped_table_for(segmenter_sha256: str, heap_sha256: str | None = None) -> str | None:
    """The name of the shipped table fitted on the segmenter weights with this sha256 (and,
    with ``heap_sha256``, the heap pass's weights; without it, a table fitted without a
    heap pass), or None."""
    return shipped_fitted_for(
        "shape-confusion-", lambda name: load_shape_confusion(name).provenance, segmenter_sha256, heap_sha256
    )


def load_shape_confusion(name_or_path: str) -> ShapeConfusion:
    """A shipped table by name (``grasplog/models/NAME.json``) or a table file."""
    path, data, payload = read_fitted_json(
        name_or_path,
        prefix="",
        key="classify.confusion",
        noun="shape-confusion table",
        kind="table",
        fmt=FORMAT,
        fix="fit one with `grasplog train fusion -o table.json`",
    )
    if payload.get("format_version") != FORMAT_VERSION or payload.get("subcategories") != list(SUBCATEGORIES):
        msg = f"{path} was written for other subcategories or by another grasplog version (format {payload.get('format_version')}, expected {FORMAT_VERSION}); refit it with `grasplog train fusion`"
        raise ModelError(msg)
    counts = payload.get("counts")
    n = len(SUBCATEGORIES)
    if not isinstance(counts, dict) or sorted(counts) != sorted(CONTEXTS):
        msg = f"{path}: counts must hold one table per context ({', '.join(CONTEXTS)}); refit it with `grasplog train fusion`"
        raise ModelError(msg)
    for table in counts.values():
        if (
            not isinstance(table, list)
            or len(table) != n
            or any(not isinstance(row, list) or len(row) != n for row in table)
            or any(not isinstance(c, int) or c < 0 for row in table for c in row)
        ):
            msg = f"{path}: counts must be {n}×{n} tables of non-negative integers; refit it with `grasplog train fusion`"
            raise ModelError(msg)
    return ShapeConfusion(
        name=path.stem,
        counts={c: tuple(tuple(row) for row in counts[c]) for c in CONTEXTS},
        sha256=hashlib.sha256(data).hexdigest(),
        provenance=payload.get("provenance", {}),
    )
