"""Crowd handling of the classical segmenter: one lying bottle's bands, objects on objects.

Work-grid functions like those of :mod:`grasplog.pipeline.pieces` (labels int32, 0 =
none; heights in metres above the table, NaN = no depth); pure, no state. They run only
with ``segment.crowd_split`` (the default); the benchmark
``benchmarks/segment_accuracy_classical.py`` measures them against the version without.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.masks import bbox_of_mask, label_boxes
from grasplog.pipeline.order_stats import median
from grasplog.pipeline.pieces import drop_small, propagate

__all__ = ["join_bands", "split_by_height_edges"]

I32 = npt.NDArray[np.int32]
F32 = npt.NDArray[np.float32]
Mask = npt.NDArray[np.bool_]


def join_bands(labels: I32, heights_m: F32, *, step_m: float, fill: float, max_joins: int = 32) -> I32:
    """Join level neighbours that together form one band: the parts of one lying bottle.

    A lying bottle's colour edges cut it into bands (cap, label, body) that the merge
    rules miss when a band is shorter than the bottle is wide. Two neighbours join when
    their median heights along the common border differ by at most ``step_m``, together
    they fill at least ``fill`` of their minimum-area rectangle, their border spans its
    short side and their centroids lie along its long side. Two bottles side by side meet
    along the long side and stay apart. Joins are made one at a time, longest border
    first, and judged on the grown pieces (no chains through a pair that was never tested).
    """
    full = labels.copy()
    if not np.any(full):
        return full
    # Work inside the box holding every piece: objects cover a small part of a frame.
    x0, y0, x1, y1 = bbox_of_mask(full > 0)
    out = full[y0:y1, x0:x1]  # a view: joins write through to ``full``
    h = heights_m[y0:y1, x0:x1]
    tried: set[tuple[int, int, int, int]] = set()
    for _ in range(max_joins):
        a_parts, b_parts, ha_parts, hb_parts = [], [], [], []
        for a_img, b_img, ha, hb in (
            (out[:, :-1], out[:, 1:], h[:, :-1], h[:, 1:]),
            (out[:-1, :], out[1:, :], h[:-1, :], h[1:, :]),
        ):
            edge = (a_img > 0) & (b_img > 0) & (a_img != b_img)
            la, lb, va, vb = a_img[edge], b_img[edge], ha[edge], hb[edge]
            swap = la > lb
            a_parts.append(np.where(swap, lb, la))
            b_parts.append(np.where(swap, la, lb))
            ha_parts.append(np.where(swap, vb, va))
            hb_parts.append(np.where(swap, va, vb))
        key_a, key_b = np.concatenate(a_parts), np.concatenate(b_parts)
        if key_a.size == 0:
            break
        h_a, h_b = np.concatenate(ha_parts), np.concatenate(hb_parts)
        keys = key_a.astype(np.int64) * (int(out.max()) + 1) + key_b
        order = np.argsort(keys, kind="stable")
        uniq, starts, counts = np.unique(keys[order], return_index=True, return_counts=True)
        boxes: dict[int, tuple[int, int, int, int]] | None = None  # found when first needed
        areas = np.bincount(out.reshape(-1))
        joined = False
        for idx in sorted(range(uniq.size), key=lambda i: (-int(counts[i]), int(uniq[i]))):
            sel = order[starts[idx] : starts[idx] + counts[idx]]
            a, b = int(key_a[sel[0]]), int(key_b[sel[0]])
            stamp = (a, b, int(areas[a]), int(areas[b]))
            if stamp in tried:
                continue
            tried.add(stamp)
            va, vb = h_a[sel], h_b[sel]
            ok = np.isfinite(va) & np.isfinite(vb)
            if np.count_nonzero(ok) < 3:
                continue
            level = abs(float(median(va[ok])) - float(median(vb[ok])))
            if level > step_m:
                continue
            if boxes is None:
                boxes = label_boxes(out)
            if _fills_one_band(out, boxes, a, b, border_px=float(counts[idx]), fill=fill):
                out[out == b] = a
                joined = True
                break
        if not joined:
            break
    return full


def _fills_one_band(
    labels: I32, boxes: dict[int, tuple[int, int, int, int]], a: int, b: int, *, border_px: float, fill: float
) -> bool:
    """Whether pieces ``a`` and ``b`` together fill their rotated rectangle and meet across its short side."""
    ax0, ay0, ax1, ay1 = boxes[a]
    bx0, by0, bx1, by1 = boxes[b]
    x0, y0, x1, y1 = min(ax0, bx0), min(ay0, by0), max(ax1, bx1), max(ay1, by1)
    sub = labels[y0:y1, x0:x1]
    union = ((sub == a) | (sub == b)).astype(np.uint8)
    n_points = int(np.count_nonzero(union))
    if n_points < 8:
        return False
    # The rectangle of the outer outline's points: the pixels' hull is theirs (and the
    # outline is a small part of the pixels, which minAreaRect would sort).
    outlines, _ = cv2.findContours(union, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    rect = cv2.minAreaRect(np.concatenate(outlines))
    w, h = rect[1]
    short, area = min(w, h) + 1.0, (w + 1.0) * (h + 1.0)
    if float(n_points) < fill * area or not 0.6 * short <= border_px <= 1.3 * short:
        return False
    # End to end: the line between the two centroids runs along the rectangle's long side.
    corners = cv2.boxPoints(rect)
    e1, e2 = corners[1] - corners[0], corners[2] - corners[1]
    long_axis = e1 if float(np.hypot(*e1)) >= float(np.hypot(*e2)) else e2
    ys_a, xs_a = np.nonzero(sub == a)
    ys_b, xs_b = np.nonzero(sub == b)
    d = np.array([xs_b.mean() - xs_a.mean(), ys_b.mean() - ys_a.mean()])
    norm = float(np.hypot(*d)) * float(np.hypot(*long_axis))
    return bool(norm > 0 and abs(float(d @ long_axis)) >= 0.8 * norm)


def _outline_px(mask: Mask) -> int:
    """Pixels of ``mask`` with a 4-neighbour outside it."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0) > 0
    return int(np.count_nonzero(mask & ~inner))


