"""Detection metrics shared by reports and benchmarks: mask IoU, matching, COCO AP.

AP follows the COCO definition: detections sorted by score, greedy matching to the
unmatched ground truth of highest IoU at each threshold, precision made monotone and
sampled at 101 recall points; AP50:95 averages the thresholds 0.50, 0.55, …, 0.95.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from grasplog.types import BoolMask

__all__ = [
    "COCO_THRESHOLDS",
    "FrameMatch",
    "average_precision",
    "mask_iou",
    "mask_iou_matrix",
    "match_frame",
]

COCO_THRESHOLDS: tuple[float, ...] = tuple(round(0.5 + 0.05 * i, 2) for i in range(10))


def mask_iou(a: BoolMask, b: BoolMask) -> float:
    """Intersection over union of two same-sized masks (0 when both are empty)."""
    union = int(np.logical_or(a, b).sum())
    return float(np.logical_and(a, b).sum()) / union if union else 0.0


def mask_iou_matrix(
    pred: Sequence[BoolMask], truth: Sequence[BoolMask]
) -> np.ndarray[tuple[int, int], np.dtype[np.float64]]:
    """IoU of every prediction (rows) with every ground-truth mask (columns)."""
    if not pred or not truth:
        return np.zeros((len(pred), len(truth)))
    p = np.stack([m.reshape(-1) for m in pred]).astype(np.float32)
    t = np.stack([m.reshape(-1) for m in truth]).astype(np.float32)
    inter = p @ t.T
    union = p.sum(1)[:, None] + t.sum(1)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return iou.astype(np.float64)


@dataclass(frozen=True, slots=True)
class FrameMatch:
    """Greedy matches of one frame at one IoU threshold.

    ``pred_to_truth[i]`` is the matched ground-truth index of prediction i (-1 = none);
    ``truth_iou[j]`` the IoU of ground truth j's match (0 = missed).
    """

    pred_to_truth: tuple[int, ...]
    truth_iou: tuple[float, ...]


def match_frame(
    iou: np.ndarray[tuple[int, int], np.dtype[np.float64]], scores: Sequence[float], *, threshold: float
) -> FrameMatch:
    """COCO greedy matching: by descending score, each takes its best free truth."""
    n_pred, n_truth = iou.shape
    order = sorted(range(n_pred), key=lambda i: (-scores[i], i))
    taken = [-1] * n_truth
    pred_to_truth = [-1] * n_pred
    truth_iou = [0.0] * n_truth
    for i in order:
        best, best_j = threshold, -1
        for j in range(n_truth):
            if taken[j] < 0 and iou[i, j] >= best:
                best, best_j = float(iou[i, j]), j
        if best_j >= 0:
            taken[best_j] = i
            pred_to_truth[i] = best_j
            truth_iou[best_j] = best
    return FrameMatch(pred_to_truth=tuple(pred_to_truth), truth_iou=tuple(truth_iou))


def average_precision(
    frames: Sequence[tuple[np.ndarray[tuple[int, int], np.dtype[np.float64]], Sequence[float]]],
    *,
    threshold: float,
) -> float:
    """COCO AP at one IoU threshold over frames of (IoU matrix, prediction scores).

    NaN when there is no ground truth at all.
    """
    records: list[tuple[float, bool]] = []
    n_truth = 0
    for iou, scores in frames:
        n_truth += iou.shape[1]
        match = match_frame(iou, scores, threshold=threshold)
        records.extend((float(s), m >= 0) for s, m in zip(scores, match.pred_to_truth, strict=True))
    if n_truth == 0:
        return float("nan")
    if not records:
        return 0.0
    records.sort(key=lambda r: -r[0])
    tp = np.cumsum([r[1] for r in records], dtype=np.float64)
    fp = np.cumsum([not r[1] for r in records], dtype=np.float64)
    recall = tp / n_truth
    precision = tp / np.maximum(tp + fp, 1e-12)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    points = np.linspace(0.0, 1.0, 101)
    idx = np.searchsorted(recall, points, side="left")
    sampled = np.where(idx < len(precision), precision[np.minimum(idx, len(precision) - 1)], 0.0)
    return float(sampled.mean())
