"""Seed 000's per-category rules on drawn masks: centre, closing axis, opening."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.pipeline.grasp_rules import (
    ObjectView,
    RuleGrasp,
    blade_quadrant,
    circle_inner_contour,
    curvature_axis,
    depth_curvature,
    line_segments,
    long_lsd,
    mug_handle,
    object_coloured,
    object_view,
    opening_along,
    rotation_search_rule,
    visible_body_center,
)
from grasplog.types import normalize_angle_rad

SHAPE = (360, 480)
LSD = cv2.createLineSegmentDetector()


def _axis_error_deg(a_rad: float, b_rad: float) -> float:
    return abs(math.degrees(normalize_angle_rad(a_rad - b_rad)))


def _box(img: np.ndarray, center: tuple[float, float], size: tuple[float, float], angle_deg: float) -> None:
    pts = cv2.boxPoints((center, size, angle_deg))
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 1, shift=4)


def _view(img: np.ndarray, jaw_px: float = 12.0) -> ObjectView:
    mask = img > 0
    rows, cols = np.nonzero(mask)
    view = object_view(
        mask,
        bbox_px=(int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1),
        jaw_px=jaw_px,
    )
    assert view is not None
    return view


@given(
    long_axis_deg=st.floats(-180, 180),
    long_px=st.floats(100, 260),
    short_px=st.floats(8, 40),
    cu=st.floats(200, 280),
    cv=st.floats(150, 210),
)
@settings(max_examples=60, deadline=None)
def test_long_rule_closes_across_the_long_edge(
    long_axis_deg: float, long_px: float, short_px: float, cu: float, cv: float
) -> None:
    img = np.zeros(SHAPE, np.uint8)
    _box(img, (cu, cv), (long_px, short_px), long_axis_deg)
    found = long_lsd(_view(img), lsd=LSD)
    assert found is not None
    expected = math.radians(long_axis_deg) + math.pi / 2
    assert -math.pi / 2 <= found.angle_rad < math.pi / 2
    assert _axis_error_deg(found.angle_rad, expected) <= 2.0
    assert math.dist(found.center_px, (cu, cv)) <= 3.0
    assert found.width_px == pytest.approx(short_px, abs=3.0)
    assert found.rule == "long.lsd"


@pytest.mark.parametrize("long_axis_deg", [0.0, 30.0, 60.0, 90.0, 120.0, 150.0])
def test_rules_agree_with_rotation_search_on_rectangles(long_axis_deg: float) -> None:
    img = np.zeros(SHAPE, np.uint8)
    _box(img, (240.0, 180.0), (200.0, 50.0), long_axis_deg)
    view = _view(img)
    by_lsd = long_lsd(view, lsd=LSD, rule="columnar.lsd")
    by_search = rotation_search_rule(view)
    assert by_lsd is not None
    assert by_lsd.rule == "columnar.lsd"
    assert _axis_error_deg(by_lsd.angle_rad, by_search.angle_rad) <= 2.0
    assert _axis_error_deg(by_search.angle_rad, math.radians(long_axis_deg + 90.0)) <= 1.0
    assert math.dist(by_search.center_px, (240.0, 180.0)) <= 1.5


def test_lsd_needs_a_long_edge() -> None:
    img = np.zeros(SHAPE, np.uint8)
    cv2.circle(img, (240, 180), 60, 1, -1)  # a standing bottle from above
    assert long_lsd(_view(img), lsd=LSD) is None
    assert line_segments(np.zeros((20, 20), np.uint8), LSD).shape == (0, 4)


def test_crossing_edges_meet_at_their_intersection() -> None:
    # A right triangle: the hypotenuse has no parallel partner, so the seed's rule meets
    # it with the next longest edge (a leg) at their common corner.
    img = np.zeros(SHAPE, np.uint8)
    cv2.fillPoly(img, [np.array([[100, 300], [300, 300], [100, 100]], np.int32)], 1)
    found = long_lsd(_view(img), lsd=LSD)
    assert found is not None
    assert min(math.dist(found.center_px, corner) for corner in ((300.0, 300.0), (100.0, 100.0))) <= 40.0


def test_parallel_sides_give_the_middle_of_their_union() -> None:
    # A bar whose upper side is partly hidden: the middle comes from both sides' union.
    img = np.zeros(SHAPE, np.uint8)
    cv2.rectangle(img, (100, 150), (340, 189), 1, -1)
    img[150:158, 100:220] = 0  # a notch cut into the upper side
    found = long_lsd(_view(img), lsd=LSD)
    assert found is not None
    assert abs(found.center_px[0] - 220.0) <= 3.0
    assert _axis_error_deg(found.angle_rad, math.pi / 2) <= 1.0


@pytest.mark.parametrize("hollow", [True, False])
def test_circle_rule_centres_on_the_inner_contour(hollow: bool) -> None:
    img = np.zeros(SHAPE, np.uint8)
    cv2.circle(img, (200, 150), 60, 1, -1)
    if hollow:
        cv2.circle(img, (200, 150), 30, 0, -1)
    found = circle_inner_contour(_view(img))
    assert found.rule == ("circle.inner_contour" if hollow else "circle.inner_contour.solid")
    assert math.dist(found.center_px, (200.0, 150.0)) <= 1.0
    assert found.width_px == pytest.approx(121.0, abs=2.0)  # the outer diameter, across both walls


def test_circle_closing_axis_crosses_an_elongated_outline() -> None:
    img = np.zeros(SHAPE, np.uint8)
    cv2.ellipse(img, (240, 180), (90, 40), 25.0, 0, 360, 1, -1)
    found = circle_inner_contour(_view(img))
    assert _axis_error_deg(found.angle_rad, math.radians(25.0 + 90.0)) <= 2.0


@pytest.mark.parametrize("radial_deg", [-150.0, -60.0, 0.0, 35.0, 100.0])
def test_mug_rule_grasps_the_handle_across(radial_deg: float) -> None:
    img = np.zeros(SHAPE, np.uint8)
    body = (240.0, 180.0)
    cv2.circle(img, (240, 180), 50, 1, -1)
    r = math.radians(radial_deg)
    handle_center = (body[0] + 62 * math.cos(r), body[1] + 62 * math.sin(r))
    _box(img, handle_center, (36.0, 10.0), radial_deg)  # a bar sticking out radially
    found = mug_handle(_view(img))
    assert found is not None
    assert found.rule == "columnar.handle"
    assert _axis_error_deg(found.angle_rad, r + math.pi / 2) <= 4.0
    expected_center = (body[0] + 65 * math.cos(r), body[1] + 65 * math.sin(r))  # the part outside the body
    assert math.dist(found.center_px, expected_center) <= 4.0
    assert found.width_px == pytest.approx(10.0, abs=3.0)


def test_mug_rule_is_not_fooled_by_a_hairline_rim() -> None:
    # A rim edge drawn through the mask cuts a thin ring off the body; the ring is larger
    # than the handle, yet the handle is what gets grasped.
    img = np.zeros(SHAPE, np.uint8)
    cv2.circle(img, (240, 180), 60, 1, -1)
    cv2.circle(img, (240, 180), 55, 0, 1)
    _box(img, (240.0 + 70.0, 180.0), (24.0, 10.0), 0.0)
    found = mug_handle(_view(img))
    assert found is not None
    assert math.dist(found.center_px, (312.0, 180.0)) <= 5.0
    assert _axis_error_deg(found.angle_rad, math.pi / 2) <= 4.0


TABLE_RGB = (150, 110, 70)
MUG_RGB = (40, 140, 60)


def _mug_with_filled_loop() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mug seen from the side whose mask fills its handle's hole (as a network's does on
    the real mug frame): (mask, colour frame, the handle's own pixels)."""
    mask = np.zeros(SHAPE, np.uint8)
    cv2.circle(mask, (240, 180), 50, 1, -1)
    cv2.circle(mask, (305, 180), 22, 1, -1)  # the loop, hole filled
    hole = np.zeros(SHAPE, np.uint8)
    cv2.circle(hole, (305, 180), 12, 1, -1)
    handle = np.zeros(SHAPE, np.uint8)
    cv2.circle(handle, (305, 180), 22, 1, -1)
    handle[:, :290] = 0  # beyond the body
    rgb = np.empty((*SHAPE, 3), np.uint8)
    rgb[:] = TABLE_RGB
    rgb[(mask > 0) & (hole == 0)] = MUG_RGB  # the table shows through the hole
    return mask, rgb, (handle > 0) & (hole == 0)


