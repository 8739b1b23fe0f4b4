"""The Cornell rectangle metric for parallel-jaw grasps in the image plane.

A grasp is a rectangle (DESIGN.md §3): centred on ``center_px``, its length is the
opening width along the closing axis ``angle_rad`` and its height is the jaw width. A
predicted grasp matches a ground-truth one when their closing axes differ by at most
30° (axes, so modulo π) and the rectangles' intersection over union exceeds 0.25
(Jiang, Moseson & Saxena 2011; Lenz et al. 2015).

The rectangles are intersected exactly (convex polygon clipping), not rasterised.
Benchmarks, the golden diff and reports share :func:`cornell_match` and :func:`rect_iou`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from grasplog.errors import InputError
from grasplog.types import FloatArray, normalize_angle_rad

__all__ = [
    "DEFAULT_MAX_ANGLE_RAD",
    "DEFAULT_MIN_IOU",
    "GraspRectangle",
    "angle_difference_rad",
    "as_rectangle",
    "cornell_match",
    "cornell_match_any",
    "rect_corners",
    "rect_iou",
]

#: Cornell's IoU threshold (strictly greater than).
DEFAULT_MIN_IOU: Final = 0.25
#: Cornell's angle tolerance (at most), radians.
DEFAULT_MAX_ANGLE_RAD: Final = math.radians(30.0)


@dataclass(frozen=True, slots=True)
class GraspRectangle:
    """A grasp rectangle in pixels.

    Attributes:
        center_px: Centre (u, v).
        angle_rad: Closing-axis direction from +u towards +v (any value; axes are mod π).
        length_px: Opening width along the closing axis.
        height_px: Jaw width across it.
    """

    center_px: tuple[float, float]
    angle_rad: float
    length_px: float
    height_px: float


def as_rectangle(grasp: Any) -> GraspRectangle:
    """A :class:`GraspRectangle` from any grasp-like value.

    Accepted: a GraspRectangle; anything with ``center_px``, ``angle_rad``, ``width_px``
    and ``jaw_px`` (a synthetic scene's ``GraspRect``); a :class:`grasplog.types.Grasp`,
    whose jaw height in pixels is ``jaw_m`` scaled by its own px/m ratio ``width_px /
    width_m``. That ratio is the image scale only for pinhole openings; a grasp whose
    opening was measured in 3-D (``grasp.opening = "metric"``) should be passed as a
    GraspRectangle with ``height_px = jaw_m · f / depth_m``.
    """
    if isinstance(grasp, GraspRectangle):
        return grasp
    try:
        center = (float(grasp.center_px[0]), float(grasp.center_px[1]))
        angle = float(grasp.angle_rad)
        length = float(grasp.width_px)
        if hasattr(grasp, "jaw_px"):
            height = float(grasp.jaw_px)
        else:
            width_m = float(grasp.width_m)
            if not (math.isfinite(width_m) and width_m > 0):
                msg = f"a grasp needs a positive width_m to size its jaw in pixels, got width_m={width_m}"
                raise InputError(msg)
            height = float(grasp.jaw_m) * length / width_m
    except (AttributeError, TypeError, IndexError, ValueError) as err:
        msg = (
            "expected a GraspRectangle, a grasp with center_px, angle_rad, width_px and jaw_px, "
            f"or a grasplog.types.Grasp; got {type(grasp).__name__} ({err})"
        )
        raise InputError(msg) from err
    return GraspRectangle(center_px=center, angle_rad=angle, length_px=length, height_px=height)


def rect_corners(rect: GraspRectangle) -> FloatArray:
    """The rectangle's 4 corners (px), counter-clockwise in a y-up frame, shape (4, 2)."""
    c, s = math.cos(rect.angle_rad), math.sin(rect.angle_rad)
    half_l, half_h = rect.length_px / 2.0, rect.height_px / 2.0
    axis = np.array([c, s]) * half_l
    side = np.array([-s, c]) * half_h
    center = np.array(rect.center_px, dtype=np.float64)
    return np.stack([center - axis - side, center + axis - side, center + axis + side, center - axis + side])


def _area(poly: FloatArray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _clip(subject: list[tuple[float, float]], clip: FloatArray) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: ``subject`` clipped by the convex polygon ``clip``."""
    # Orient the clip polygon so that "inside" is the left of each edge.
    signed = float(np.dot(clip[:, 0], np.roll(clip[:, 1], -1)) - np.dot(clip[:, 1], np.roll(clip[:, 0], -1)))
    edges = clip if signed > 0 else clip[::-1]
    output = subject
    n = len(edges)
    for i in range(n):
        if not output:
            break
        ax, ay = float(edges[i][0]), float(edges[i][1])
        bx, by = float(edges[(i + 1) % n][0]), float(edges[(i + 1) % n][1])

        def side(
            p: tuple[float, float], ax: float = ax, ay: float = ay, bx: float = bx, by: float = by
        ) -> float:
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)

        points, output = output, []
        for j, current in enumerate(points):
            previous = points[j - 1]
            s_cur, s_prev = side(current), side(previous)
            if s_cur >= 0:
                if s_prev < 0:
                    t = s_prev / (s_prev - s_cur)
                    output.append(
                        (
                            previous[0] + t * (current[0] - previous[0]),
                            previous[1] + t * (current[1] - previous[1]),
                        )
                    )
                output.append(current)
            elif s_prev >= 0:
                t = s_prev / (s_prev - s_cur)
                output.append(
                    (
                        previous[0] + t * (current[0] - previous[0]),
                        previous[1] + t * (current[1] - previous[1]),
                    )
                )
    return output


def rect_iou(pred: Any, truth: Any) -> float:
    """Intersection over union of two grasp rectangles (0..1); see :func:`as_rectangle`."""
    a, b = as_rectangle(pred), as_rectangle(truth)
    area_a = abs(a.length_px * a.height_px)
    area_b = abs(b.length_px * b.height_px)
    if not (math.isfinite(area_a) and math.isfinite(area_b)) or area_a <= 0 or area_b <= 0:
        return 0.0
    corners_a, corners_b = rect_corners(a), rect_corners(b)
    subject = [(float(x), float(y)) for x, y in corners_a]
    inter_poly = _clip(subject, corners_b)
    inter = _area(np.array(inter_poly, dtype=np.float64)) if len(inter_poly) >= 3 else 0.0
    union = area_a + area_b - inter
    return float(min(1.0, max(0.0, inter / union))) if union > 0 else 0.0


def angle_difference_rad(a_rad: float, b_rad: float) -> float:
    """Smallest difference between two closing axes (rad, 0..π/2; axes are mod π)."""
    return abs(normalize_angle_rad(a_rad - b_rad))


def cornell_match(
    pred: Any,
    truth: Any,
    *,
    min_iou: float = DEFAULT_MIN_IOU,
    max_angle_rad: float = DEFAULT_MAX_ANGLE_RAD,
) -> bool:
    """True when ``pred`` matches ``truth``: axes within 30° and IoU > 0.25.

    ``pred`` and ``truth`` are grasp-like values accepted by :func:`as_rectangle`.
    """
    a, b = as_rectangle(pred), as_rectangle(truth)
    if not all(math.isfinite(x) for x in (a.angle_rad, b.angle_rad, *a.center_px, *b.center_px)):
        return False
    if angle_difference_rad(a.angle_rad, b.angle_rad) > max_angle_rad:
        return False
    return rect_iou(a, b) > min_iou


def cornell_match_any(
    pred: Any,
    truths: Iterable[Any],
    *,
    min_iou: float = DEFAULT_MIN_IOU,
    max_angle_rad: float = DEFAULT_MAX_ANGLE_RAD,
) -> bool:
    """True when ``pred`` matches at least one of the ground-truth grasps (Cornell's rule)."""
    return any(cornell_match(pred, t, min_iou=min_iou, max_angle_rad=max_angle_rad) for t in truths)
