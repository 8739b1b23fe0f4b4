"""Shape features of one instance mask and the depth under it, for the type classifier.

All features are scale-free ratios except the metric ones, whose names carry units.
Heights come from a plane fitted to the depth in a ring around the mask (the local
table), so they hold for oblique views as well as for a camera looking straight down.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.order_stats import sorted_median, sorted_percentile
from grasplog.pipeline.tableplane import TablePlane, fit_plane_lsq, signed_distances_m
from grasplog.types import BoolMask, CameraIntrinsics

__all__ = ["ShapeFeatures", "shape_features"]

#: Crops larger than this (px, longer side) are downsampled before measuring shape.
_MAX_CROP_PX = 160


@dataclass(frozen=True, slots=True)
class ShapeFeatures:
    """What the classifier looks at.

    Attributes:
        area_px: Mask pixels.
        elongation: Long over short side of the minimum-area rectangle (≥ 1).
        circularity: 4π·area / perimeter² of the outer contour (1 for a disc).
        solidity: Filled area over convex hull area.
        thinness: Twice the largest inscribed radius over the rectangle's long side.
        hole_fraction: Area of the holes (≥ 1 % of the object each) over the filled area.
        hole_offset: Distance of the largest hole's centroid from the filled shape's
            centroid, over the shape's equivalent radius (0 = centred; 1 when no hole).
        defect_depth: Deepest convexity defect over the equivalent radius.
        width_ratio: Along the long axis, the wide part's width over the narrow part's
            (90th over 20th percentile of the per-slice width).
        end_ratio: The narrower end's width (the widest of the three end slices on each
            side) over the middle's median width: > 1 for a spanner with two heads.
        tone_split: The largest CIELAB ΔE between the mean colours of the two parts of
            the object cut across its long axis (each part ≥ 25 % of its length): a
            handle and a steel blade differ, a pen does not.
        height_m: The object's height above the local table (95th percentile, m);
            NaN without depth.
        height_ratio: Along the long axis, the mean height of the higher half over the
            lower half's (1 when unknown).
        height_fill: The median height over the mask over ``height_m``: near 1 for a
            solid top (a lying bottle), about 0.5 or less for an open one seen from above
            (a mug's inside); 1 without depth.
        length_m: The rectangle's long side at the object's depth (m); NaN without depth.
    """

    area_px: int
    elongation: float
    circularity: float
    solidity: float
    thinness: float
    hole_fraction: float
    hole_offset: float
    defect_depth: float
    width_ratio: float
    end_ratio: float
    tone_split: float
    height_m: float
    height_ratio: float
    length_m: float
    height_fill: float = 1.0


def _largest_contour(
    mask_u8: npt.NDArray[np.uint8],
) -> tuple[npt.NDArray[np.int32] | None, list[npt.NDArray[np.int32]]]:
    contours, hierarchy = cv2.findContours(mask_u8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours or hierarchy is None:
        return None, []
    hier = hierarchy[0]
    outers = [i for i in range(len(contours)) if hier[i][3] < 0]
    best = max(outers, key=lambda i: cv2.contourArea(contours[i]))
    holes = [np.asarray(contours[i], dtype=np.int32) for i in range(len(contours)) if hier[i][3] == best]
    return np.asarray(contours[best], dtype=np.int32), holes


def _axis_profiles(
    mask: BoolMask,
    heights: npt.NDArray[np.float32] | None,
    lab: npt.NDArray[np.uint8] | None,
    angle_rad: float,
    *,
    widths_wanted: bool = True,
) -> tuple[float, float, float, float]:
    """Width ratio, height ratio, tone split and end ratio along the long axis (see :class:`ShapeFeatures`).

    ``lab`` is OpenCV's 8-bit CIELAB of the crop. With ``widths_wanted`` False the width
    and end ratios are not computed (returned as 1).
    """
    ys, xs = np.nonzero(mask)
    if xs.size < 10:
        return 1.0, 1.0, 0.0, 1.0
    cx, cy = xs.mean(), ys.mean()
    along = (xs - cx) * math.cos(angle_rad) + (ys - cy) * math.sin(angle_rad)
    lo, hi = float(along.min()), float(along.max())
    n_bins = 16
    span = max(hi - lo, 1e-6)
    bins = np.minimum(((along - lo) / span * n_bins).astype(np.int64), n_bins - 1)
    widths = np.bincount(bins, minlength=n_bins).astype(np.float64)
    width_ratio = 1.0
    end_ratio = 1.0
    if widths_wanted:
        inner = widths[1:-1]
        inner = np.sort(inner[inner > 0])
        if inner.size >= 3:
            width_ratio = float(sorted_percentile(inner, 90) / max(sorted_percentile(inner, 20), 1.0))
        middle = max(float(sorted_median(np.sort(widths[5:11]))), 1.0)
        end_ratio = min(float(widths[:3].max()), float(widths[-3:].max())) / middle
    height_ratio = 1.0
    if heights is not None:
        h = heights[ys, xs]
        ok = np.isfinite(h)
        if np.count_nonzero(ok) >= 10:
            first = ok & (bins < n_bins // 2)
            second = ok & (bins >= n_bins // 2)
            if np.count_nonzero(first) >= 5 and np.count_nonzero(second) >= 5:
                h1 = max(float(np.mean(h[first])), 1e-4)
                h2 = max(float(np.mean(h[second])), 1e-4)
                height_ratio = max(h1, h2) / min(h1, h2)
    tone_split = 0.0
    if lab is not None:
        # CIELAB as L in [0, 100] and signed a, b, for the mask's pixels only.
        colours = lab[ys, xs].astype(np.float32)
        colours[:, 0] *= np.float32(100.0 / 255.0)
        colours[:, 1:] -= np.float32(128.0)
        tone_split = _tone_split(colours, bins, widths.tolist(), n_bins)
    return width_ratio, height_ratio, tone_split, end_ratio


def _tone_split(
    colours: npt.NDArray[np.float32], bins: npt.NDArray[np.int64], counts: list[float], n_bins: int
) -> float:
    """The largest ΔE between the mean colours before and after a cut at bin 4 .. n_bins - 4.

    The sums run in the order numpy's ``sums[:k].sum(axis=0)`` takes (row after row), in
    Python floats: a dozen rows are cheaper there than in numpy calls.
    """
    rows = np.stack(
        [np.bincount(bins, weights=colours[:, c], minlength=n_bins) for c in range(3)], axis=1
    ).tolist()
    best = 0.0
    for k in range(4, n_bins - 3):
        na, nb = sum(counts[:k]), sum(counts[k:])
        if na < 5 or nb < 5:
            continue
        a0, a1, a2 = rows[0]
        for r in rows[1:k]:
            a0, a1, a2 = a0 + r[0], a1 + r[1], a2 + r[2]
        b0, b1, b2 = rows[k]
        for r in rows[k + 1 :]:
            b0, b1, b2 = b0 + r[0], b1 + r[1], b2 + r[2]
        d0, d1, d2 = a0 / na - b0 / nb, a1 / na - b1 / nb, a2 / na - b2 / nb
        best = max(best, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
    return best


def _local_heights(
    mask: BoolMask,
    depth_m: npt.NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    *,
    x0: int,
    y0: int,
    ring_px: int,
    stride: int = 1,
) -> npt.NDArray[np.float32] | None:
    """Heights (m) above a plane fitted to the depth in a ring around the mask.

    ``mask`` and ``depth_m`` sample the frame every ``stride`` px from (x0, y0); the
    result has their shape, NaN outside the mask or without depth.
    """
    # Distance to the mask (linear time, unlike a large dilation kernel).
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3) * np.float32(stride)
    ring = (dist > 2.5) & (dist <= ring_px) & (depth_m > 0)
    if np.count_nonzero(ring) < 20:
        return None
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    rv, ru = np.nonzero(ring)
    zr = depth_m[rv, ru].astype(np.float64)
    pts = np.stack([(ru * stride + x0 - cx) / fx * zr, (rv * stride + y0 - cy) / fy * zr, zr], axis=1)
    normal = np.array([0.0, 0.0, 1.0])
    offset = 0.0
    for _ in range(3):
        normal, offset = fit_plane_lsq(pts)
        if offset < 0:
            normal, offset = -normal, -offset
        resid = np.abs(signed_distances_m(pts, normal, offset))
        keep = resid <= max(0.005, float(np.percentile(resid, 80)))
        if np.count_nonzero(keep) < 10:
            break
        pts = pts[keep]
    heights = np.full(depth_m.shape, np.nan, dtype=np.float32)
    mv, mu = np.nonzero(mask & (depth_m > 0))
    zm = depth_m[mv, mu].astype(np.float64)
    along = (mu * stride + x0 - cx) / fx * normal[0] + (mv * stride + y0 - cy) / fy * normal[1] + normal[2]
    heights[mv, mu] = (zm * along + offset).astype(np.float32)
    return heights


def _plane_heights(
    mask: BoolMask,
    depth_m: npt.NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    plane: TablePlane,
    *,
    x0: int,
    y0: int,
    stride: int,
) -> npt.NDArray[np.float32]:
    """Heights (m) above the frame's table plane of a strided crop; NaN off the mask or depth."""
    heights = np.full(depth_m.shape, np.nan, dtype=np.float32)
    measured = mask & (depth_m > 0)
    mv, mu = np.nonzero(measured)
    zm = depth_m[measured].astype(np.float64)  # row-major, as mv and mu
    nx, ny, nz = plane.normal
    # The ray terms per column and per row, then gathered: the same operations per pixel.
    rows, cols = depth_m.shape
    col_term = (np.arange(cols) * stride + x0 - intrinsics.cx) / intrinsics.fx * nx
    row_term = (np.arange(rows) * stride + y0 - intrinsics.cy) / intrinsics.fy * ny
    along = col_term[mu] + row_term[mv] + nz
    heights[measured] = (zm * along + plane.offset_m).astype(np.float32)
    return heights


def _mask_extent(
    mask: BoolMask, bbox_px: tuple[int, int, int, int] | None, area: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Indices of the mask's non-empty rows and columns, searched inside ``bbox_px`` when it holds the mask."""
    if bbox_px is not None:
        bx0, by0 = max(0, int(bbox_px[0])), max(0, int(bbox_px[1]))
        bx1, by1 = min(mask.shape[1], int(bbox_px[2])), min(mask.shape[0], int(bbox_px[3]))
        if bx1 > bx0 and by1 > by0:
            sub = mask[by0:by1, bx0:bx1]
            if int(np.count_nonzero(sub)) == area:
                return np.flatnonzero(sub.any(axis=1)) + by0, np.flatnonzero(sub.any(axis=0)) + bx0
    return np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))


