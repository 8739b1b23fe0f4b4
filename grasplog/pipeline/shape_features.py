"""Shape features of one instance mask and the depth under it, for the type classifier.

All features are scale-free ratios except the metric ones, whose names carry units.
Heights come from a plane fitted to the depth in a ring around the mask (the local
table), so they hold for oblique views as well as for a camera looking straight down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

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
    lab: npt.NDArray[np.float32] | None,
    angle_rad: float,
) -> tuple[float, float, float, float]:
    """Width ratio, height ratio, tone split and end ratio along the long axis (see :class:`ShapeFeatures`)."""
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
    inner = widths[1:-1]
    inner = inner[inner > 0]
    width_ratio = 1.0
    if inner.size >= 3:
        width_ratio = float(np.percentile(inner, 90) / max(np.percentile(inner, 20), 1.0))
    middle = max(float(np.median(widths[5:11])), 1.0)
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
        colours = lab[ys, xs]
        sums = np.stack(
            [np.bincount(bins, weights=colours[:, c], minlength=n_bins) for c in range(3)], axis=1
        )
        counts = widths
        for k in range(4, n_bins - 3):
            na, nb = counts[:k].sum(), counts[k:].sum()
            if na < 5 or nb < 5:
                continue
            delta = sums[:k].sum(axis=0) / na - sums[k:].sum(axis=0) / nb
            tone_split = max(tone_split, float(np.sqrt((delta * delta).sum())))
    return width_ratio, height_ratio, tone_split, end_ratio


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
    mv, mu = np.nonzero(mask & (depth_m > 0))
    zm = depth_m[mv, mu].astype(np.float64)
    nx, ny, nz = plane.normal
    along = (
        (mu * stride + x0 - intrinsics.cx) / intrinsics.fx * nx
        + (mv * stride + y0 - intrinsics.cy) / intrinsics.fy * ny
        + nz
    )
    heights[mv, mu] = (zm * along + plane.offset_m).astype(np.float32)
    return heights


def shape_features(
    mask: BoolMask,
    *,
    depth_m: npt.NDArray[np.float32] | None,
    intrinsics: CameraIntrinsics,
    color_rgb: npt.NDArray[np.uint8] | None = None,
    ring_px: int = 12,
    plane: TablePlane | None = None,
) -> ShapeFeatures:
    """The features of one full-frame mask; ``depth_m`` is depth in colour pixels (0 = missing).

    ``color_rgb`` is the colour frame (for the tone split), or None. ``plane`` is the
    table plane of the frame; without it, heights are taken above a plane fitted to the
    depth in a ring around the mask (wrong where the ring lies on other objects).
    """
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    area = int(np.count_nonzero(mask))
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
    heights_s = None
    if heights is not None:
        heights_s = np.asarray(
            cv2.resize(heights, (m8.shape[1], m8.shape[0]), interpolation=cv2.INTER_NEAREST), dtype=np.float32
        )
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
    lab = None
    if color_rgb is not None:
        crop_rgb = np.ascontiguousarray(color_rgb[y0:y1, x0:x1])
        if scale < 1.0:
            crop_rgb = np.asarray(
                cv2.resize(crop_rgb, (m8.shape[1], m8.shape[0]), interpolation=cv2.INTER_AREA), dtype=np.uint8
            )
        lab = np.asarray(cv2.cvtColor(crop_rgb, cv2.COLOR_RGB2LAB), dtype=np.float32)
        lab[:, :, 0] *= np.float32(100.0 / 255.0)
        lab[:, :, 1:] -= np.float32(128.0)
    # The colour profile uses the mask as it is (holes excluded); the width profile the outline.
    width_ratio, height_ratio, _, end_ratio = _axis_profiles(
        filled.astype(np.bool_), heights_s, None, angle_rad
    )
    tone_split = 0.0
    if lab is not None:
        _, _, tone_split, _ = _axis_profiles(m8.astype(np.bool_), None, lab, angle_rad)
    height_m = math.nan
    height_fill = 1.0
    length_m = math.nan
    if heights is not None:
        valid_h = heights[np.isfinite(heights)]
        if valid_h.size >= 5:
            height_m = float(np.percentile(valid_h, 95))
            if height_m > 0:
                height_fill = float(np.median(valid_h)) / height_m
    if depth_crop is not None:
        dsub = depth_crop[::stride, ::stride]
        z = dsub[crop[::stride, ::stride] & (dsub > 0)]
        if z.size:
            length_m = long_side / scale * float(np.median(z)) / intrinsics.fx
    return ShapeFeatures(
        area_px=area,
        elongation=float(elongation),
        circularity=float(circularity),
        solidity=float(solidity),
        thinness=float(thinness),
        hole_fraction=hole_area / filled_area,
        hole_offset=float(hole_offset),
        defect_depth=float(defect_depth),
        width_ratio=float(width_ratio),
        end_ratio=float(end_ratio),
        tone_split=float(tone_split),
        height_m=height_m,
        height_ratio=float(height_ratio),
        length_m=length_m,
        height_fill=height_fill,
    )
