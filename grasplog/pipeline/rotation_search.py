"""Seed 002's rotation-search grasp angle (eqs. 15-22), on contour or hull points.

The object is turned about its centroid (eqs. 15, 16) in steps of ``step_deg`` through
90°; at each step the axis-aligned box of the turned object gives ``L_x(j)`` and
``L_y(j)`` (eqs. 17-20), the smaller is ``L_min(j)`` (eq. 21) and the step with the
smallest ``L_min`` wins (eq. 22). Its short side is the direction the jaws close
along: the result is that closing axis (DESIGN.md §3), not the turn angle.

Turning the convex hull's points gives the same boxes as turning the image (the box of
a set is the box of its hull) at a fraction of the cost: DESIGN.md §8 measured 42-63 ms
for 90 full-frame ``warpAffine`` calls against 0.065 ms on hull points. The image
version is :func:`rotation_search_warp`, kept as the seed-faithful baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from grasplog.errors import PipelineError
from grasplog.types import BoolMask, FloatArray, normalize_angle_rad

__all__ = [
    "RotationSearchResult",
    "hull_points",
    "rotation_search",
    "rotation_search_mask",
    "rotation_search_warp",
]


@dataclass(frozen=True, slots=True)
class RotationSearchResult:
    """The winning step of a rotation search.

    Attributes:
        angle_rad: Closing axis in the image, from +u towards +v, in [-π/2, π/2).
        width_px: The object's extent along the closing axis (``L_min``).
        length_px: Its extent across it (the other side of the winning box).
        center_px: Centroid (u, v) the object was turned about (eqs. 15, 16).
        box_center_px: Centre of the winning box in image pixels.
        turn_deg: The winning turn ``φ_g`` of eq. 22 (degrees).
    """

    angle_rad: float
    width_px: float
    length_px: float
    center_px: tuple[float, float]
    box_center_px: tuple[float, float]
    turn_deg: float


def _crop_box(mask: BoolMask, bbox_px: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    height, width = mask.shape
    if bbox_px is None:
        return 0, 0, width, height
    x0, y0, x1, y1 = bbox_px
    return max(0, int(x0)), max(0, int(y0)), min(width, int(x1)), min(height, int(y1))


def hull_points(mask: BoolMask, *, bbox_px: tuple[int, int, int, int] | None = None) -> FloatArray:
    """Convex-hull vertices (u, v) of a mask's pixels, float64 of shape (N, 2).

    Each pixel counts as its centre. ``bbox_px`` ``(x0, y0, x1, y1)``, when given, must
    enclose the mask: only that crop is read.
    """
    x0, y0, x1, y1 = _crop_box(mask, bbox_px)
    crop = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    if crop.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    contours, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 2), dtype=np.float64)
    points = np.concatenate([c.reshape(-1, 2) for c in contours], axis=0)
    hull = cv2.convexHull(points).reshape(-1, 2)
    return hull.astype(np.float64) + np.array([x0, y0], dtype=np.float64)


def rotation_search(
    points_px: FloatArray,
    *,
    center_px: tuple[float, float] | None = None,
    step_deg: float = 1.0,
    pixel_extent: bool = True,
) -> RotationSearchResult:
    """The rotation search of seed 002 eqs. 17-22 on points (u, v), e.g. :func:`hull_points`.

    Args:
        points_px: (N, 2) pixel coordinates of the object (hull or contour).
        center_px: Centroid to turn about (eqs. 15, 16); the points' mean when None.
        step_deg: Turn step; eq. 19 uses 1° steps ``j = 0..89``.
        pixel_extent: Count each pixel as a unit square (extent = max - min + 1), as the
            bounding box of a turned image does; False measures between centres.
    """
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
        msg = f"the rotation search needs finite object points, got {pts.shape[0]} points; check the object's mask"
        raise PipelineError(msg)
    if not step_deg > 0 or step_deg > 90:
        msg = f"step_deg must be in (0, 90], got {step_deg}"
        raise PipelineError(msg)
    center = (float(pts[:, 0].mean()), float(pts[:, 1].mean())) if center_px is None else center_px
    rel = pts - np.array(center)
    turns_deg = np.arange(0.0, 90.0, step_deg)
    turns = np.radians(turns_deg)
    cos_t, sin_t = np.cos(turns), np.sin(turns)
    # Point p turned by t: x' = cos t·x - sin t·y, y' = sin t·x + cos t·y.
    x_turned = rel[:, :1] * cos_t - rel[:, 1:] * sin_t
    y_turned = rel[:, :1] * sin_t + rel[:, 1:] * cos_t
    pad = 1.0 if pixel_extent else 0.0
    x_max, x_min = x_turned.max(axis=0), x_turned.min(axis=0)
    y_max, y_min = y_turned.max(axis=0), y_turned.min(axis=0)
    lx = x_max - x_min + pad  # eq. 19
    ly = y_max - y_min + pad  # eq. 20
    l_min = np.minimum(lx, ly)  # eq. 21
    j = int(np.argmin(l_min))  # eq. 22: the first of equal minima
    turn = float(turns[j])
    # The turned x axis is the image direction -t; the turned y axis is π/2 - t.
    if lx[j] <= ly[j]:
        angle, width, length = -turn, float(lx[j]), float(ly[j])
    else:
        angle, width, length = math.pi / 2 - turn, float(ly[j]), float(lx[j])
    # Centre of the winning box, turned back into the image.
    bx, by = (x_max[j] + x_min[j]) / 2.0, (y_max[j] + y_min[j]) / 2.0
    c, s = math.cos(turn), math.sin(turn)
    box_center = (center[0] + c * bx + s * by, center[1] - s * bx + c * by)
    return RotationSearchResult(
        angle_rad=normalize_angle_rad(angle),
        width_px=width,
        length_px=length,
        center_px=(float(center[0]), float(center[1])),
        box_center_px=(float(box_center[0]), float(box_center[1])),
        turn_deg=float(turns_deg[j]),
    )


def rotation_search_mask(
    mask: BoolMask, *, bbox_px: tuple[int, int, int, int] | None = None, step_deg: float = 1.0
) -> RotationSearchResult:
    """:func:`rotation_search` on a mask's hull, turned about the mask's pixel centroid.

    ``bbox_px`` ``(x0, y0, x1, y1)``, when given, must enclose the mask: only that crop is read.
    """
    x0, y0, x1, y1 = _crop_box(mask, bbox_px)
    rows, cols = np.nonzero(mask[y0:y1, x0:x1])
    if rows.size == 0:
        msg = "the rotation search needs a non-empty mask, got an empty one"
        raise PipelineError(msg)
    center = (float(cols.mean()) + x0, float(rows.mean()) + y0)
    return rotation_search(hull_points(mask, bbox_px=(x0, y0, x1, y1)), center_px=center, step_deg=step_deg)


def rotation_search_warp(mask: BoolMask, *, step_deg: float = 1.0) -> RotationSearchResult:
    """The seed-faithful version: 90 full-frame ``warpAffine`` turns of the binary image.

    Slow on purpose (the benchmark's baseline); same result as :func:`rotation_search_mask`
    up to the resampling of the turned image.
    """
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        msg = "the rotation search needs a non-empty mask, got an empty one"
        raise PipelineError(msg)
    center = (float(cols.mean()), float(rows.mean()))
    image = np.ascontiguousarray(mask, dtype=np.uint8) * np.uint8(255)
    height, width = image.shape
    best: tuple[float, float, float, float] | None = None  # (l_min, turn_deg, lx, ly)
    for turn_deg in np.arange(0.0, 90.0, step_deg):
        # OpenCV's positive angle turns the image counter-clockwise on screen (v down),
        # which is the turn by -angle in (u, v); pass -turn to match rotation_search.
        matrix = cv2.getRotationMatrix2D(center, -float(turn_deg), 1.0)
        turned = cv2.warpAffine(image, matrix, (width, height), flags=cv2.INTER_NEAREST)
        _, _, box_w, box_h = cv2.boundingRect(turned)
        step_min = float(min(box_w, box_h))
        if best is None or step_min < best[0]:
            best = (step_min, float(turn_deg), float(box_w), float(box_h))
    if best is None:
        msg = f"step_deg must be in (0, 90], got {step_deg}"
        raise PipelineError(msg)
    l_min, best_turn_deg, lx, ly = best
    turn = math.radians(best_turn_deg)
    angle = -turn if lx <= ly else math.pi / 2 - turn
    return RotationSearchResult(
        angle_rad=normalize_angle_rad(angle),
        width_px=l_min,
        length_px=max(lx, ly),
        center_px=center,
        box_center_px=center,
        turn_deg=best_turn_deg,
    )
