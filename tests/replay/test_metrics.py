"""Detection metrics: mask IoU, greedy matching and COCO AP."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from grasplog.replay.metrics import average_precision, mask_iou, mask_iou_matrix, match_frame


def _box(x0: int, y0: int, x1: int, y1: int, shape: tuple[int, int] = (20, 20)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_mask_iou_of_half_overlapping_boxes() -> None:
    a, b = _box(0, 0, 10, 10), _box(5, 0, 15, 10)
    assert math.isclose(mask_iou(a, b), 50 / 150)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 0.0


@given(arrays(np.bool_, (6, 7)), arrays(np.bool_, (6, 7)))
def test_mask_iou_is_symmetric_and_bounded(a: np.ndarray, b: np.ndarray) -> None:
    iou = mask_iou(a, b)
    assert 0.0 <= iou <= 1.0
    assert iou == mask_iou(b, a)
    assert np.isclose(mask_iou_matrix([a], [b])[0, 0], iou)


def test_matching_gives_each_truth_to_the_highest_score() -> None:
    iou = np.array([[0.9, 0.0], [0.8, 0.6]])
    match = match_frame(iou, [0.5, 0.9], threshold=0.5)
    # The second prediction scores higher, so it takes truth 0 first; the first gets nothing.
    assert match.pred_to_truth == (-1, 0)
    assert match.truth_iou == (0.8, 0.0)


def test_perfect_predictions_have_ap_one_and_a_false_positive_lowers_it() -> None:
    perfect = [(np.eye(3), [0.9, 0.8, 0.7])]
    assert average_precision(perfect, threshold=0.5) == 1.0
    with_fp = [(np.vstack([np.zeros((1, 3)), np.eye(3)]), [0.95, 0.9, 0.8, 0.7])]
    ap = average_precision(with_fp, threshold=0.5)
    assert 0.5 < ap < 1.0
    # A low-scoring false positive after every true positive costs nothing.
    late_fp = [(np.vstack([np.eye(3), np.zeros((1, 3))]), [0.9, 0.8, 0.7, 0.1])]
    assert average_precision(late_fp, threshold=0.5) == 1.0


def test_ap_counts_missed_objects_and_handles_empty_truth() -> None:
    half = [(np.array([[1.0, 0.0]]), [0.9])]
    assert math.isclose(average_precision(half, threshold=0.5), 51 / 101)
    assert math.isnan(average_precision([(np.zeros((2, 0)), [0.5, 0.4])], threshold=0.5))
    assert average_precision([(np.zeros((0, 2)), [])], threshold=0.5) == 0.0


@given(st.floats(0.05, 0.95))
def test_threshold_above_iou_rejects_the_match(threshold: float) -> None:
    iou = np.array([[0.5]])
    ap = average_precision([(iou, [1.0])], threshold=threshold)
    assert ap == (1.0 if threshold <= 0.5 else 0.0)
