"""Mask helpers shared by the segment, classify and refine stages.

Boxes are ``(x0, y0, x1, y1)`` in pixels, ``x0, y0`` inclusive and ``x1, y1`` exclusive.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.types import BoolMask, Detection, DetectionArray

__all__ = [
    "bbox_of_mask",
    "box_holds",
    "crop_box",
    "label_boxes",
    "merge_windows",
    "ordered_detections",
    "replace_masks",
    "tight_box_within",
    "upsample_label_box",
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
    from scipy import ndimage

    if labels.size == 0 or int(labels.max()) <= 0:
        return {}
    # find_objects takes positive labels only; negative ones (never made here) are ignored.
    found = ndimage.find_objects(np.maximum(labels, 0) if int(labels.min()) < 0 else labels)
    return {
        i: (int(sl[1].start), int(sl[0].start), int(sl[1].stop), int(sl[0].stop))
        for i, sl in enumerate(found, start=1)
        if sl is not None
    }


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


def upsample_label_box(
    labels: npt.NDArray[np.int32],
    label: int,
    *,
    box_work: tuple[int, int, int, int],
    step: int,
    width: int,
    height: int,
) -> tuple[BoolMask, tuple[int, int]]:
    """The full-resolution mask of ``label`` inside its box: a bool crop and its (x0, y0) in the frame.

    The crop is what :func:`upsample_label_crop` pastes into the full frame (the mask is
    empty outside it).
    """
    x0, y0, x1, y1 = box_work
    crop = (labels[y0:y1, x0:x1] == label).astype(np.uint8)
    if step == 1:
        return crop.astype(np.bool_), (x0, y0)
    big = np.repeat(np.repeat(crop, step, axis=0), step, axis=1)
    fy0, fx0 = y0 * step, x0 * step
    fy1, fx1 = min(height, fy0 + big.shape[0]), min(width, fx0 + big.shape[1])
    big = big[: fy1 - fy0, : fx1 - fx0]
    # Smooth the staircase of the nearest upsampling with a median over one block.
    if min(big.shape) >= 3:
        k = step + 1 if step % 2 == 0 else step
        return cv2.medianBlur(big * np.uint8(255), k) > 127, (fx0, fy0)
    return big.astype(np.bool_), (fx0, fy0)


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
    crop, (fx0, fy0) = upsample_label_box(
        labels, label, box_work=box_work, step=step, width=width, height=height
    )
    full = np.zeros((height, width), dtype=np.bool_)
    full[fy0 : fy0 + crop.shape[0], fx0 : fx0 + crop.shape[1]] = crop
    return full


def ordered_detections(detections: Iterable[Detection]) -> tuple[Detection, ...]:
    """Detections renumbered 1..n by box top-left (y0, then x0, then larger first)."""
    items = sorted(
        detections,
        key=lambda d: (d.bbox_px[1], d.bbox_px[0], -int(np.count_nonzero(d.mask)), d.instance_id),
    )
    return tuple(_with_id(d, i + 1) for i, d in enumerate(items))


def _with_id(det: Detection, instance_id: int) -> Detection:
    return dataclasses.replace(det, instance_id=instance_id)


def tight_box_within(mask: BoolMask, box: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    """``bbox_of_mask(mask)``, searched inside ``box`` when that box holds the whole mask.

    A box that misses part of the mask (or None) falls back to the whole-frame search,
    so the result is always the mask's tight box ((0, 0, 0, 0) when empty).
    """
    if box is not None:
        height, width = mask.shape
        x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
        x1, y1 = min(width, int(box[2])), min(height, int(box[3]))
        if x1 > x0 and y1 > y0:
            sub = mask[y0:y1, x0:x1]
            if np.count_nonzero(sub) == np.count_nonzero(mask):
                bx0, by0, bx1, by1 = bbox_of_mask(sub)
                if bx1 <= bx0:
                    return (0, 0, 0, 0)
                return (x0 + bx0, y0 + by0, x0 + bx1, y0 + by1)
    return bbox_of_mask(mask)


def replace_masks(
    detections: DetectionArray,
    masks: Iterable[BoolMask],
    *,
    boxes: Iterable[tuple[int, int, int, int]] | None = None,
) -> DetectionArray:
    """The same detections (ids, classes, scores) with new masks and their boxes.

    ``boxes`` are the masks' tight boxes when the caller knows them (they are then not
    searched for); they must equal ``bbox_of_mask`` of each mask.
    """
    masks = list(masks)
    box_list = [bbox_of_mask(m) for m in masks] if boxes is None else list(boxes)
    out = tuple(
        dataclasses.replace(det, bbox_px=box, mask=mask)
        for det, mask, box in zip(detections.detections, masks, box_list, strict=True)
    )
    return dataclasses.replace(detections, detections=out)


def _area(box: tuple[int, int, int, int]) -> int:
    return (box[2] - box[0]) * (box[3] - box[1])


def box_holds(outer: tuple[int, int, int, int], inner: tuple[int, int, int, int]) -> bool:
    """Whether box ``inner`` (x0, y0, x1, y1; end exclusive) lies inside box ``outer``."""
    return outer[0] <= inner[0] and outer[1] <= inner[1] and inner[2] <= outer[2] and inner[3] <= outer[3]


def merge_windows(windows: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Boxes holding every window: two are joined while their joint box has no more pixels than both.

    Deterministic (the first joinable pair in list order is joined first); every window
    lies inside one of the returned boxes.
    """
    boxes = list(dict.fromkeys(windows))
    joined = True
    while joined:
        joined = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                union = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                if _area(union) <= _area(a) + _area(b):
                    boxes[i] = union
                    del boxes[j]
                    joined = True
                    break
            if joined:
                break
    return boxes
