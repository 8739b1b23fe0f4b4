"""Per-category grasp rules of seed 000 (§II.C) and the rotation-search rule of seed 002.

Every rule looks at one object's mask crop and returns a :class:`RuleGrasp`: the grasp
centre (colour pixels), the closing axis (DESIGN.md §3: from +u towards +v, in
[-π/2, π/2); a rule that finds the object's long edge adds π/2) and the opening the
jaws need along that axis (pixels).

- ``long.lsd``: LSD line segments on the object's outline (cropped to the object; pieces
  of one slanted edge joined). The object's two sides: of the ``pair_candidates``
  longest edges, the pair parallel to each other (within 15°) on different lines with
  the largest summed length between whose lines the whole object lies, running along at
  least half their distance (a bottle's or pen's two sides; on a partly hidden bottle
  its base edge or an occluder's cut can be the single longest edge, an occluder's two
  cuts are parallel with object pixels beyond them, and its base and cap edges are far
  apart for their length); else the longest edge and its longest parallel partner;
  the grasp centre is the middle of their union, halfway between them. With no parallel
  pair the seed's rule applies: the two longest edges, their intersection (or the middle
  of their midpoints when nearly parallel). The closing axis is their mean direction + π/2.
- ``circle.inner_contour``: the inner contour of a hollow circle (the boundary of the
  mask's hole, which is where Canny's inner edge lies on a binary mask) or the outer
  contour of a solid one; its circumscribed rectangle's centre is the grasp centre; the
  closing axis is a straight line fitted to the object's contour + π/2.
- ``columnar.lsd``: as ``long.lsd`` on a bottle's sides.
- ``columnar.handle``: the handle is what an opening removes from the mug's body; the
  grasp centre is the handle's centre and the closing axis crosses the handle, at
  π/2 from the body → handle direction; the opening is at most the largest disc inside
  the handle (seen obliquely, the loop's side face widens its outline). With the colour
  crop, the handle's pixels that look like the table around the object (CIELAB distance)
  are not the handle: a mask that fills the loop's hole would otherwise centre the grasp
  in the hole; the centre is then on the nearest handle pixel.
- ``blade.quadrant``: the object's principal axis splits it into a grasp part and a
  blade (the grasp part lies in the wider half unless configured otherwise); the grasp
  centre is the grasp part's centre and the angle is that of the blade-centre →
  grasp-centre line resolved by quadrant (``atan2``) + π/2. ``blade.middle``: a
  round-grasp object (wrench, screw) is held at the middle of its length.
- ``rotation_search``: seed 002 eqs. 15-22 on the hull, about the mask's centroid.
- :func:`visible_body_center` (after a long or plain columnar rule): an object partly
  hidden by another (a bottle crossed by one lying on it) has a mask in pieces; the
  jaws can only close where its body is seen whole, so a centre whose jaws' band is not
  on the full-width body moves to the middle of the longest visible run of full-width
  body (``+visible``), the closing axis kept across the body.
- :func:`curvature_axis` (before that, on a plain columnar object): a lying cylinder's
  height changes across its axis, not along it; the strongest curvature of a quadratic
  fitted to its depth (:func:`depth_curvature`) turns a rule's axis that is far from it
  (``+curvature``): a short visible piece of a partly hidden bottle has no long sides.

A rule that cannot work on its input (LSD finding no segment, a mug with no handle
visible) returns None and the caller falls back to ``rotation_search``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.rotation_search import rotation_search
from grasplog.types import BoolMask, FloatArray, normalize_angle_rad

__all__ = [
    "BladeGraspPart",
    "DepthCurvature",
    "ObjectView",
    "RuleGrasp",
    "blade_quadrant",
    "circle_inner_contour",
    "curvature_axis",
    "depth_curvature",
    "line_segments",
    "long_lsd",
    "mug_handle",
    "object_coloured",
    "object_view",
    "opening_along",
    "rotation_search_rule",
    "visible_body_center",
]

BladeGraspPart = Literal["wider", "narrower"]

_HALF_PI = math.pi / 2


@dataclass(frozen=True, slots=True)
class RuleGrasp:
    """What a rule found: centre (px), closing axis (rad), opening along it (px), rule name.

    ``body_px`` is the distance between the object's two sides when the rule found them
    (``long.lsd``'s side pair, px along the closing axis), NaN otherwise.
    """

    center_px: tuple[float, float]
    angle_rad: float
    width_px: float
    rule: str
    quality: float = 1.0
    body_px: float = math.nan


@dataclass(frozen=True, slots=True, eq=False)
class ObjectView:
    """One object's mask, cropped with a margin, and where the crop sits in the image.

    Attributes:
        mask_u8: The crop, 255 inside the object and 0 outside (uint8, contiguous).
        origin_px: Image pixel (u, v) of the crop's top-left pixel.
        points_px: (N, 2) crop coordinates (u, v) of the object's pixels, float64.
        centroid_px: The object's pixel centroid in crop coordinates (seed 002 eqs. 15-16).
        jaw_px: Jaw width in pixels at the object's depth (the grasp rectangle's height).
        rgb_px: The colour frame's pixels in the same crop (H×W×3 uint8 RGB), or None.
    """

    mask_u8: Any
    origin_px: tuple[int, int]
    points_px: FloatArray
    centroid_px: tuple[float, float]
    jaw_px: float
    rgb_px: Any = None

    def to_image(self, uv: tuple[float, float]) -> tuple[float, float]:
        """Crop coordinates → image pixel coordinates."""
        return (float(uv[0] + self.origin_px[0]), float(uv[1] + self.origin_px[1]))


def object_view(
    mask: BoolMask,
    *,
    bbox_px: tuple[int, int, int, int],
    jaw_px: float,
    margin_px: int = 4,
    rgb: npt.NDArray[np.uint8] | None = None,
) -> ObjectView | None:
    """The crop of ``mask`` around ``bbox_px`` (x0, y0 inclusive, x1, y1 exclusive); None when empty.

    ``rgb`` (the H×W×3 colour frame, RGB) is cropped alongside for the rules that look at colour.
    """
    height, width = mask.shape
    x0, y0 = max(0, int(bbox_px[0]) - margin_px), max(0, int(bbox_px[1]) - margin_px)
    x1, y1 = min(width, int(bbox_px[2]) + margin_px), min(height, int(bbox_px[3]) + margin_px)
    if x1 <= x0 or y1 <= y0:
        return None
    crop = mask[y0:y1, x0:x1]
    rows, cols = np.nonzero(crop)
    if rows.size == 0:
        return None
    mask_u8 = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    mask_u8[rows, cols] = 255
    points = np.column_stack((cols, rows)).astype(np.float64)
    return ObjectView(
        mask_u8=mask_u8,
        origin_px=(x0, y0),
        points_px=points,
        centroid_px=(float(cols.mean()), float(rows.mean())),
        jaw_px=max(1.0, float(jaw_px)),
        rgb_px=None if rgb is None else np.ascontiguousarray(rgb[y0:y1, x0:x1]),
    )


def opening_along(
    points_px: FloatArray, *, center_px: tuple[float, float], angle_rad: float, jaw_px: float
) -> tuple[tuple[float, float], float]:
    """The opening (px) the jaws need along ``angle_rad`` through ``center_px``, and the centred point.

    Only the object's pixels within the jaws' band (``|offset across the axis| ≤
    jaw_px / 2``) count; the centre is moved along the closing axis to the middle of
    their extent so that both jaws reach the object together. Every pixel is a unit
    square (extent = max - min + 1).
    """
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rel_u = points_px[:, 0] - center_px[0]
    rel_v = points_px[:, 1] - center_px[1]
    along = rel_u * c + rel_v * s
    across = -rel_u * s + rel_v * c
    band = np.abs(across) <= max(0.5, jaw_px / 2.0)
    if not band.any():
        band = np.abs(across) <= float(np.min(np.abs(across))) + 0.5
    low, high = float(along[band].min()), float(along[band].max())
    mid = (low + high) / 2.0
    centred = (center_px[0] + mid * c, center_px[1] + mid * s)
    return centred, high - low + 1.0


def _finish(
    view: ObjectView, center: tuple[float, float], angle_rad: float, rule: str, *, body_px: float = math.nan
) -> RuleGrasp:
    angle = normalize_angle_rad(angle_rad)
    centred, width = opening_along(view.points_px, center_px=center, angle_rad=angle, jaw_px=view.jaw_px)
    return RuleGrasp(
        center_px=view.to_image(centred), angle_rad=angle, width_px=width, rule=rule, body_px=body_px
    )


def _merge_collinear(segs: FloatArray, *, angle_tol_rad: float, offset_px: float) -> FloatArray:
    """Join segments on one line (a slanted edge's pixel staircase splits it) into one each.

    Plain float arithmetic on Python lists: the segments are few and numpy's per-call cost
    on 2-vectors would dominate.
    """
    # Each group: [ax, ay, bx, by, direction, unit_x, unit_y].
    groups: list[list[float]] = []

    def group_of(ax: float, ay: float, bx: float, by: float) -> list[float]:
        dx, dy = bx - ax, by - ay
        norm = max(1e-9, math.hypot(dx, dy))
        return [ax, ay, bx, by, math.atan2(dy, dx), dx / norm, dy / norm]

    for px, py, qx, qy in np.asarray(segs, dtype=np.float64).reshape(-1, 4).tolist():
        direction = math.atan2(qy - py, qx - px)
        for i, (ax, ay, bx, by, g_dir, ux, uy) in enumerate(groups):
            # |normalize_angle_rad(direction - g_dir)| > tol, inlined (the hot loop).
            wrapped = math.fmod(direction - g_dir + _HALF_PI, math.pi)
            if abs((wrapped + math.pi if wrapped < 0 else wrapped) - _HALF_PI) > angle_tol_rad:
                continue
            # Offsets of p and q from the group's line (its normal is (-uy, ux)).
            if max(abs(-(px - ax) * uy + (py - ay) * ux), abs(-(qx - ax) * uy + (qy - ay) * ux)) > offset_px:
                continue
            along = (
                0.0,
                (bx - ax) * ux + (by - ay) * uy,
                (px - ax) * ux + (py - ay) * uy,
                (qx - ax) * ux + (qy - ay) * uy,
            )
            low, high = min(along), max(along)
            groups[i] = group_of(ax + low * ux, ay + low * uy, ax + high * ux, ay + high * uy)
            break
        else:
            groups.append(group_of(px, py, qx, qy))
    return np.array([g[:4] for g in groups], dtype=np.float64).reshape(-1, 4)


def line_segments(mask_u8: Any, lsd: Any, *, merge: bool = True, max_merge: int = 64) -> FloatArray:
    """LSD segments (x0, y0, x1, y1) of a mask crop, longest first, shape (N, 4).

    With ``merge``, segments on one line (within 3° and 1.5 px) are joined first: LSD
    cuts a slightly slanted edge into pieces at the steps of its pixel staircase. Only
    the ``max_merge`` longest pieces are merged and returned.
    """
    lines = lsd.detect(mask_u8)[0]
    if lines is None:
        return np.zeros((0, 4), dtype=np.float64)
    segs = _longest_first(np.asarray(lines, dtype=np.float64).reshape(-1, 4))
    if merge:
        # Only the longest pieces can make the longest edges; capping them bounds the cost.
        segs = _longest_first(
            _merge_collinear(segs[:max_merge], angle_tol_rad=math.radians(3.0), offset_px=1.5)
        )
    return segs


def _longest_first(segs: FloatArray) -> FloatArray:
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    # Longest first; ties broken by coordinates so the order never depends on LSD's.
    order = np.lexsort((segs[:, 3], segs[:, 2], segs[:, 1], segs[:, 0], -lengths))
    return np.asarray(segs[order], dtype=np.float64)


def _axis_mean(a_rad: float, b_rad: float) -> float:
    """Mean of two undirected axes (mod π)."""
    return 0.5 * math.atan2(
        math.sin(2 * a_rad) + math.sin(2 * b_rad), math.cos(2 * a_rad) + math.cos(2 * b_rad)
    )


def _intersection(seg_a: FloatArray, seg_b: FloatArray) -> tuple[float, float] | None:
    p, r = seg_a[:2], seg_a[2:] - seg_a[:2]
    q, s = seg_b[:2], seg_b[2:] - seg_b[:2]
    denom = float(r[0] * s[1] - r[1] * s[0])
    if abs(denom) < 1e-9:
        return None
    t = float((q - p)[0] * s[1] - (q - p)[1] * s[0]) / denom
    point = p + t * r
    return (float(point[0]), float(point[1]))


def _between_share(
    points: FloatArray, first: FloatArray, second: FloatArray, *, tol_px: float = 2.0
) -> tuple[float, float]:
    """Two parallel segments as an object's sides: (the share of its pixels between their
    lines (± ``tol_px``), their joint length along the lines / the lines' distance)."""
    a = math.atan2(first[3] - first[1], first[2] - first[0])
    b = math.atan2(second[3] - second[1], second[2] - second[0])
    axis = _axis_mean(a, b)
    c, s = math.cos(axis), math.sin(axis)
    line_1 = float(-(first[0] + first[2]) * s + (first[1] + first[3]) * c) / 2.0
    line_2 = float(-(second[0] + second[2]) * s + (second[1] + second[3]) * c) / 2.0
    low, high = min(line_1, line_2) - tol_px, max(line_1, line_2) + tol_px
    across = -points[:, 0] * s + points[:, 1] * c
    inside = int(np.count_nonzero((across >= low) & (across <= high)))
    along = [float(x) * c + float(y) * s for x, y in (first[:2], first[2:], second[:2], second[2:])]
    span = max(along) - min(along)
    return inside / max(1, int(points.shape[0])), span / max(1e-9, abs(line_1 - line_2))


def _side_pair(
    segs: FloatArray,
    lengths: FloatArray,
    *,
    points: FloatArray,
    parallel_deg: float,
    min_between: float = 0.85,
    min_span_ratio: float = 0.5,
) -> tuple[int, int] | None:
    """Indices (longer, shorter) of the object's two sides among ``segs`` (longest first), or None.

    The sides are the parallel pair on two lines (≥ 2 px apart) with the largest summed
    length between whose lines lies the whole object (at least ``min_between`` of its
    pixels) and that run along at least ``min_span_ratio`` of their distance: an object
    of constant section is bounded by its sides, while the base edge of a partly hidden
    bottle, the straight cuts an occluder leaves across it and its shoulder are parallel
    too but have object pixels beyond them, and its two ends (base and cap, the body
    hidden between) are far apart for their length.
    """
    pairs: list[tuple[float, int, int]] = []
    tol = math.radians(parallel_deg)
    directions = np.arctan2(segs[:, 3] - segs[:, 1], segs[:, 2] - segs[:, 0])
    for i in range(segs.shape[0]):
        a = float(directions[i])
        normal = np.array([-math.sin(a), math.cos(a)])
        for j in range(i + 1, segs.shape[0]):
            if abs(normalize_angle_rad(a - float(directions[j]))) > tol:
                continue
            offsets = (segs[j, :2] - segs[i, :2]) @ normal, (segs[j, 2:] - segs[i, :2]) @ normal
            if min(abs(float(offsets[0])), abs(float(offsets[1]))) < 2.0:
                continue
            pairs.append((-float(lengths[i] + lengths[j]), i, j))
    for _, i, j in sorted(pairs):
        share, span_ratio = _between_share(points, segs[i], segs[j])
        if share >= min_between and span_ratio >= min_span_ratio:
            return (i, j)
    return None


def _longest_partner(segs: FloatArray, *, parallel_deg: float) -> tuple[int, int] | None:
    """(0, index) of the longest edge's partner: the longest other edge parallel to it on another line."""
    a = math.atan2(segs[0, 3] - segs[0, 1], segs[0, 2] - segs[0, 0])
    normal = np.array([-math.sin(a), math.cos(a)])
    for k in range(1, segs.shape[0]):
        seg = segs[k]
        b = math.atan2(seg[3] - seg[1], seg[2] - seg[0])
        if abs(normalize_angle_rad(a - b)) > math.radians(parallel_deg):
            continue
        offsets = (seg[:2] - segs[0, :2]) @ normal, (seg[2:] - segs[0, :2]) @ normal
        if min(abs(float(offsets[0])), abs(float(offsets[1]))) >= 2.0:
            return (0, k)
    return None


def long_lsd(
    view: ObjectView,
    *,
    lsd: Any,
    rule: str = "long.lsd",
    min_length_ratio: float = 0.3,
    parallel_deg: float = 15.0,
    pair_candidates: int = 8,
    body_bounded: float = 0.95,
) -> RuleGrasp | None:
    """Seed 000's long-object rule on the outline's LSD segments: its two sides, else the two longest.

    None when fewer than two segments are found or the longest is shorter than
    ``min_length_ratio`` of the object's longest extent (no straight long edge: a
    standing bottle seen from above). The sides' distance is reported as the body's
    width (``RuleGrasp.body_px``) when at least ``body_bounded`` of the object lies
    between them: all of a bottle (its body is its widest part), less of a thin tool (a
    hex key's short arm, a pen's clip stick out of its shaft).
    """
    segs = line_segments(view.mask_u8, lsd)
    if segs.shape[0] < 2:
        return None
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    extent = float(np.ptp(view.points_px[:, 0]) + 1.0), float(np.ptp(view.points_px[:, 1]) + 1.0)
    if lengths[0] < min_length_ratio * math.hypot(*extent):
        return None
    # The object's sides: the parallel pair on two lines with the largest summed length
    # (a bottle's two sides, not its base edge and an occluder's cut); else the two
    # longest edges (seed 000).
    sample = view.points_px[:: max(1, view.points_px.shape[0] // 1500)]
    pair = _longest_partner(segs, parallel_deg=parallel_deg)
    if pair is not None:
        # The longest edge's partner, unless the object lies beyond them (an L's short arm
        # may: 3/4 of it between them is enough here).
        share, span_ratio = _between_share(sample, segs[pair[0]], segs[pair[1]])
        if share < 0.75 or span_ratio < 0.5:
            pair = (
                _side_pair(
                    segs[:pair_candidates],
                    lengths[:pair_candidates],
                    points=sample,
                    parallel_deg=parallel_deg,
                )
                or pair
            )
    else:
        pair = _side_pair(
            segs[:pair_candidates], lengths[:pair_candidates], points=sample, parallel_deg=parallel_deg
        )
    if pair is not None:
        first, partner = segs[pair[0]], segs[pair[1]]
        a = math.atan2(first[3] - first[1], first[2] - first[0])
        b = math.atan2(partner[3] - partner[1], partner[2] - partner[0])
        edge_axis = _axis_mean(a, b)
        unit = np.array([math.cos(edge_axis), math.sin(edge_axis)])
        normal = np.array([-unit[1], unit[0]])
        ends = np.stack([first[:2], first[2:], partner[:2], partner[2:]])
        along = ends @ unit
        # The middle of both sides' union along the axis, halfway between the two lines.
        mid_along = (float(along.min()) + float(along.max())) / 2.0
        across_ends = ends @ normal
        mid_across = float(across_ends.mean())
        point = mid_along * unit + mid_across * normal
        # The sides' distance is the body's width when the whole object lies between them.
        sides_px = abs(float(across_ends[:2].mean() - across_ends[2:].mean())) + 1.0
        bounded = _between_share(sample, first, partner)[0] >= body_bounded
        return _finish(
            view,
            (float(point[0]), float(point[1])),
            edge_axis + math.pi / 2,
            rule,
            body_px=sides_px if bounded else math.nan,
        )
    first, second = segs[0], segs[1]
    a = math.atan2(first[3] - first[1], first[2] - first[0])
    b = math.atan2(second[3] - second[1], second[2] - second[0])
    edge_axis = _axis_mean(a, b)
    center: tuple[float, float] | None = None
    if abs(normalize_angle_rad(a - b)) > math.radians(parallel_deg):
        center = _intersection(first, second)
        height, width = view.mask_u8.shape
        if center is not None and not (0 <= center[0] < width and 0 <= center[1] < height):
            center = None
    if center is None:
        mids = (first[:2] + first[2:] + second[:2] + second[2:]) / 4.0
        center = (float(mids[0]), float(mids[1]))
    return _finish(view, center, edge_axis + math.pi / 2, rule)


def circle_inner_contour(view: ObjectView, *, rule: str = "circle.inner_contour") -> RuleGrasp:
    """Seed 000's circle rule: centre of the inner contour's circumscribed rectangle.

    The inner contour is the largest hole of the mask (hollow circles: tape, washer,
    nut); a solid circle uses its outer contour. The closing axis is a line fitted to
    the outer contour (``cv2.fitLine``, L2) + π/2.
    """
    contours, hierarchy = cv2.findContours(view.mask_u8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    outer = [c for c, h in zip(contours, hierarchy[0], strict=True) if h[3] < 0]
    holes = [c for c, h in zip(contours, hierarchy[0], strict=True) if h[3] >= 0]
    outer_main = max(outer, key=lambda c: (cv2.contourArea(c), len(c)))
    chosen = outer_main
    name = rule
    if holes:
        hole = max(holes, key=lambda c: (cv2.contourArea(c), len(c)))
        if cv2.contourArea(hole) >= 4.0:
            chosen = hole
        else:
            name = rule + ".solid"
    else:
        name = rule + ".solid"
    x, y, w, h = cv2.boundingRect(chosen)
    center = (x + (w - 1) / 2.0, y + (h - 1) / 2.0)
    vx, vy, _, _ = cv2.fitLine(
        outer_main.reshape(-1, 1, 2).astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01
    ).ravel()
    edge_axis = math.atan2(float(vy), float(vx))
    return _finish(view, center, edge_axis + math.pi / 2, name)


def mug_handle(
    view: ObjectView,
    *,
    body_kernel_ratio: float = 0.5,
    rule: str = "columnar.handle",
) -> RuleGrasp | None:
    """Seed 000's mug rule: grasp the handle across, at π/2 from the body → handle line.

    The body is the mask opened with a disc of ``body_kernel_ratio`` × the mask's
    largest inscribed radius (by distance transforms, so any radius costs the same); the handle is the largest piece the opening removed. None
    when no piece of at least 2 % of the mask is left (the handle is hidden).
    """
    # Close hairline gaps first (a rim's edge drawn through the mask would cut a ring off
    # the body, and the ring would pass for the handle).
    mask = np.asarray(
        cv2.morphologyEx(view.mask_u8, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))),
        dtype=np.uint8,
    )
    area = float(view.points_px.shape[0])
    # The body's width is its largest inscribed disc (an oblique mug is a disc and its side).
    inside = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_5)
    radius = max(1.0, body_kernel_ratio * float(inside.max()))
    # Opening by a disc of that radius, at any radius in O(pixels): erode = farther than
    # the radius from the outside, dilate = within the radius of what is left.
    core = np.where(inside > radius, 0, 255).astype(np.uint8)
    if core.all():
        return None
    body = np.where(cv2.distanceTransform(core, cv2.DIST_L2, cv2.DIST_MASK_5) <= radius, 255, 0).astype(
        np.uint8
    )
    body &= mask
    grown = cv2.dilate(body, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    rest = cv2.bitwise_and(mask, cv2.bitwise_not(grown))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
    if count <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[best, cv2.CC_STAT_AREA] < 0.02 * area:
        return None
    body_rows, body_cols = np.nonzero(body)
    body_center = (float(body_cols.mean()), float(body_rows.mean()))
    piece = labels == best
    if view.rgb_px is not None:
        piece = object_coloured(view.rgb_px, mask=view.mask_u8 > 0, body=body > 0, piece=piece)
    rows, cols = np.nonzero(piece)
    handle_center = (float(cols.mean()), float(rows.mean()))
    radial = math.atan2(handle_center[1] - body_center[1], handle_center[0] - body_center[0])
    handle_points = np.column_stack((cols, rows)).astype(np.float64)
    angle = normalize_angle_rad(radial + math.pi / 2)
    centred, width = opening_along(
        handle_points, center_px=handle_center, angle_rad=angle, jaw_px=view.jaw_px
    )
    handle_u8 = np.where(piece, 255, 0).astype(np.uint8)
    depth_in = cv2.distanceTransform(handle_u8, cv2.DIST_L2, 5)
    # The middle of a loop's opening is its hole: hold the handle itself, at the pixel of
    # its ridge (at least half its thickness from its outline) nearest to that middle, so
    # that a mask a pixel or two loose around the handle still puts the jaws on it.
    u, v = round(centred[0]), round(centred[1])
    ridge_depth = 0.5 * float(depth_in.max())
    if not (0 <= v < piece.shape[0] and 0 <= u < piece.shape[1] and depth_in[v, u] >= ridge_depth):
        ridge = handle_points[depth_in[rows, cols] >= ridge_depth]
        nearest = int(np.argmin((ridge[:, 0] - centred[0]) ** 2 + (ridge[:, 1] - centred[1]) ** 2))
        centred = (float(ridge[nearest, 0]), float(ridge[nearest, 1]))
    # Seen obliquely, the loop's side face widens the handle's outline; its thickness is
    # at most the largest disc inside it.
    inscribed = 2.0 * float(depth_in.max()) + 1.0
    return RuleGrasp(
        center_px=view.to_image(centred), angle_rad=angle, width_px=min(width, inscribed), rule=rule
    )


def object_coloured(
    rgb: npt.NDArray[np.uint8],
    *,
    mask: BoolMask,
    body: BoolMask,
    piece: BoolMask,
    min_share: float = 0.25,
) -> BoolMask:
    """The pixels of ``piece`` whose colour is nearer the body's than the surroundings'.

    Colours are CIELAB; the body's is the median over ``body``, the surroundings' the
    median over the crop's pixels outside ``mask`` (the table around the object and seen
    through its holes). ``piece`` is returned unchanged when the crop has nothing outside
    the mask, or when fewer than ``min_share`` of its pixels would be kept (an object the
    colour of its table: colour cannot tell them apart).
    """
    outside = ~mask
    if not outside.any() or not body.any():
        return piece
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    body_lab = np.median(lab[body], axis=0)
    outside_lab = np.median(lab[outside], axis=0)
    to_body = np.sum((lab - body_lab) ** 2, axis=2)
    to_outside = np.sum((lab - outside_lab) ** 2, axis=2)
    kept: BoolMask = np.asarray(piece & (to_body <= to_outside), dtype=np.bool_)
    if np.count_nonzero(kept) < min_share * np.count_nonzero(piece):
        return piece
    return kept


def _principal_axis(points: FloatArray, center: tuple[float, float]) -> float:
    rel = points - np.array(center)
    cov = rel.T @ rel / max(1, points.shape[0])
    return 0.5 * math.atan2(2.0 * float(cov[0, 1]), float(cov[0, 0] - cov[1, 1]))


def _slice_widths(along: FloatArray, across: FloatArray) -> tuple[int, FloatArray]:
    """Width across the axis of every 1-px slice along it: (first slice index, widths; 0 = empty)."""
    slices = np.floor(along).astype(np.int64)
    low = int(slices.min())
    ids = slices - low
    mins = np.full(int(ids.max()) + 1, np.inf)
    maxs = np.full(int(ids.max()) + 1, -np.inf)
    np.minimum.at(mins, ids, across)
    np.maximum.at(maxs, ids, across)
    widths = np.where(np.isfinite(mins), maxs - mins + 1.0, 0.0)
    return low, widths


def blade_quadrant(
    view: ObjectView,
    *,
    round_grasp: bool = False,
    grasp_part: BladeGraspPart = "wider",
    part_width_ratio: float = 0.6,
    rule: str = "blade.quadrant",
) -> RuleGrasp:
    """Seed 000's blade rule: grasp-part centre, angle of the blade → grasp line by quadrant.

    The principal axis splits the object at the middle of its length into two halves;
    the grasp part is in the wider half (or, configured, the narrower) by mean width
    across the axis: the run of slices from that end at least ``part_width_ratio`` of
    that half's widest slice (a screwdriver's handle, a pair of scissors' finger loops).
    Its middle is the grasp centre. A ``round_grasp`` object (wrench, screw) is held at
    the middle of its length. The closing axis is ``atan2`` of the blade-centre →
    grasp-centre vector (the quadrant gives the direction) + π/2: the jaws close across
    the part.
    """
    center = view.centroid_px
    axis = _principal_axis(view.points_px, center)
    c, s = math.cos(axis), math.sin(axis)
    rel = view.points_px - np.array(center)
    along = rel[:, 0] * c + rel[:, 1] * s
    across = -rel[:, 0] * s + rel[:, 1] * c
    low, widths = _slice_widths(along, across)
    n = widths.size
    middle = low + n / 2.0

    def at(position: float) -> tuple[float, float]:
        return (center[0] + position * c, center[1] + position * s)

    if round_grasp or n < 4:
        name = "blade.middle" if round_grasp else rule
        return _finish(view, at(middle), axis + math.pi / 2, name)
    half = n // 2
    first, second = widths[:half], widths[half:]
    mean_first = float(first[first > 0].mean()) if (first > 0).any() else 0.0
    mean_second = float(second[second > 0].mean()) if (second > 0).any() else 0.0
    first_is_grasp = (mean_first >= mean_second) == (grasp_part == "wider")
    part = first if first_is_grasp else second[::-1]  # ordered from the object's end inwards
    threshold = part_width_ratio * float(part.max())
    # The run starts at the first slice wide enough (a tilted end's corner is narrow).
    start = int(np.flatnonzero(part >= threshold)[0])
    stop = start + 1
    while stop < part.size and part[stop] >= threshold:
        stop += 1
    part_mid = (start + stop) / 2.0
    if first_is_grasp:
        grasp_mid, blade_mid = low + part_mid, low + (half + n) / 2.0
    else:
        grasp_mid, blade_mid = low + n - part_mid, low + half / 2.0
    grasp_center, blade_center = at(grasp_mid), at(blade_mid)
    direction = math.atan2(grasp_center[1] - blade_center[1], grasp_center[0] - blade_center[0])
    return _finish(view, grasp_center, direction + math.pi / 2, rule)


def rotation_search_rule(
    view: ObjectView,
    *,
    center_px: tuple[float, float] | None = None,
    step_deg: float = 1.0,
    rule: str = "rotation_search",
) -> RuleGrasp:
    """Seed 002 eqs. 15-22: closing axis of the narrowest turned box, on the hull points.

    The object turns about its pixel centroid; the grasp centre is ``center_px`` (crop
    coordinates) when a rule gave one, else the centroid.
    """
    hull = cv2.convexHull(view.points_px.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    found = rotation_search(hull, center_px=view.centroid_px, step_deg=step_deg)
    center = view.centroid_px if center_px is None else center_px
    return _finish(view, center, found.angle_rad, rule)


def _body_width(widths: FloatArray, *, run_px: int) -> float:
    """The body's width (px): the widest section that lasts ``run_px`` consecutive slices.

    The largest sliding minimum of the slices' widths over ``run_px`` slices (three
    quarters of the jaws' width): a cross piece as a hex key's short arm is wide over a few slices only,
    and a partly hidden bottle's body is its widest lasting section even where its
    shoulder, neck and cap show over more slices.
    """
    run = max(1, min(int(run_px), widths.size))
    lasting = np.lib.stride_tricks.sliding_window_view(widths, run).min(axis=1)
    return float(lasting.max())


def visible_body_center(
    view: ObjectView,
    *,
    center_px: tuple[float, float],
    angle_rad: float,
    full_ratio: float = 0.85,
    min_cover: float = 0.8,
    body_px: float = math.nan,
) -> tuple[float, float] | None:
    """A grasp centre (crop px) on the longest visible full-width run of a body, or None to keep ``center_px``.

    The body runs across the closing axis ``angle_rad``. The mask's pixels are cut into
    1-px slices along the body; a slice is *full* when its pixels span the body's width
    within a factor ``full_ratio`` (± 1.5 px) without a hole across; the body's width is
    its widest section lasting three quarters of the jaws' width (a lying bottle's
    cylinder, not its shoulder or neck; a hex key's long arm, not its short one), or
    ``body_px`` when the rule measured it between the object's sides. Runs of full
    slices may bridge one-slice gaps.
    When at least ``min_cover`` of the slices under the jaws (``view.jaw_px`` wide) at
    ``center_px`` are full, the rule's centre stands (None). Otherwise the jaws would
    close on a hidden or partial part (an occluder lies over it, or the centre is
    between two visible pieces): the centre moves to the middle of the longest run, on
    the middle of the run's pixels across the body. None also when no slice is full.
    """
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    u, v = view.points_px[:, 0], view.points_px[:, 1]
    along = -u * s + v * c  # along the body (normal to the closing axis)
    across_all = u * c + v * s
    low, widths = _slice_widths(along, across_all)
    ids = np.floor(along).astype(np.int64) - low
    # A slice's width is its pixels' extent across the body (its pixel count aliases: a
    # slanted axis's 1-px slices hold one or two diagonals of pixel centres in turn); a
    # slice with a hole across (pixels on both sides of an occluder) has too few pixels
    # for its extent, against the mask's mean pixels per unit of extent.
    counts = np.bincount(ids, minlength=widths.size).astype(np.float64)
    density = float(counts.sum()) / max(1.0, float(widths.sum()))
    if not (math.isfinite(body_px) and body_px > 0):
        body_px = _body_width(widths, run_px=round(0.75 * view.jaw_px))
    full = (
        # ± 1.5 px: a thin body's (a hex key's 7 px) slices vary by a pixel or two.
        (widths >= full_ratio * body_px - 1.5)
        & (widths <= body_px / full_ratio + 1.5)
        & (counts >= 0.6 * density * widths)
    )
    # Bridge one-slice gaps (a slanted body's pixel staircase leaves a thin slice now and then).
    if full.size >= 3:
        full[1:-1] |= full[:-2] & full[2:]
    at = -center_px[0] * s + center_px[1] * c - low
    half = view.jaw_px / 2.0
    first, stop = math.floor(at - half), math.ceil(at + half)
    covered = int(np.count_nonzero(full[max(0, first) : max(0, min(full.size, stop))]))
    if covered >= min_cover * max(1, stop - first):
        return None
    # Runs of full slices: (start, stop) pairs from the edges of the padded indicator.
    edges = np.flatnonzero(np.diff(np.concatenate(([0], full.astype(np.int8), [0]))))
    if edges.size == 0:
        return None
    starts, stops = edges[0::2], edges[1::2]
    lengths = stops - starts
    # The longest run; of equal ones, the nearest to the rule's centre (then the first).
    mids = (starts + stops) / 2.0
    best = int(np.lexsort((np.abs(mids - at), -lengths))[0])
    start, end = int(starts[best]), int(stops[best])
    in_run = (ids >= start) & (ids < end)
    across = across_all[in_run]
    across_mid = (float(across.min()) + float(across.max())) / 2.0
    along_mid = low + (start + end) / 2.0
    return (along_mid * -s + across_mid * c, along_mid * c + across_mid * s)


@dataclass(frozen=True, slots=True)
class DepthCurvature:
    """The principal curvatures of an object's depth over its mask (a quadratic fit).

    Attributes:
        angle_rad: Image direction of the strongest curvature (from +u towards +v, in
            [-π/2, π/2)): across a lying cylinder's axis, i.e. its closing axis.
        k_max_m_per_px2: The strongest curvature of depth (m / px², d²z/ds² along ``angle_rad``).
        k_min_m_per_px2: The curvature across it (m / px²; ≈ 0 along a cylinder's axis).
    """

    angle_rad: float
    k_max_m_per_px2: float
    k_min_m_per_px2: float


def depth_curvature(
    view: ObjectView,
    depth_crop_m: npt.NDArray[np.floating[Any]],
    *,
    erode_px: int = 2,
    max_points: int = 1500,
) -> DepthCurvature | None:
    """Fit ``z = a u² + b uv + c v² + d u + e v + f`` to the depth on the (eroded) mask; its Hessian's axes.

    A lying cylinder's height changes across its axis, not along it: the depth's
    strongest curvature points across the body, whatever the outline shows (a short
    visible piece of a partly hidden bottle is as long as it is wide). ``depth_crop_m``
    is the depth (m, NaN or ≤ 0 missing) on the colour grid cropped like ``view``. The
    mask is eroded by ``erode_px`` first (silhouette pixels mix depths). None with fewer
    than 12 valid pixels or an ill-conditioned fit.
    """
    mask = view.mask_u8
    if erode_px > 0:
        mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1,) * 2))
    # A regular grid of at most about ``max_points`` of the mask's pixels.
    step = max(1, math.ceil(math.sqrt(view.points_px.shape[0] / max_points)))
    rows, cols = np.nonzero(mask[::step, ::step])
    if rows.size < 12:
        return None
    rows *= step
    cols *= step
    z = depth_crop_m[rows, cols].astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    u = cols[valid].astype(np.float64)
    v = rows[valid].astype(np.float64)
    z = z[valid]
    if z.size < 12:
        return None
    # Centred and scaled to about ±1 so that the normal equations are well conditioned.
    scale = max(1.0, float(np.abs(u - u.mean()).max()), float(np.abs(v - v.mean()).max()))
    u = (u - u.mean()) / scale
    v = (v - v.mean()) / scale
    design = np.column_stack((u * u, u * v, v * v, u, v, np.ones_like(u)))
    normal = design.T @ design
    if np.linalg.cond(normal) > 1e10:
        return None
    coef = np.linalg.solve(normal, design.T @ (z - float(z.mean())))
    a, b, c = (float(coef[k]) / (scale * scale) for k in range(3))
    # The Hessian [[2a, b], [b, 2c]]: its eigenvalues and the direction of the larger |one|.
    mean, diff = a + c, math.hypot(a - c, b)
    k_1, k_2 = mean + diff, mean - diff
    theta = 0.5 * math.atan2(b, a - c)  # direction of k_1
    if abs(k_2) > abs(k_1):
        k_1, k_2, theta = k_2, k_1, theta + _HALF_PI
    return DepthCurvature(angle_rad=normalize_angle_rad(theta), k_max_m_per_px2=k_1, k_min_m_per_px2=k_2)


