"""The heap pass's class model: the subcategory of each of its instances, from its mask.

The heap network's subcategory head tells screws from hex keys poorly: on 40 validation
tools scenes with heap-v4 it calls a third of the screws it segments whole ``long``
(the hex keys' subcategory), and the fused classifier, which weighs it against the shape
classifier, then calls a quarter of the hex keys ``round_grasp`` (the screws'). The two
differ in shape (a straight shaft with a head, an L of one width) and in how the network
saw them, which :func:`class_features` holds: the mask-quality features
(:func:`~grasplog.pipeline.learned.quality.instance_features`: area per predicted
kind, solidity, extent, elongation, pieces, holes, the network's score and top
probabilities) and the log of each subcategory probability of the network.

:class:`HeapClasses` is a small network over them (one hidden layer, a softmax over the
subcategories; :func:`~grasplog.pipeline.learned.mlp.fit_softmax_mlp`), fitted by
``grasplog train classes`` on the heap pass's whole instances (mask IoU >= 0.5 with an
object) of scenes the benchmarks never evaluate on, the matched object's subcategory
the target. Its probabilities replace the network's: the fused classifier weighs them
against the shape classifier's call as it weighed the network's. A model is a JSON file
with its provenance: the segmenter and heap weights it was fitted for and the command.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import numpy.typing as npt

from grasplog.errors import ModelError
from grasplog.models import read_fitted_json, shipped_fitted_for, write_fitted_json
from grasplog.pipeline.learned.mlp import read_layers, softmax, softmax_forward
from grasplog.pipeline.learned.quality import feature_names

if TYPE_CHECKING:
    from grasplog.pipeline.learned.inference import RawInstance

__all__ = [
    "AUTO_CLASSES",
    "FORMAT",
    "HeapClasses",
    "class_feature_names",
    "class_features",
    "load_heap_classes",
    "save_heap_classes",
    "shipped_classes_for",
]

FORMAT: Final = "grasplog-heap-classes"
FORMAT_VERSION: Final = 1
#: ``segment.heap_classes`` value that picks the shipped model fitted for the weights in use.
AUTO_CLASSES: Final = "auto"
#: Shipped models are ``grasplog/models/<PREFIX><name>.json``.
SHIPPED_PREFIX: Final = "heap-classes-"
#: Probabilities are floored at this before their log is a feature.
_FLOOR: Final = 1e-4


def class_feature_names(kinds: Sequence[str], subcategories: Sequence[str]) -> tuple[str, ...]:
    """Names of the features :func:`class_features` computes for a network's class lists."""
    return feature_names(kinds) + tuple(f"log_p:{sub}" for sub in subcategories)


def class_features(
    instances: Sequence[RawInstance], quality_features: Sequence[npt.NDArray[np.float64]]
) -> npt.NDArray[np.float64]:
    """The rows (n × :func:`class_feature_names`) of ``instances``: each instance's
    mask-quality features, then the log of each of its subcategory probabilities (the
    network's head order), floored at 1e-4."""
    if not instances:
        return np.zeros((0, 0), np.float64)
    probs = np.log(np.maximum(np.asarray([inst.subcategory_probs for inst in instances], np.float64), _FLOOR))
    return np.concatenate([np.stack(quality_features), probs], axis=1)


