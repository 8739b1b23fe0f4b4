"""The heap pass's mask-quality model: how likely each of its instances is a whole object.

The heap pass scores an instance as the learned segmenter does (mean foreground × peak
core × class probability), and those scores rank its masks poorly: on 100 validation
tools scenes with heap-v4, ranking the same masks by their true IoU would raise the
class-agnostic AP50 from 0.53 to 0.67. Most of the masks it gets wrong are two tools
merged, or a piece of one, and both show in the mask's shape: a merged pair of screws
is twice a screw's area for its predicted kind, less convex, with two holes where a nut
has one.

:class:`MaskQuality` is a small network (one hidden layer, a logistic output) over such
features of one instance (:data:`BASE_FEATURES`, and per predicted kind its area,
squared log area and elongation), fitted by ``grasplog train quality`` on the heap
pass's own instances on scenes the benchmarks never evaluate on; its output,
``P(mask IoU >= 0.5 with an object)``, times the instance's class probability becomes
its score. A model is a JSON file with its provenance:
the segmenter and heap weights it was fitted for and the command. No torch here.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ModelError
from grasplog.models import read_fitted_json, shipped_fitted_for, write_fitted_json
from grasplog.pipeline.learned.mlp import FitSettings, fit_mlp, mlp_forward, read_layers, sigmoid

if TYPE_CHECKING:
    from grasplog.pipeline.learned.inference import RawInstance

__all__ = [
    "AGREEMENT_FEATURES",
    "AUTO_QUALITY",
    "BASE_FEATURES",
    "FORMAT",
    "FitSettings",
    "MaskQuality",
    "agreement_features",
    "feature_names",
    "fit_mlp",
    "heap_looks",
    "instance_features",
    "load_mask_quality",
    "mlp_forward",
    "save_mask_quality",
    "shipped_quality_for",
]

FORMAT: Final = "grasplog-mask-quality"
FORMAT_VERSION: Final = 1
#: ``segment.heap_quality`` value that picks the shipped model fitted for the weights in use.
AUTO_QUALITY: Final = "auto"
#: Shipped models are ``grasplog/models/<PREFIX><name>.json``.
SHIPPED_PREFIX: Final = "mask-quality-"

#: Features of every instance, whatever its kind (see :func:`instance_features`).
BASE_FEATURES: Final[tuple[str, ...]] = (
    "bias",
    "log_score",
    "class_prob",
    "kind_prob",
    "log_area",
    "solidity",
    "extent",
    "elongation",
    "fragmented",
    "largest_part",
    "holes",
)
#: Features of an instance against the heap's other hypothesis sets (the other looks and
#: decodings; see :func:`agreement_features`), after the others in a model fitted with
#: them (``grasplog train quality --agreement``).
AGREEMENT_FEATURES: Final[tuple[str, ...]] = ("agree_iou", "split_elsewhere", "part_elsewhere")
#: An instance lies in another when this share of it does (:func:`agreement_features`).
_INSIDE: Final = 0.8
#: ... and is a part of it, or splits it, when at most this share of its area.
_PART_AREA: Final = 0.7
#: Per predicted kind: its indicator and these, multiplied by it.
_PER_KIND: Final[tuple[str, ...]] = ("", "*log_area", "*log_area^2", "*elongation")
#: A hole smaller than this (pixels) is noise in the mask, not a nut's or washer's hole.
_MIN_HOLE_PX: Final = 4
#: Holes counted at most (a merged heap of washers has many; more tell no more).
_MAX_HOLES: Final = 3


def feature_names(kinds: Sequence[str], *, agreement: bool = False) -> tuple[str, ...]:
    """Names of the features :func:`instance_features` computes for a network's ``kinds``,
    then (``agreement``) the :data:`AGREEMENT_FEATURES`."""
    names = BASE_FEATURES + tuple(f"kind:{k}{suffix}" for suffix in _PER_KIND for k in kinds)
    return names + AGREEMENT_FEATURES if agreement else names


def agreement_features(
    sets: Sequence[Sequence[RawInstance]], shape: tuple[int, int]
) -> list[npt.NDArray[np.float64]]:
    """:data:`AGREEMENT_FEATURES` of every instance of one heap's hypothesis sets (each
    set one look's decoding, its instances disjoint, on a crop of ``shape``), per set an
    array (instances × 3), each feature a mean over the heap's *other* sets:

    - ``agree_iou``: the best mask IoU with one of that set's instances (a mask every
      decoding finds again is more likely an object than one only one of them cuts);
    - ``split_elsewhere``: 1 when two or more of that set's instances lie in this one
      (:data:`_INSIDE` of each), each at most :data:`_PART_AREA` of its area (another
      decoding splits it: it may be two tools merged);
    - ``part_elsewhere``: 1 when it lies in one of that set's instances at most
      :data:`_PART_AREA` times as large (it may be a piece of one).

    With one set every feature is 0. Intersections are counted exactly, from one label
    map per set (``np.bincount`` of label pairs)."""
    h, w = shape
    labels: list[npt.NDArray[np.int64]] = []
    areas: list[npt.NDArray[np.float64]] = []
    for found in sets:
        lab = np.zeros((h, w), np.int64)
        for i, inst in enumerate(found):
            x0, y0, x1, y1 = inst.bbox_px
            window = lab[y0:y1, x0:x1]
            window[inst.mask[y0:y1, x0:x1]] = i + 1
        labels.append(lab.reshape(-1))
        areas.append(np.bincount(labels[-1], minlength=len(found) + 1)[1:].astype(np.float64))
    out = [np.zeros((len(found), len(AGREEMENT_FEATURES)), np.float64) for found in sets]
    others = len(sets) - 1
    if others == 0:
        return out
    for a, found_a in enumerate(sets):
        if not found_a:
            continue
        area_a = np.maximum(areas[a], 1.0)
        for b, found_b in enumerate(sets):
            if b == a:
                continue
            na, nb = len(found_a) + 1, len(found_b) + 1
            if nb == 1:
                continue
            inter = np.bincount(labels[a] * nb + labels[b], minlength=na * nb).reshape(na, nb)[1:, 1:]
            area_b = np.maximum(areas[b], 1.0)
            inter_f = inter.astype(np.float64)
            iou = inter_f / (area_a[:, None] + area_b[None, :] - inter_f)
            out[a][:, 0] += iou.max(axis=1)
            b_in_a = (inter_f >= _INSIDE * area_b[None, :]) & (
                area_b[None, :] <= _PART_AREA * area_a[:, None]
            )
            out[a][:, 1] += (b_in_a.sum(axis=1) >= 2).astype(np.float64)
            a_in_b = (inter_f >= _INSIDE * area_a[:, None]) & (
                area_a[:, None] <= _PART_AREA * area_b[None, :]
            )
            out[a][:, 2] += a_in_b.any(axis=1).astype(np.float64)
    return [rows / others for rows in out]


def instance_features(inst: RawInstance, kinds: Sequence[str]) -> npt.NDArray[np.float64]:
    """The features of one decoded instance (:func:`feature_names` order).

    - ``log_score``, ``class_prob``, ``kind_prob``: what the network said (its score,
      floored at 1e-4, and its top subcategory and kind probabilities);
    - ``log_area``: the mask's pixels (frame pixels of the crop the instance was decoded on);
    - ``solidity``: area over the convex hull's (in pixels); ``extent``: area over the box's;
    - ``elongation``: half the log ratio of the mask's principal second moments;
    - ``fragmented``: 1 when the mask is two or more pieces; ``largest_part``: the
      largest piece's share of the area;
    - ``holes``: holes of at least 4 pixels, at most 3 (a nut or washer has one);
    - per kind: 1 for the predicted kind, and log area, its square and elongation for it.
    """
    x0, y0, x1, y1 = inst.bbox_px
    crop = np.ascontiguousarray(inst.mask[y0:y1, x0:x1], dtype=np.uint8)
    area = int(crop.sum())
    log_area = math.log(max(area, 1))
    contours, hierarchy = cv2.findContours(crop, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    outer: list[npt.NDArray[Any]] = []
    holes = 0
    if hierarchy is not None:
        for contour, (_, _, _, parent) in zip(contours, hierarchy[0], strict=True):
            if parent < 0:
                outer.append(contour)
            elif cv2.contourArea(contour) >= _MIN_HOLE_PX:
                holes += 1
    # the hull's pixels, not its polygon's area: a bar 4 pixels wide has a hull polygon
    # through its pixel centres 3 pixels wide
    hull_px = area
    if outer:
        canvas = np.zeros_like(crop)
        cv2.fillConvexPoly(canvas, cv2.convexHull(np.concatenate(outer)), 1)
        hull_px = max(int(canvas.sum()), area)
    solidity = area / max(hull_px, 1)
    extent = area / max((x1 - x0) * (y1 - y0), 1)
    ys, xs = np.nonzero(crop)
    if area > 2:
        cov = np.cov(np.stack([xs, ys]).astype(np.float64))
        low, high = np.linalg.eigvalsh(cov)
        elongation = 0.5 * math.log((max(high, 0.0) + 1e-3) / (max(low, 0.0) + 1e-3))
    else:
        elongation = 0.0
    n_parts, _, stats, _ = cv2.connectedComponentsWithStats(crop, connectivity=8)
    largest = float(stats[1:, cv2.CC_STAT_AREA].max()) / area if n_parts > 1 and area else 1.0
    base = np.array(
        [
            1.0,
            math.log(max(inst.score, 1e-4)),
            inst.subcategory_prob,
            inst.kind_prob,
            log_area,
            solidity,
            extent,
            elongation,
            float(n_parts - 1 > 1),
            largest,
            float(min(holes, _MAX_HOLES)),
        ],
        np.float64,
    )
    one_hot = np.zeros(len(kinds), np.float64)
    one_hot[inst.kind_index] = 1.0
    return np.concatenate([base, one_hot, one_hot * log_area, one_hot * log_area**2, one_hot * elongation])


@dataclass(frozen=True, slots=True, eq=False)
class MaskQuality:
    """A loaded mask-quality model: one hidden layer of rectified units on the
    standardised features, and a logistic output.

    Attributes:
        name: The file's stem (a shipped model's name).
        kinds: The object kinds of the network it was fitted for (its kind head's order).
        mean, scale: Standardisation of each feature (bias: 0 and 1).
        hidden_weights, hidden_bias: The hidden layer (features × units, units).
        output_weights, output_bias: The output unit's weights (units) and bias.
        sha256: The file's sha256.
        provenance: The weights it was fitted for, the scenes and the command.
        agreement: Whether its features end with the :data:`AGREEMENT_FEATURES`.
    """

    name: str
    kinds: tuple[str, ...]
    mean: npt.NDArray[np.float64]
    scale: npt.NDArray[np.float64]
    hidden_weights: npt.NDArray[np.float64]
    hidden_bias: npt.NDArray[np.float64]
    output_weights: npt.NDArray[np.float64]
    output_bias: float
    sha256: str
    provenance: Mapping[str, Any]
    agreement: bool = False

    def logit(self, features: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The output unit's logit for each row of ``features`` (n × features)."""
        return mlp_forward(
            (features - self.mean) / self.scale,
            self.hidden_weights,
            self.hidden_bias,
            self.output_weights,
            self.output_bias,
        )[1]

    def probability(self, features: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """``P(mask IoU >= 0.5)`` for each row of ``features`` (n × features)."""
        return sigmoid(self.logit(features))

    def rescore(
        self,
        instances: Sequence[RawInstance],
        features: Sequence[npt.NDArray[np.float64]] | None = None,
    ) -> list[RawInstance]:
        """``instances`` scored as this model's probability times their class
        probability, as the first pass scores seed strength times class confidence
        (``features``: the rows of :func:`feature_names` with this model's ``agreement``; on
        validation scenes with heap-v4 and the first, logistic, model the product ranked
        better than the probability alone: tools 0.558 against 0.554, isolated 0.952
        against 0.940)."""
        if not instances:
            return []
        if features is None:
            if self.agreement:
                msg = f"mask-quality model {self.name} needs each instance's agreement features (agreement_features) beside its own"
                raise ModelError(msg)
            features = [instance_features(inst, self.kinds) for inst in instances]
        p = self.probability(np.stack(features)).tolist()
        return [
            replace(inst, score=float(q) * inst.subcategory_prob)
            for inst, q in zip(instances, p, strict=True)
        ]


def save_mask_quality(
    path: Path,
    *,
    kinds: Sequence[str],
    mean: npt.NDArray[np.float64],
    scale: npt.NDArray[np.float64],
    hidden_weights: npt.NDArray[np.float64],
    hidden_bias: npt.NDArray[np.float64],
    output_weights: npt.NDArray[np.float64],
    output_bias: float,
    provenance: Mapping[str, Any],
    agreement: bool = False,
) -> str:
    """Write a model (its features ending with the agreement features when
    ``agreement``); returns the file's sha256."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "target": "P(mask IoU >= 0.5 with a ground-truth object)",
        "kinds": list(kinds),
        "features": list(feature_names(kinds, agreement=agreement)),
        "mean": [float(v) for v in mean],
        "scale": [float(v) for v in scale],
        "hidden_weights": [[float(v) for v in row] for row in hidden_weights.T],
        "hidden_bias": [float(v) for v in hidden_bias],
        "output_weights": [float(v) for v in output_weights],
        "output_bias": float(output_bias),
        "provenance": dict(provenance),
    }
    return write_fitted_json(path, payload)


def heap_looks(
    scale: float, second_scale: float, decodings: Sequence[Sequence[float]], orientations: Sequence[str] = ()
) -> dict[str, Any]:
    """The heap-pass settings a model fitted with more than one look or decoding records
    (``provenance["looks"]``): its instances are those of every look and decoding, and it
    ranks them best for the same settings. ``{}`` for one look and one decoding (what
    models fitted before the key existed were fitted with); ``heap_orientations``
    only with looks at the heap turned or mirrored (models fitted before it existed had none)."""
    if second_scale == 0.0 and not decodings and not orientations:
        return {}
    looks: dict[str, Any] = {
        "heap_scale": float(scale),
        "heap_second_scale": float(second_scale),
        "heap_decodings": [[float(v) for v in d] for d in decodings],
    }
    if orientations:
        looks["heap_orientations"] = list(orientations)
    return looks


def shipped_quality_for(
    segmenter_sha256: str, heap_sha256: str, looks: Mapping[str, Any] | None = None
) -> str | None:
    """The name of the shipped model fitted for these segmenter and heap weights with
    these heap-pass ``looks`` (:func:`heap_looks`) if there is one, else the one fitted
    for them with one look, else None."""

    def fitted_with(wanted: Mapping[str, Any]) -> Callable[[Mapping[str, Any]], bool]:
        return lambda provenance: dict(provenance.get("looks", {})) == dict(wanted)

    for wanted in (looks or {}, {}):
        name = shipped_fitted_for(
            SHIPPED_PREFIX,
            lambda name: load_mask_quality(name).provenance,
            segmenter_sha256,
            heap_sha256,
            accept=fitted_with(wanted),
        )
        if name is not None:
            return name
    return None


def load_mask_quality(name_or_path: str) -> MaskQuality:
    """A shipped model by name (``grasplog/models/mask-quality-*.json``) or a model file."""
    fix = "fit one with `grasplog train quality --set segment.heap_weights=... -o quality.json`"
    path, data, payload = read_fitted_json(
        name_or_path,
        prefix=SHIPPED_PREFIX,
        key="segment.heap_quality",
        noun="mask-quality model",
        kind="model",
        fmt=FORMAT,
        fix=fix,
        version=FORMAT_VERSION,
    )
    kinds = payload.get("kinds")
    if not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds) or not kinds:
        msg = f"{path}: kinds must be a list of the network's kind names; {fix}"
        raise ModelError(msg)
    agreement = payload.get("features") == list(feature_names(kinds, agreement=True))
    names = feature_names(kinds, agreement=agreement)
    if payload.get("features") != list(names):
        msg = f"{path}: its features are not the {len(names)} this grasplog computes (nor those and the {len(AGREEMENT_FEATURES)} agreement features); {fix}"
        raise ModelError(msg)
    mean, scale, w1, b1, w2, b2 = read_layers(payload, path=path, features=len(names), classes=None, fix=fix)
    return MaskQuality(
        name=path.stem,
        kinds=tuple(kinds),
        mean=mean,
        scale=scale,
        hidden_weights=w1,
        hidden_bias=b1,
        output_weights=w2,
        output_bias=float(b2[0]),
        sha256=hashlib.sha256(data).hexdigest(),
        provenance=payload.get("provenance", {}),
        agreement=agreement,
    )
