"""Cornell-style positive grasps of synthetic objects: sliding copies along a body, their visibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasplog.datasets import ObjectSpec, SceneSpec, render_scene
from grasplog.datasets.scene import MIN_VISIBLE_FRACTION, GraspRect, Scene
from grasplog.datasets.shapes import KIND_CLASSES, build_object
from grasplog.datasets.synthetic import POSITIVE_STEP_M, visible_fraction


def _clean(objects: tuple[ObjectSpec, ...]) -> Scene:
    return render_scene(SceneSpec(objects=objects, noise=0.0, hole_rate=0.0))


def _on(mask: np.ndarray, uv: tuple[float, float]) -> bool:
    u, v = round(uv[0]), round(uv[1])
    return bool(0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and mask[v, u])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -1.9])
def test_a_lying_bottle_has_positives_all_along_its_body(yaw: float) -> None:
    (truth,) = _clean((ObjectSpec("bottle", 0.21, 0.14, yaw, lying=True),)).truth
    (grasp,) = truth.grasps
    copies = truth.sliding_grasps
    assert len(copies) >= 13  # the 150 mm body less a jaw's width, every 10 mm or closer
    points = np.array([g.point_world_m for g in copies])
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= POSITIVE_STEP_M + 1e-9
    assert np.linalg.norm(points[-1] - points[0]) == pytest.approx(0.150 - 0.020, abs=1e-6)
    # Along the body (the object's +x at yaw), at the grasp's height, the same grasp.
    body = np.array([math.cos(yaw), math.sin(yaw)])
    rel = points[:, :2] - np.array(grasp.point_world_m[:2])
    assert np.abs(rel @ np.array([-body[1], body[0]])).max() < 1e-9
    assert np.allclose(points[:, 2], grasp.point_world_m[2])
    for g in copies:
        assert g.width_m == grasp.width_m
        assert g.label == grasp.label
        assert abs(math.degrees(math.remainder(g.angle_rad - grasp.angle_rad, math.pi))) < 3.0
        assert _on(truth.mask, g.center_px)
        assert g.visible_fraction == 1.0  # nothing in front of an isolated bottle
    assert truth.positives() == truth.grasps + copies


def test_a_crossed_bottle_keeps_only_its_visible_positives() -> None:
    below = ObjectSpec("bottle", 0.21, 0.14, 0.0, lying=True)
    above = ObjectSpec("bottle", 0.19, 0.14, math.pi / 2, lying=True, color_rgb=(200, 40, 40))
    truth = _clean((below, above)).truth[0]
    (middle,) = truth.grasps
    assert middle.visible_fraction < MIN_VISIBLE_FRACTION  # the crossing bottle lies over it
    assert not _on(truth.mask, middle.center_px)
    strict = truth.positives(visible_only=True)
    assert middle not in strict
    assert 0 < len(strict) < len(truth.sliding_grasps)  # the two visible ends only
    for g in strict:
        assert g.visible_fraction >= MIN_VISIBLE_FRACTION
        assert _on(truth.mask, g.center_px)
    # The default set keeps the object's own grasps (the single-rect truth) as they were.
    assert truth.positives()[0] is middle


@pytest.mark.parametrize("kind", ["mug", "tape_roll", "nut", "scissors", "puck", "washer"])
def test_kinds_without_a_constant_section_have_no_sliding_copies(kind: str) -> None:
    (truth,) = _clean((ObjectSpec(kind, 0.21, 0.14, 0.3),)).truth
    assert truth.sliding_grasps == ()
    assert truth.positives() == truth.grasps


def test_a_standing_bottle_does_not_slide() -> None:
    model = build_object("bottle", color_rgb=None, lying=False, scale=1.0)
    assert all(g.slide_m == (0.0, 0.0) for g in model.grasps)


@pytest.mark.parametrize("kind", sorted(KIND_CLASSES))
def test_sliding_ranges_keep_the_jaws_on_the_object(kind: str) -> None:
    model = build_object(kind, color_rgb=None, lying=kind == "bottle", scale=1.3)
    unscaled = build_object(kind, color_rgb=None, lying=kind == "bottle", scale=1.0)
    for g, g1 in zip(model.grasps, unscaled.grasps, strict=True):
        low, high = g.slide_m
        assert low <= 0.0 <= high  # the grasp itself is on its range
        assert (low, high) == pytest.approx((1.3 * g1.slide_m[0], 1.3 * g1.slide_m[1]))


def test_visible_fraction_counts_the_hidden_share_under_the_rectangle() -> None:
    amodal = np.zeros((100, 200), bool)
    amodal[40:60, 20:180] = True
    mask = amodal.copy()
    mask[:, 100:] = False  # another object hides the right half
    rect = GraspRect(center_px=(100.0, 50.0), angle_rad=0.0, width_px=81.0, jaw_px=21.0, width_m=0.05)
    assert visible_fraction(rect, mask=mask, amodal=amodal) == pytest.approx(0.5, abs=0.03)
    left = GraspRect(center_px=(60.0, 50.0), angle_rad=math.pi / 2, width_px=30.0, jaw_px=10.0, width_m=0.02)
    assert visible_fraction(left, mask=mask, amodal=amodal) == 1.0
    outside = GraspRect(center_px=(500.0, 50.0), angle_rad=0.0, width_px=10.0, jaw_px=10.0, width_m=0.02)
    assert visible_fraction(outside, mask=mask, amodal=amodal) == 0.0


def test_a_grasp_near_the_body_end_is_right_by_any_positive_not_by_the_middle_one() -> None:
    from grasplog.pipeline.cornell import GraspRectangle, cornell_match_any

    (truth,) = _clean((ObjectSpec("bottle", 0.21, 0.14, 0.5, lying=True),)).truth
    (middle,) = truth.grasps
    end = truth.sliding_grasps[1]  # 55 mm from the middle, towards the base
    # A prediction 3 px off that copy, 4° turned, a little wide: right by Cornell's any-of rule.
    pred = GraspRectangle(
        (end.center_px[0] + 3.0, end.center_px[1]),
        end.angle_rad + math.radians(4.0),
        end.width_px * 1.1,
        end.jaw_px,
    )
    assert cornell_match_any(pred, truth.positives())
    assert not cornell_match_any(pred, truth.grasps)  # the single-rect truth misses it
    assert math.dist(pred.center_px, middle.center_px) > 2 * middle.jaw_px
    # Turned beyond 30°, or off the body, it is wrong by either.
    turned = GraspRectangle(
        pred.center_px, pred.angle_rad + math.radians(35.0), pred.length_px, pred.height_px
    )
    assert not cornell_match_any(turned, truth.positives())
    off = GraspRectangle(
        (pred.center_px[0], pred.center_px[1] + 200.0), pred.angle_rad, pred.length_px, pred.height_px
    )
    assert not cornell_match_any(off, truth.positives())
