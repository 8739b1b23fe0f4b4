"""Mask helpers shared by the segment, classify and refine stages.

Boxes are ``(x0, y0, x1, y1)`` in pixels, ``x0, y0`` inclusive and ``x1, y1`` exclusive.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.types import BoolMask, Detection, DetectionArray

__all__ = [
    "bbox_of_mask",
    "crop_box",
    "label_boxes",
    "ordered_detections",
    "replace_masks",
    "upsample_label_crop",
]


def bbox_of_mask(mask: BoolMask) -> tuple[int, int, int, int]:
    """The tight box of a mask (x0, y0 inclusive; x1, y1 exclusive); (0, 0, 0, 0) when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (0, 0, 0, 0)
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def label_boxes(labels: npt.NDArray[np.int32]) -> dict[int, tuple[int, int, int, int]]:
    """The box (x0, y0, x1, y1; end exclusive) of every label > 0 present, in one pass."""
    ys, xs = np.nonzero(labels)
    if ys.size == 0:
        return {}
    lab = labels[ys, xs]
    n = int(lab.max()) + 1
    x0 = np.full(n, np.iinfo(np.int64).max)
    y0 = np.full(n, np.iinfo(np.int64).max)
    x1 = np.full(n, -1)
    y1 = np.full(n, -1)
    np.minimum.at(x0, lab, xs)
    np.minimum.at(y0, lab, ys)
    np.maximum.at(x1, lab, xs)
    np.maximum.at(y1, lab, ys)
    present = np.flatnonzero(x1 >= 0)
    return {int(i): (int(x0[i]), int(y0[i]), int(x1[i]) + 1, int(y1[i]) + 1) for i in present if i > 0}


def crop_box(
    box: tuple[int, int, int, int], *, margin_px: int, width: int, height: int
) -> tuple[int, int, int, int]:
    """``box`` grown by ``margin_px`` on every side and clipped to the image."""
    x0, y0, x1, y1 = box
    return (
        max(0, x0 - margin_px),
        max(0, y0 - margin_px),
        min(width, x1 + margin_px),
        min(height, y1 + margin_px),
    )


def upsample_label_crop(
    labels: npt.NDArray[np.int32],
    label: int,
    *,
    box_work: tuple[int, int, int, int],
    step: int,
    width: int,
    height: int,
) -> BoolMask:
    """A full-resolution bool mask of ``label`` from a work grid sampled every ``step`` px.

    Work pixel (i, j) sits at full pixel (i·step, j·step); it covers the ``step``×``step``
    block starting there. Only the box is resized (nearest), so the cost scales with the
    object, not with the frame.
    """
    x0, y0, x1, y1 = box_work
    crop = (labels[y0:y1, x0:x1] == label).astype(np.uint8)
    full = np.zeros((height, width), dtype=np.bool_)
    if step == 1:
        full[y0:y1, x0:x1] = crop.astype(np.bool_)
        return full
    big = np.repeat(np.repeat(crop, step, axis=0), step, axis=1)
    fy0, fx0 = y0 * step, x0 * step
    fy1, fx1 = min(height, fy0 + big.shape[0]), min(width, fx0 + big.shape[1])
    big = big[: fy1 - fy0, : fx1 - fx0]
    # Smooth the staircase of the nearest upsampling with a median over one block.
    if min(big.shape) >= 3:
        k = step + 1 if step % 2 == 0 else step
        big = cv2.medianBlur(big * np.uint8(255), k) > 127
    full[fy0:fy1, fx0:fx1] = big.astype(np.bool_)
    return full


def ordered_detections(detections: Iterable[Detection]) -> tuple[Detection, ...]:
    """Detections renumbered 1..n by box top-left (y0, then x0, then larger first)."""
    items = sorted(
        detections,
        key=lambda d: (d.bbox_px[1], d.bbox_px[0], -int(np.count_nonzero(d.mask)), d.instance_id),
    )
    return tuple(_with_id(d, i + 1) for i, d in enumerate(items))


def _with_id(det: Detection, instance_id: int) -> Detection:
    return Detection(
        instance_id=instance_id,
        bbox_px=det.bbox_px,
        category=det.category,
        subcategory=det.subcategory,
        score=det.score,
        mask=det.mask,
        class_name=det.class_name,
    )


def replace_masks(detections: DetectionArray, masks: Iterable[BoolMask]) -> DetectionArray:
    """The same detections (ids, classes, scores) with new masks and their boxes."""
    out = []
    for det, mask in zip(detections.detections, masks, strict=True):
        out.append(
            Detection(
                instance_id=det.instance_id,
                bbox_px=bbox_of_mask(mask),
                category=det.category,
                subcategory=det.subcategory,
                score=det.score,
                mask=mask,
                class_name=det.class_name,
            )
        )
    return DetectionArray(
        stamp_ns=detections.stamp_ns,
        width=detections.width,
        height=detections.height,
        detections=tuple(out),
        frame_id=detections.frame_id,
    )
