"""The Cornell rectangle metric: exact rotated-rectangle IoU and the 30° axis rule."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import InputError
from grasplog.pipeline.cornell import (
    GraspRectangle,
    angle_difference_rad,
    as_rectangle,
    cornell_match,
    cornell_match_any,
    rect_corners,
    rect_iou,
)
from grasplog.types import Grasp

rects = st.builds(
    GraspRectangle,
    center_px=st.tuples(st.floats(100, 200), st.floats(100, 200)),
    angle_rad=st.floats(-math.pi, math.pi),
    length_px=st.floats(5, 80),
    height_px=st.floats(6, 40),
)


def _raster_iou(a: GraspRectangle, b: GraspRectangle, scale: int = 6) -> float:
    size = 300 * scale
    masks = []
    for r in (a, b):
        img = np.zeros((size, size), np.uint8)
        pts = np.round(rect_corners(r) * scale * 16).astype(np.int32)
        cv2.fillPoly(img, [pts], 1, lineType=cv2.LINE_8, shift=4)
        masks.append(img > 0)
    inter = np.logical_and(*masks).sum()
    union = np.logical_or(*masks).sum()
    return float(inter / union)


@given(rects, rects)
@settings(max_examples=60, deadline=None)
def test_iou_is_symmetric_bounded_and_matches_a_raster(a: GraspRectangle, b: GraspRectangle) -> None:
    iou = rect_iou(a, b)
    assert 0.0 <= iou <= 1.0
    assert iou == pytest.approx(rect_iou(b, a), abs=1e-9)
    # fillPoly also paints the pixels an edge grazes: the raster is a little fat.
    assert iou == pytest.approx(_raster_iou(a, b), abs=0.04)


@given(rects, st.integers(-3, 3))
@settings(max_examples=40, deadline=None)
def test_self_iou_is_one_and_axes_are_mod_pi(a: GraspRectangle, turns: int) -> None:
    flipped = GraspRectangle(a.center_px, a.angle_rad + turns * math.pi, a.length_px, a.height_px)
    assert rect_iou(a, flipped) == pytest.approx(1.0, abs=1e-9)
    assert cornell_match(a, flipped)


def test_known_overlaps() -> None:
    a = GraspRectangle((0.0, 0.0), 0.0, 40.0, 10.0)
    assert rect_iou(a, GraspRectangle((20.0, 0.0), 0.0, 40.0, 10.0)) == pytest.approx(1 / 3)
    # A cross: 10×10 shared of 400 + 400 - 100.
    assert rect_iou(a, GraspRectangle((0.0, 0.0), math.pi / 2, 40.0, 10.0)) == pytest.approx(100 / 700)
    assert rect_iou(a, GraspRectangle((100.0, 0.0), 0.0, 40.0, 10.0)) == 0.0
    assert rect_iou(a, GraspRectangle((0.0, 0.0), 0.0, 0.0, 10.0)) == 0.0


def test_angle_threshold_is_inclusive_at_30_degrees() -> None:
    truth = GraspRectangle((50.0, 50.0), math.radians(80), 60.0, 20.0)
    assert cornell_match(GraspRectangle((50.0, 50.0), math.radians(109.9), 60.0, 20.0), truth)
    assert not cornell_match(GraspRectangle((50.0, 50.0), math.radians(110.5), 60.0, 20.0), truth)
    # -85° and +85° are 10° apart as axes.
    assert angle_difference_rad(math.radians(-85), math.radians(85)) == pytest.approx(math.radians(10))
    assert cornell_match(GraspRectangle((50.0, 50.0), math.radians(-85), 60.0, 20.0), truth)


def test_iou_threshold_is_strict() -> None:
    truth = GraspRectangle((0.0, 0.0), 0.0, 40.0, 10.0)
    # Shifted along the axis by 24 px: overlap 16/40, IoU = 16 / 64 = 0.25 exactly.
    assert rect_iou(GraspRectangle((24.0, 0.0), 0.0, 40.0, 10.0), truth) == pytest.approx(0.25)
    assert not cornell_match(GraspRectangle((24.0, 0.0), 0.0, 40.0, 10.0), truth)
    assert cornell_match(GraspRectangle((23.0, 0.0), 0.0, 40.0, 10.0), truth)


@dataclass(frozen=True)
class _SceneRect:
    center_px: tuple[float, float]
    angle_rad: float
    width_px: float
    jaw_px: float
    width_m: float = 0.04


def test_as_rectangle_accepts_grasps_and_scene_rects() -> None:
    grasp = Grasp(
        instance_id=1,
        center_px=(10.0, 20.0),
        angle_rad=0.3,
        width_m=0.04,
        depth_m=0.5,
        category="long",
        subcategory="long",
        jaw_m=0.02,
        width_px=48.0,
    )
    rect = as_rectangle(grasp)
    assert rect.height_px == pytest.approx(24.0)  # jaw in pixels from the grasp's own px/m
    scene = _SceneRect((10.0, 20.0), 0.3, 48.0, 24.0)
    assert as_rectangle(scene) == rect
    assert cornell_match(grasp, scene)
    assert cornell_match_any(grasp, [GraspRectangle((300.0, 0.0), 0.3, 48.0, 24.0), scene])
    assert not cornell_match_any(grasp, [])


def test_as_rectangle_rejects_other_values() -> None:
    with pytest.raises(InputError, match="GraspRectangle"):
        as_rectangle(object())
    bad = Grasp(1, (0.0, 0.0), 0.0, math.nan, 0.5, "long", "long", width_px=10.0)
    with pytest.raises(InputError, match="width_m"):
        as_rectangle(bad)
    nan_center = GraspRectangle((math.nan, 0.0), 0.0, 10.0, 10.0)
    assert not cornell_match(nan_center, nan_center)