def curvature_axis(
    view: ObjectView,
    found: RuleGrasp,
    depth_crop_m: npt.NDArray[np.floating[Any]],
    *,
    max_ratio: float = 0.3,
    min_turn_deg: float = 45.0,
    min_sag_m: float = 0.003,
) -> RuleGrasp | None:
    """``found`` turned to close across a lying cylinder's body seen in depth, or None to keep it.

    The depth's strongest curvature (:func:`depth_curvature`) is the closing axis of a
    lying cylinder: it must be convex towards the camera (a body's top, nearest on its
    axis), clearly anisotropic (the weaker curvature at most ``max_ratio`` of the
    stronger; a standing bottle's cap or a box is not) and at least ``min_turn_deg``
    from the rule's axis (an outline's edges mislead on a short visible piece of a partly
    hidden bottle: its base, cap or an occluder's cut run across the body), and bend the
    surface by at least ``min_sag_m`` over half the object's extent across (a flat top's
    fit is noise). The rule's
    centre is kept (rule suffix ``+curvature``); the opening is measured along the new axis.
    """
    curv = depth_curvature(view, depth_crop_m)
    if curv is None or not curv.k_max_m_per_px2 > 0:
        return None
    if abs(curv.k_min_m_per_px2) > max_ratio * curv.k_max_m_per_px2:
        return None
    if abs(normalize_angle_rad(curv.angle_rad - found.angle_rad)) < math.radians(min_turn_deg):
        return None
    # The height the fitted curvature gives over half the object's extent across: a flat
    # top's fit is noise, a lying body's is its radius' worth.
    across = view.points_px @ np.array([math.cos(curv.angle_rad), math.sin(curv.angle_rad)])
    half_px = (float(across.max()) - float(across.min()) + 1.0) / 2.0
    if 0.5 * curv.k_max_m_per_px2 * half_px * half_px < min_sag_m:
        return None
    crop = (found.center_px[0] - view.origin_px[0], found.center_px[1] - view.origin_px[1])
    turned = _finish(view, crop, curv.angle_rad, found.rule + "+curvature")
    return RuleGrasp(
        center_px=turned.center_px,
        angle_rad=turned.angle_rad,
        width_px=turned.width_px,
        rule=turned.rule,
        quality=found.quality,
    )