def test_mug_rule_holds_the_handle_not_the_hole_a_mask_filled() -> None:
    mask, rgb, material = _mug_with_filled_loop()
    rows, cols = np.nonzero(mask)
    bbox = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
    blind = mug_handle(object_view(mask > 0, bbox_px=bbox, jaw_px=12.0))
    seeing = mug_handle(object_view(mask > 0, bbox_px=bbox, jaw_px=12.0, rgb=rgb))
    assert blind is not None
    assert seeing is not None
    # without colour the filled loop is one blob and its middle is the hole
    assert math.dist(blind.center_px, (305.0, 180.0)) <= 4.0
    u, v = seeing.center_px
    assert material[round(v), round(u)], "the grasp centre is on the handle's own pixels"
    # ... in the middle of the loop's bar (10 px thick), not on its edge by the hole: a
    # mask a pixel or two loose would put an edge pixel off the real handle
    inside = cv2.distanceTransform(material.astype(np.uint8), cv2.DIST_L2, 5)
    assert inside[round(v), round(u)] >= 2.5
    assert _axis_error_deg(seeing.angle_rad, math.pi / 2) <= 4.0
    assert seeing.width_px <= 12.0  # the loop's bar, not the whole loop


def test_colour_cannot_cut_an_object_the_colour_of_its_table() -> None:
    mask, _, _ = _mug_with_filled_loop()
    grey = np.full((*SHAPE, 3), 128, np.uint8)
    piece = np.zeros(SHAPE, bool)
    piece[170:190, 290:320] = True
    kept = object_coloured(grey, mask=mask > 0, body=np.asarray(mask > 0) & ~piece, piece=piece)
    assert np.array_equal(kept, piece)