def split_by_height_edges(
    labels: I32,
    heights_m: F32,
    *,
    slope_m_per_px: float,
    min_area: int,
    min_part: float,
) -> I32:
    """Cut every piece along steep slopes of its height map (objects lying on or against one another).

    A step lower than the depth-jump threshold still shows as a steep slope of the
    3×3-median height (a wrench on a wrench, 4-6 mm; the valley between two lying bottles
    side by side). Where the Sobel slope exceeds ``slope_m_per_px`` (m per work pixel)
    the piece is cut; parts of at least ``min_area`` work pixels and ``min_part`` of the
    piece become pieces of their own when they reach the piece's outline (a mug's inside does
    not), and the cut band and the crumbs grow back into the
    nearest part. A lying cylinder is cut only along its outer rim (where its side falls
    away), which grows back, so a single object stays whole. Pixels with no depth are
    barriers (they lie along the steps).
    """
    n = int(labels.max())
    if n == 0:
        return labels
    valid = np.isfinite(heights_m)
    h = np.where(valid, heights_m, np.float32(0.0)).astype(np.float32)
    h = np.asarray(cv2.medianBlur(h, 3), dtype=np.float32)
    gx = cv2.Sobel(h, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(h, cv2.CV_32F, 0, 1, ksize=3)
    slope = cv2.magnitude(gx, gy) * np.float32(1.0 / 8.0)
    valid_core = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    # Missing depth is a barrier too: the sensor drops depth along the very steps that part objects.
    edge = ~valid_core | (slope > np.float32(slope_m_per_px))
    cross = np.ones((3, 3), np.uint8)
    out = labels.copy()
    next_label = n + 1
    changed = False
    for label, (bx0, by0, bx1, by1) in sorted(label_boxes(labels).items()):
        piece = labels[by0:by1, bx0:bx1] == label
        cut = cv2.erode((piece & ~edge[by0:by1, bx0:bx1]).astype(np.uint8), cross)
        total = int(np.count_nonzero(piece))
        n_parts, parts, stats, _ = cv2.connectedComponentsWithStats(cut, connectivity=4)
        if n_parts <= 2:
            continue
        areas = stats[:, cv2.CC_STAT_AREA]
        keep = [k for k in range(1, n_parts) if areas[k] >= max(min_area, min_part * total)]
        if len(keep) < 2:
            continue
        # A part inside the piece (a mug's inside below its rim) is no object of its own:
        # each part must reach the piece's outline over a share of its own outline.
        outside = np.pad(~piece, 1, constant_values=True)
        near_out = (cv2.dilate(outside.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)[1:-1, 1:-1]
        keep = [k for k in keep if np.count_nonzero((parts == k) & near_out) >= 0.2 * _outline_px(parts == k)]
        if len(keep) < 2:
            continue
        region = out[by0:by1, bx0:bx1]
        sub = np.zeros(piece.shape, dtype=np.int32)
        for k in keep:
            sub[parts == k] = k
        sub = propagate(sub, piece, max(piece.shape))
        region[piece] = 0
        for i, k in enumerate(keep):
            region[sub == k] = label if i == 0 else next_label
            if i:
                next_label += 1
        changed = True
    return drop_small(out, 1) if changed else out