@dataclass(frozen=True, slots=True, eq=False)
class HeapClasses:
    """A loaded class model: one hidden layer of rectified units on the standardised
    features, a softmax over the subcategories.

    Attributes:
        name: The file's stem (a shipped model's name).
        kinds: The object kinds of the network it was fitted for (its kind head's order).
        subcategories: The subcategories it predicts (the network's head order).
        mean, scale: Standardisation of each feature (bias: 0 and 1).
        hidden_weights, hidden_bias: The hidden layer (features × units, units).
        output_weights, output_bias: The output layer (units × subcategories, subcategories).
        sha256: The file's sha256.
        provenance: The weights it was fitted for, the scenes and the command.
    """

    name: str
    kinds: tuple[str, ...]
    subcategories: tuple[str, ...]
    mean: npt.NDArray[np.float64]
    scale: npt.NDArray[np.float64]
    hidden_weights: npt.NDArray[np.float64]
    hidden_bias: npt.NDArray[np.float64]
    output_weights: npt.NDArray[np.float64]
    output_bias: npt.NDArray[np.float64]
    sha256: str
    provenance: Mapping[str, Any]

    def probabilities(self, features: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Each subcategory's probability for each row of ``features`` (n × subcategories)."""
        logits = softmax_forward(
            (features - self.mean) / self.scale,
            self.hidden_weights,
            self.hidden_bias,
            self.output_weights,
            self.output_bias,
        )[1]
        return softmax(logits)

    def reclassify(
        self, instances: Sequence[RawInstance], quality_features: Sequence[npt.NDArray[np.float64]]
    ) -> list[RawInstance]:
        """``instances`` with this model's subcategory probabilities, their top one, and
        their score's class factor replaced by it (the score stays the seed's strength
        times the class probability)."""
        if not instances:
            return []
        probs = self.probabilities(class_features(instances, quality_features))
        out = []
        for inst, row in zip(instances, probs, strict=True):
            best = int(np.argmax(row))
            strength = inst.score / inst.subcategory_prob if inst.subcategory_prob > 0 else inst.score
            out.append(
                replace(
                    inst,
                    score=strength * float(row[best]),
                    subcategory_index=best,
                    subcategory_prob=float(row[best]),
                    subcategory_probs=tuple(float(p) for p in row),
                )
            )
        return out


def save_heap_classes(
    path: Path,
    *,
    kinds: Sequence[str],
    subcategories: Sequence[str],
    mean: npt.NDArray[np.float64],
    scale: npt.NDArray[np.float64],
    hidden_weights: npt.NDArray[np.float64],
    hidden_bias: npt.NDArray[np.float64],
    output_weights: npt.NDArray[np.float64],
    output_bias: npt.NDArray[np.float64],
    provenance: Mapping[str, Any],
) -> str:
    """Write a model; returns the file's sha256."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "target": "the subcategory of the ground-truth object the instance's mask overlaps at IoU >= 0.5",
        "kinds": list(kinds),
        "subcategories": list(subcategories),
        "features": list(class_feature_names(kinds, subcategories)),
        "mean": [float(v) for v in mean],
        "scale": [float(v) for v in scale],
        "hidden_weights": [[float(v) for v in row] for row in hidden_weights.T],
        "hidden_bias": [float(v) for v in hidden_bias],
        "output_weights": [[float(v) for v in row] for row in output_weights.T],
        "output_bias": [float(v) for v in output_bias],
        "provenance": dict(provenance),
    }
    return write_fitted_json(path, payload)


def shipped_classes_for(segmenter_sha256: str, heap_sha256: str) -> str | None:
    """The name of the shipped model fitted for these segmenter and heap weights, or None."""
    return shipped_fitted_for(
        SHIPPED_PREFIX, lambda name: load_heap_classes(name).provenance, segmenter_sha256, heap_sha256
    )


def load_heap_classes(name_or_path: str) -> HeapClasses:
    """A shipped model by name (``grasplog/models/heap-classes-*.json``) or a model file."""
    fix = "fit one with `grasplog train classes --set segment.heap_weights=... -o classes.json`"
    path, data, payload = read_fitted_json(
        name_or_path,
        prefix=SHIPPED_PREFIX,
        key="segment.heap_classes",
        noun="heap class model",
        kind="model",
        fmt=FORMAT,
        fix=fix,
        version=FORMAT_VERSION,
    )
    lists = {}
    for key, what in (("kinds", "kind"), ("subcategories", "subcategory")):
        names = payload.get(key)
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            msg = f"{path}: {key} must be a list of the network's {what} names; {fix}"
            raise ModelError(msg)
        lists[key] = tuple(names)
    names = class_feature_names(lists["kinds"], lists["subcategories"])
    if payload.get("features") != list(names):
        msg = f"{path}: its features are not the {len(names)} this grasplog computes; {fix}"
        raise ModelError(msg)
    mean, scale, w1, b1, w2, b2 = read_layers(
        payload, path=path, features=len(names), classes=len(lists["subcategories"]), fix=fix
    )
    return HeapClasses(
        name=path.stem,
        kinds=lists["kinds"],
        subcategories=lists["subcategories"],
        mean=mean,
        scale=scale,
        hidden_weights=w1,
        hidden_bias=b1,
        output_weights=w2,
        output_bias=b2,
        sha256=hashlib.sha256(data).hexdigest(),
        provenance=payload.get("provenance", {}),
    )