def test_mug_without_a_visible_handle_falls_back() -> None:
    img = np.zeros(SHAPE, np.uint8)
    cv2.circle(img, (240, 180), 50, 1, -1)
    assert mug_handle(_view(img)) is None


def _screwdriver(axis_deg: float) -> tuple[np.ndarray, tuple[float, float]]:
    """A wide handle (110 × 28 px) and a thin shaft (95 × 6 px) along ``axis_deg``."""
    img = np.zeros(SHAPE, np.uint8)
    a = math.radians(axis_deg)
    c, s = math.cos(a), math.sin(a)
    handle = (240.0 - 55 * c, 180.0 - 55 * s)
    shaft = (240.0 + 47.5 * c, 180.0 + 47.5 * s)
    _box(img, handle, (110.0, 28.0), axis_deg)
    _box(img, shaft, (95.0, 6.0), axis_deg)
    return img, handle


@pytest.mark.parametrize("axis_deg", [-170.0, -100.0, -20.0, 0.0, 45.0, 95.0, 160.0])
def test_blade_rule_holds_the_grasp_part(axis_deg: float) -> None:
    img, handle = _screwdriver(axis_deg)
    found = blade_quadrant(_view(img))
    assert found.rule == "blade.quadrant"
    assert _axis_error_deg(found.angle_rad, math.radians(axis_deg) + math.pi / 2) <= 2.0
    assert math.dist(found.center_px, handle) <= 8.0
    assert found.width_px == pytest.approx(28.0, abs=3.0)
    narrower = blade_quadrant(_view(img), grasp_part="narrower")
    assert math.dist(narrower.center_px, handle) > 40.0