def shape_features(
    mask: BoolMask,
    *,
    depth_m: npt.NDArray[np.float32] | None,
    intrinsics: CameraIntrinsics,
    color_rgb: npt.NDArray[np.uint8] | None = None,
    ring_px: int = 12,
    plane: TablePlane | None = None,
    bbox_px: tuple[int, int, int, int] | None = None,
    profiles_if: Callable[[ShapeFeatures], bool] | None = None,
) -> ShapeFeatures:
    """The features of one full-frame mask; ``depth_m`` is depth in colour pixels (0 = missing).

    ``color_rgb`` is the colour frame (for the tone split), or None. ``plane`` is the
    table plane of the frame; without it, heights are taken above a plane fitted to the
    depth in a ring around the mask (wrong where the ring lies on other objects).
    ``bbox_px`` (x0, y0, x1, y1; end exclusive), when given, is a box holding the whole
    mask: the mask's extent is then searched there only (a box that misses part of the
    mask is noticed and ignored).

    The profiles along the long axis (``width_ratio``, ``end_ratio``, ``tone_split``,
    ``height_ratio``) are the costly part. With ``profiles_if``, they are measured only
    when it returns True for the features without them (which hold 1, 1, 0, 1 there):
    a classifier that decides before looking at them need not pay for them.
    """
    area = int(np.count_nonzero(mask))
    rows, cols = _mask_extent(mask, bbox_px, area)
    if area < 5:
        return ShapeFeatures(area, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, math.nan, 1.0, math.nan)
    height, width = mask.shape
    x0, y0 = max(0, int(cols[0]) - ring_px - 3), max(0, int(rows[0]) - ring_px - 3)
    x1, y1 = min(width, int(cols[-1]) + ring_px + 4), min(height, int(rows[-1]) + ring_px + 4)
    crop = mask[y0:y1, x0:x1]
    heights = None
    depth_crop = None
    scale = min(1.0, _MAX_CROP_PX / max(crop.shape))
    stride = max(1, math.ceil(max(crop.shape) / _MAX_CROP_PX))
    if depth_m is not None:
        depth_crop = depth_m[y0:y1, x0:x1]
        heights = (
            _plane_heights(
                crop[::stride, ::stride],
                np.ascontiguousarray(depth_crop[::stride, ::stride]),
                intrinsics,
                plane,
                x0=x0,
                y0=y0,
                stride=stride,
            )
            if plane is not None
            else None
        )
        heights = (
            heights
            if heights is not None
            else _local_heights(
                crop[::stride, ::stride],
                np.ascontiguousarray(depth_crop[::stride, ::stride]),
                intrinsics,
                x0=x0,
                y0=y0,
                ring_px=ring_px,
                stride=stride,
            )
        )
    m8 = crop.astype(np.uint8)
    if scale < 1.0:
        size = (max(1, round(crop.shape[1] * scale)), max(1, round(crop.shape[0] * scale)))
        m8 = (cv2.resize(m8 * np.uint8(255), size, interpolation=cv2.INTER_AREA) > 127).astype(np.uint8)
    outer, holes = _largest_contour(m8)
    if outer is None or len(outer) < 3:
        return ShapeFeatures(area, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, math.nan, 1.0, math.nan)
    filled_area = max(float(cv2.contourArea(outer)), 1.0)
    perimeter = max(float(cv2.arcLength(outer, closed=True)), 1e-6)
    circularity = min(1.0, 4.0 * math.pi * filled_area / perimeter**2)
    hull = cv2.convexHull(outer)
    solidity = filled_area / max(float(cv2.contourArea(hull)), 1.0)
    (_, _), (rw, rh), rect_deg = cv2.minAreaRect(outer)
    long_side, short_side = max(rw, rh, 1.0), max(min(rw, rh), 1.0)
    elongation = long_side / short_side
    angle_rad = math.radians(rect_deg) + (0.0 if rw >= rh else math.pi / 2)
    filled = np.zeros_like(m8)
    cv2.drawContours(filled, [outer], -1, 1, thickness=-1)
    dist = cv2.distanceTransform(filled, cv2.DIST_L2, 3)
    thinness = 2.0 * float(dist.max()) / long_side
    eq_radius = math.sqrt(filled_area / math.pi)
    big_holes = [h for h in holes if cv2.contourArea(h) >= 0.01 * filled_area]
    hole_area = float(sum(cv2.contourArea(h) for h in big_holes))
    hole_offset = 1.0
    if big_holes:
        biggest = max(big_holes, key=cv2.contourArea)
        mh, mo = cv2.moments(biggest), cv2.moments(outer)
        if mh["m00"] > 0 and mo["m00"] > 0:
            dx = mh["m10"] / mh["m00"] - mo["m10"] / mo["m00"]
            dy = mh["m01"] / mh["m00"] - mo["m01"] / mo["m00"]
            hole_offset = math.hypot(dx, dy) / eq_radius
    defect_depth = 0.0
    hull_idx = cv2.convexHull(outer, returnPoints=False)
    if hull_idx is not None and len(hull_idx) > 3 and len(outer) > 3:
        try:
            defects = cv2.convexityDefects(outer, hull_idx)
        except cv2.error:
            defects = None
        if defects is not None and len(defects):
            defect_depth = float(np.asarray(defects).reshape(-1, 4)[:, 3].max()) / 256.0 / eq_radius
    height_m = math.nan
    height_fill = 1.0
    length_m = math.nan
    if heights is not None:
        valid_h = np.sort(heights[np.isfinite(heights)])
        if valid_h.size >= 5:
            height_m = float(sorted_percentile(valid_h, 95))
            if height_m > 0:
                height_fill = float(sorted_median(valid_h)) / height_m
    if depth_crop is not None:
        dsub = depth_crop[::stride, ::stride]
        z = np.sort(dsub[crop[::stride, ::stride] & (dsub > 0)])
        if z.size:
            length_m = long_side / scale * float(sorted_median(z)) / intrinsics.fx
    base = ShapeFeatures(
        area_px=area,
        elongation=float(elongation),
        circularity=float(circularity),
        solidity=float(solidity),
        thinness=float(thinness),
        hole_fraction=hole_area / filled_area,
        hole_offset=float(hole_offset),
        defect_depth=float(defect_depth),
        width_ratio=1.0,
        end_ratio=1.0,
        tone_split=0.0,
        height_m=height_m,
        height_ratio=1.0,
        length_m=length_m,
        height_fill=height_fill,
    )
    if profiles_if is not None and not profiles_if(base):
        return base
    heights_s = None
    if heights is not None:
        heights_s = np.asarray(
            cv2.resize(heights, (m8.shape[1], m8.shape[0]), interpolation=cv2.INTER_NEAREST), dtype=np.float32
        )
    lab = None
    if color_rgb is not None:
        crop_rgb = np.ascontiguousarray(color_rgb[y0:y1, x0:x1])
        if scale < 1.0:
            crop_rgb = np.asarray(
                cv2.resize(crop_rgb, (m8.shape[1], m8.shape[0]), interpolation=cv2.INTER_AREA), dtype=np.uint8
            )
        lab = np.asarray(cv2.cvtColor(crop_rgb, cv2.COLOR_RGB2LAB), dtype=np.uint8)
    # The colour profile uses the mask as it is (holes excluded); the width profile the outline.
    width_ratio, height_ratio, _, end_ratio = _axis_profiles(
        filled.view(np.bool_), heights_s, None, angle_rad
    )
    tone_split = 0.0
    if lab is not None:
        _, _, tone_split, _ = _axis_profiles(m8.view(np.bool_), None, lab, angle_rad, widths_wanted=False)
    return dataclasses.replace(
        base,
        width_ratio=float(width_ratio),
        end_ratio=float(end_ratio),
        tone_split=float(tone_split),
        height_ratio=float(height_ratio),
    )
