"""Seed 002's rotation search on hull points: closing axis, width, agreement with the warp."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import PipelineError
from grasplog.pipeline.rotation_search import (
    hull_points,
    rotation_search,
    rotation_search_mask,
    rotation_search_warp,
)
from grasplog.types import normalize_angle_rad


def _rect_mask(
    *,
    center: tuple[float, float],
    long_px: float,
    short_px: float,
    long_axis_deg: float,
    shape: tuple[int, int],
) -> np.ndarray:
    img = np.zeros(shape, np.uint8)
    # cv2's RotatedRect angle turns its first side from +u towards +v, as DESIGN.md §3 angles do.
    box = cv2.boxPoints((center, (long_px, short_px), long_axis_deg))
    cv2.fillPoly(img, [np.round(box * 16).astype(np.int32)], 1, shift=4)
    return img > 0


def _axis_error_deg(a_rad: float, b_rad: float) -> float:
    return abs(math.degrees(normalize_angle_rad(a_rad - b_rad)))


@given(
    long_axis_deg=st.floats(-180, 180),
    long_px=st.floats(60, 200),
    ratio=st.floats(0.1, 0.6),
    cu=st.floats(150, 250),
    cv=st.floats(150, 250),
)
@settings(max_examples=80, deadline=None)
def test_closing_axis_crosses_the_long_side(
    long_axis_deg: float, long_px: float, ratio: float, cu: float, cv: float
) -> None:
    short_px = long_px * ratio
    mask = _rect_mask(
        center=(cu, cv), long_px=long_px, short_px=short_px, long_axis_deg=long_axis_deg, shape=(400, 400)
    )
    found = rotation_search_mask(mask)
    expected = normalize_angle_rad(math.radians(long_axis_deg) + math.pi / 2)
    assert -math.pi / 2 <= found.angle_rad < math.pi / 2
    assert _axis_error_deg(found.angle_rad, expected) <= 1.5 + math.degrees(math.atan(2.0 / long_px))
    # fillPoly also paints pixels the edge only grazes: the drawn rectangle is fatter.
    assert found.width_px == pytest.approx(short_px, abs=4.0)
    assert found.length_px == pytest.approx(long_px, abs=4.0)
    rows, cols = np.nonzero(mask)
    (_, _), (side_a, side_b), _ = cv2.minAreaRect(np.column_stack((cols, rows)).astype(np.float32))
    # The minimum-area box (rotating calipers) is at most half a 1° step of turn away.
    assert found.width_px <= min(side_a, side_b) + 1.0 + long_px * math.sin(math.radians(0.5)) + 0.5
    assert found.center_px == pytest.approx((cols.mean(), rows.mean()))
    assert found.box_center_px == pytest.approx((cu - 0.5, cv - 0.5), abs=1.5)


@pytest.mark.parametrize("long_axis_deg", [0.0, 17.0, 45.0, 63.0, 90.0, 128.0, -35.0])
def test_hull_search_agrees_with_the_full_frame_warp(long_axis_deg: float) -> None:
    mask = _rect_mask(
        center=(160.0, 120.0), long_px=120, short_px=30, long_axis_deg=long_axis_deg, shape=(240, 320)
    )
    hull = rotation_search_mask(mask)
    warp = rotation_search_warp(mask)
    assert _axis_error_deg(hull.angle_rad, warp.angle_rad) <= 2.0
    assert hull.width_px == pytest.approx(warp.width_px, abs=2.0)


def test_seed_002_figure_10_example() -> None:
    # An object lying at 30° (Fig. 10a): the narrowest box is reached by a 60° turn (eq. 22),
    # and the jaws close across the object, at 30° + 90° = 120° ≡ -60°.
    mask = _rect_mask(center=(200.0, 200.0), long_px=150, short_px=40, long_axis_deg=30.0, shape=(400, 400))
    found = rotation_search_mask(mask)
    assert found.turn_deg in (59.0, 60.0, 61.0)
    assert _axis_error_deg(found.angle_rad, math.radians(-60.0)) <= 1.0


def test_points_and_crop_agree() -> None:
    mask = _rect_mask(center=(100.0, 80.0), long_px=90, short_px=20, long_axis_deg=70.0, shape=(200, 300))
    rows, cols = np.nonzero(mask)
    box = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
    assert np.array_equal(hull_points(mask), hull_points(mask, bbox_px=box))
    all_points = np.column_stack((cols, rows)).astype(np.float64)
    from_all = rotation_search(all_points)
    from_hull = rotation_search(hull_points(mask), center_px=from_all.center_px)
    assert from_hull == from_all  # the box of a set is the box of its hull


def test_translation_moves_only_the_centre() -> None:
    points = np.array([[0.0, 0.0], [40.0, 10.0], [35.0, 30.0], [-5.0, 20.0]])
    a = rotation_search(points)
    b = rotation_search(points + np.array([100.0, -50.0]))
    assert a.angle_rad == pytest.approx(b.angle_rad)
    assert a.width_px == pytest.approx(b.width_px)
    assert b.center_px == pytest.approx((a.center_px[0] + 100.0, a.center_px[1] - 50.0))


def test_errors() -> None:
    with pytest.raises(PipelineError, match="non-empty mask"):
        rotation_search_mask(np.zeros((10, 10), bool))
    with pytest.raises(PipelineError, match="finite object points"):
        rotation_search(np.zeros((0, 2)))
    with pytest.raises(PipelineError, match="step_deg"):
        rotation_search(np.ones((3, 2)), step_deg=0.0)
    assert hull_points(np.zeros((10, 10), bool)).shape == (0, 2)