def test_round_grasp_is_held_in_the_middle() -> None:
    # A wrench: two round heads on a thin shaft; the grasp is the shaft's middle.
    img = np.zeros(SHAPE, np.uint8)
    _box(img, (240.0, 180.0), (170.0, 14.0), 30.0)
    for sign in (-1, 1):
        cv2.circle(
            img, (round(240 + sign * 90 * math.cos(math.radians(30))), round(180 + sign * 45)), 18, 1, -1
        )
    found = blade_quadrant(_view(img), round_grasp=True)
    assert found.rule == "blade.middle"
    assert math.dist(found.center_px, (240.0, 180.0)) <= 3.0
    assert _axis_error_deg(found.angle_rad, math.radians(120.0)) <= 3.0
    assert found.width_px == pytest.approx(14.0, abs=3.0)


def test_opening_is_centred_between_the_jaws() -> None:
    points = np.array([[x, y] for x in range(10, 31) for y in range(5)], dtype=np.float64)
    centred, width = opening_along(points, center_px=(12.0, 2.0), angle_rad=0.0, jaw_px=4.0)
    assert width == pytest.approx(21.0)
    assert centred == pytest.approx((20.0, 2.0))


def test_object_view_crops_with_a_margin() -> None:
    mask = np.zeros(SHAPE, bool)
    mask[100:110, 200:230] = True
    view = object_view(mask, bbox_px=(200, 100, 230, 110), jaw_px=0.2, margin_px=4)
    assert view is not None
    assert view.origin_px == (196, 96)
    assert view.mask_u8.shape == (18, 38)
    assert view.to_image(view.centroid_px) == pytest.approx((214.5, 104.5))
    assert view.jaw_px == 1.0
    assert object_view(np.zeros(SHAPE, bool), bbox_px=(0, 0, 10, 10), jaw_px=5.0) is None


def _crossed_body(axis_deg: float, *, gap: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 220 × 50 px body along ``axis_deg`` at (240, 180), hidden over ``gap`` (px along it from its centre).

    Returns the visible mask and the body's unit direction and centre.
    """
    img = np.zeros(SHAPE, np.uint8)
    center = np.array([240.0, 180.0])
    _box(img, (240.0, 180.0), (220.0, 50.0), axis_deg)
    direction = np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg))])
    rows, cols = np.nonzero(img)
    along = (cols - center[0]) * direction[0] + (rows - center[1]) * direction[1]
    hidden = (along >= gap[0]) & (along <= gap[1])
    img[rows[hidden], cols[hidden]] = 0
    return img, direction, center


@pytest.mark.parametrize("axis_deg", [0.0, 25.0, 70.0, 115.0, 160.0])
def test_a_crossed_body_is_grasped_on_its_longest_visible_run(axis_deg: float) -> None:
    # Hidden from -40 to +30 px along the body: the visible runs are 70 px and 80 px long.
    img, direction, center = _crossed_body(axis_deg, gap=(-40.0, 30.0))
    view = _view(img, jaw_px=20.0)
    closing = math.radians(axis_deg) + math.pi / 2
    origin = np.array(view.origin_px, dtype=float)
    hidden_middle = tuple(center - origin)
    moved = visible_body_center(view, center_px=hidden_middle, angle_rad=closing)
    assert moved is not None
    along = float((np.array(moved) + origin - center) @ direction)
    assert along == pytest.approx(70.0, abs=3.0)  # the middle of the 80 px run (30 … 110)
    across = float((np.array(moved) + origin - center) @ np.array([-direction[1], direction[0]]))
    assert abs(across) <= 1.5
    # Where the jaws were already on the visible body, the centre stands.
    on_body = tuple(center + 70.0 * direction - origin)
    assert visible_body_center(view, center_px=on_body, angle_rad=closing) is None


@given(axis_deg=st.floats(-180, 180), width_px=st.floats(12, 70))
@settings(max_examples=60, deadline=None)
def test_an_unhidden_body_keeps_the_rule_centre(axis_deg: float, width_px: float) -> None:
    # At any slant (a 45° axis's 1-px slices alternate one and two pixel diagonals).
    img = np.zeros(SHAPE, np.uint8)
    _box(img, (240.0, 180.0), (220.0, width_px), axis_deg)
    view = _view(img, jaw_px=20.0)
    found = long_lsd(view, lsd=LSD)
    assert found is not None
    crop = (found.center_px[0] - view.origin_px[0], found.center_px[1] - view.origin_px[1])
    assert visible_body_center(view, center_px=crop, angle_rad=found.angle_rad) is None


def test_a_disc_keeps_its_centre_at_any_axis() -> None:
    img = np.zeros(SHAPE, np.uint8)
    cv2.circle(img, (240, 180), 40, 1, -1)
    view = _view(img, jaw_px=22.0)
    for angle_deg in range(-90, 90, 5):
        center = (240.0 - view.origin_px[0], 180.0 - view.origin_px[1])
        assert visible_body_center(view, center_px=center, angle_rad=math.radians(angle_deg)) is None


@pytest.mark.parametrize("axis_deg", [10.0, 64.0, 116.0, 150.0])
def test_sides_of_a_short_visible_piece_give_the_axis(axis_deg: float) -> None:
    # A bottle's base end seen up to a slanted occluder: the piece is shorter along the
    # body (45 px on average) than the body is wide (70 px), its base edge the longest edge with
    # no parallel partner; the seed's two longest edges would give a diagonal axis.
    img = np.zeros(SHAPE, np.uint8)
    _box(img, (240.0, 180.0), (300.0, 70.0), axis_deg)
    direction = np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg))])
    normal = np.array([-direction[1], direction[0]])
    base = np.array([240.0, 180.0]) - 150.0 * direction
    rows, cols = np.nonzero(img)
    rel_u, rel_v = cols - base[0], rows - base[1]
    along = rel_u * direction[0] + rel_v * direction[1]
    across = rel_u * normal[0] + rel_v * normal[1]
    hidden = along > 45.0 + 0.7 * across  # the occluder's slanted cut (35°), 20 … 70 px from the base
    img[rows[hidden], cols[hidden]] = 0
    found = long_lsd(_view(img, jaw_px=20.0), lsd=LSD)
    assert found is not None
    assert _axis_error_deg(found.angle_rad, math.radians(axis_deg) + math.pi / 2) <= 5.0


@pytest.mark.parametrize("axis_deg", [0.0, 35.0, 100.0])
def test_a_hex_keys_short_arm_is_not_its_body(axis_deg: float) -> None:
    # An L: a 200 × 8 px long arm and, at its end, a 40 px short arm across it, 8 px thick.
    img = np.zeros(SHAPE, np.uint8)
    direction = np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg))])
    normal = np.array([-direction[1], direction[0]])
    center = np.array([240.0, 180.0])
    _box(img, (240.0, 180.0), (200.0, 8.0), axis_deg)
    arm = center + 96.0 * direction + 16.0 * normal
    _box(img, (float(arm[0]), float(arm[1])), (8.0, 40.0), axis_deg)
    view = _view(img, jaw_px=20.0)
    closing = math.radians(axis_deg) + math.pi / 2
    middle = (240.0 - view.origin_px[0], 180.0 - view.origin_px[1])
    assert visible_body_center(view, center_px=middle, angle_rad=closing) is None
    # Hidden in the middle, it is held on the longer visible part of the long arm, not the short arm.
    rows, cols = np.nonzero(img)
    along = (cols - center[0]) * direction[0] + (rows - center[1]) * direction[1]
    hide = (along > -40.0) & (along < 40.0)
    img[rows[hide], cols[hide]] = 0
    view = _view(img, jaw_px=20.0)
    middle = (240.0 - view.origin_px[0], 180.0 - view.origin_px[1])
    moved = visible_body_center(view, center_px=middle, angle_rad=closing)
    assert moved is not None
    at = np.array(moved) + np.array(view.origin_px) - center
    assert float(at @ direction) == pytest.approx(-70.0, abs=4.0)  # the middle of -100 … -40
    assert abs(float(at @ normal)) <= 1.5


def _lying_cylinder(
    *, axis_deg: float, radius_px: float, piece_px: float, m_per_px: float = 0.001
) -> tuple[np.ndarray, np.ndarray]:
    """A short visible piece of a lying cylinder: its mask and its depth (m) on the image grid.

    The piece is ``piece_px`` long along the cylinder's axis and ``2 radius_px`` wide
    across it (an occluder hides the rest); the depth is nearest on the axis.
    """
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    c, s = math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg))
    rel_u, rel_v = cols - 240.0, rows - 180.0
    along, across = rel_u * c + rel_v * s, -rel_u * s + rel_v * c
    mask = (np.abs(across) < radius_px - 0.5) & (np.abs(along) <= piece_px / 2)
    height_m = np.sqrt(np.clip(radius_px**2 - across**2, 0.0, None)) * m_per_px
    depth_m = np.where(mask, 0.6 - height_m, 0.6).astype(np.float32)
    return mask.astype(np.uint8), depth_m


def _crop(depth_m: np.ndarray, view: ObjectView) -> np.ndarray:
    x0, y0 = view.origin_px
    height, width = view.mask_u8.shape
    return depth_m[y0 : y0 + height, x0 : x0 + width]


@given(axis_deg=st.floats(-180, 180), radius_px=st.floats(20, 40), piece_px=st.floats(16, 30))
@settings(max_examples=40, deadline=None)
def test_curvature_turns_a_short_piece_of_a_lying_cylinder_across_its_body(
    axis_deg: float, radius_px: float, piece_px: float
) -> None:
    img, depth_m = _lying_cylinder(axis_deg=axis_deg, radius_px=radius_px, piece_px=piece_px)
    view = _view(img)
    curv = depth_curvature(view, _crop(depth_m, view))
    assert curv is not None
    across_rad = math.radians(axis_deg + 90.0)
    assert _axis_error_deg(curv.angle_rad, across_rad) < 5.0
    assert curv.k_max_m_per_px2 > 0
    assert abs(curv.k_min_m_per_px2) < 0.3 * curv.k_max_m_per_px2
    # The outline's longest edges are the piece's cuts, across the body: LSD closes along it.
    found = long_lsd(view, lsd=LSD, rule="columnar.lsd")
    assert found is not None
    assert _axis_error_deg(found.angle_rad, math.radians(axis_deg)) < 20.0
    turned = curvature_axis(view, found, _crop(depth_m, view))
    assert turned is not None
    assert turned.rule == "columnar.lsd+curvature"
    assert _axis_error_deg(turned.angle_rad, across_rad) < 5.0
    # The opening along the new axis is the body's diameter.
    assert turned.width_px == pytest.approx(2 * radius_px, abs=3.0)


def test_curvature_keeps_a_right_axis_and_ignores_flat_or_round_tops() -> None:
    img, depth_m = _lying_cylinder(axis_deg=30.0, radius_px=30.0, piece_px=120.0)
    view = _view(img)
    found = long_lsd(view, lsd=LSD, rule="columnar.lsd")
    assert found is not None
    assert _axis_error_deg(found.angle_rad, math.radians(120.0)) < 3.0
    assert curvature_axis(view, found, _crop(depth_m, view)) is None  # already across the body
    wrong = RuleGrasp(found.center_px, math.radians(30.0), found.width_px, "columnar.lsd")
    assert curvature_axis(view, wrong, _crop(depth_m, view)) is not None
    # A flat box top and a dome (a standing bottle's cap) have no lying-cylinder axis.
    flat = np.full(depth_m.shape, 0.5, dtype=np.float32)
    assert curvature_axis(view, wrong, _crop(flat, view)) is None
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    dome = (0.5 + 1e-5 * ((cols - 240.0) ** 2 + (rows - 180.0) ** 2)).astype(np.float32)
    assert curvature_axis(view, wrong, _crop(dome, view)) is None
