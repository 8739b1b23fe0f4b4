"""The grasp stage: rule per category, angle method by config, metres, feasibility, target."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.datasets.scene import Scene
from grasplog.errors import ConfigError
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.grasp import RulesGraspConfig, RulesGraspStage, metres_per_pixel
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    Category,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    ObjectDepth,
    ObjectDepthArray,
    Observation,
    Subcategory,
    normalize_angle_rad,
)

H, W = 360, 480
FX = 500.0
INTRINSICS = CameraIntrinsics(width=W, height=H, fx=FX, fy=FX, cx=239.5, cy=179.5)
OBSERVATION = Observation(
    color=ColorImage(stamp_ns=11, pixels=np.zeros((H, W, 3), np.uint8)),
    depth=DepthImage(stamp_ns=11, raw=np.full((H, W), 500, np.uint16)),
    calibration=CameraCalibration(color=INTRINSICS, depth=INTRINSICS),
)


def _box_mask(center: tuple[float, float], size: tuple[float, float], angle_deg: float) -> np.ndarray:
    img = np.zeros((H, W), np.uint8)
    pts = cv2.boxPoints((center, size, angle_deg))
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 1, shift=4)
    return img > 0


def _detection(instance_id: int, mask: np.ndarray, category: Category, subcategory: Subcategory) -> Detection:
    rows, cols = np.nonzero(mask)
    box = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
    return Detection(instance_id, box, category, subcategory, 1.0, mask)


def _depths(values: dict[int, float], target_id: int) -> ObjectDepthArray:
    objects = tuple(
        ObjectDepth(
            instance_id=i, methods=(("delete", d),), chosen_method="delete", depth_m=d, valid_fraction=1.0
        )
        for i, d in values.items()
    )
    return ObjectDepthArray(stamp_ns=11, objects=objects, target_id=target_id)


def _stage(**params: object) -> RulesGraspStage:
    info = get_stage("grasp", "rules")
    config = info.config_cls(**params)
    config.validate()
    stage = info.factory(config, StageContext())
    assert isinstance(stage, RulesGraspStage)
    return stage


def _axis_error_deg(a_rad: float, b_rad: float) -> float:
    return abs(math.degrees(normalize_angle_rad(a_rad - b_rad)))


def _scene() -> DetectionArray:
    pen = _box_mask((120.0, 90.0), (200.0, 20.0), 25.0)
    ring = np.zeros((H, W), np.uint8)
    cv2.circle(ring, (360, 90), 60, 1, -1)
    cv2.circle(ring, (360, 90), 35, 0, -1)
    bottle = _box_mask((240.0, 270.0), (240.0, 70.0), -10.0)
    return DetectionArray(
        stamp_ns=11,
        width=W,
        height=H,
        detections=(
            _detection(1, pen, "long", "long"),
            _detection(2, ring > 0, "circle", "hollow"),
            _detection(3, bottle, "columnar", "plain"),
        ),
    )


def test_one_grasp_per_object_in_metres_with_the_depth_target() -> None:
    grasps = _stage()(OBSERVATION, _scene(), _depths({1: 0.5, 2: 0.5, 3: 0.4}, target_id=3))
    assert grasps.stamp_ns == 11
    assert grasps.target_id == 3
    assert grasps.target() is not None
    pen, ring, bottle = grasps.grasps
    assert (pen.rule, ring.rule, bottle.rule) == ("long.lsd", "circle.inner_contour", "columnar.lsd")
    assert _axis_error_deg(pen.angle_rad, math.radians(25.0 + 90.0)) <= 2.0
    assert pen.width_m == pytest.approx(pen.width_px * 0.5 / FX)  # pinhole: z / f per pixel
    assert pen.width_m == pytest.approx(0.020, abs=0.003)
    assert pen.feasible
    assert pen.stamp_ns == 11
    assert pen.jaw_m == 0.02
    assert pen.depth_m == 0.5
    assert ring.width_m == pytest.approx(121 * 0.5 / FX, abs=0.002)  # 121 mm: wider than the gripper
    assert not ring.feasible  # kept, marked infeasible
    assert bottle.width_m == pytest.approx(70 * 0.4 / FX, abs=0.003)
    assert all(-math.pi / 2 <= g.angle_rad < math.pi / 2 for g in grasps.grasps)


def test_the_opening_limit_is_configurable() -> None:
    grasps = _stage(max_opening_m=0.15)(OBSERVATION, _scene(), _depths({1: 0.5, 2: 0.5, 3: 0.4}, target_id=1))
    assert all(g.feasible for g in grasps.grasps)


def test_an_object_without_depth_is_infeasible() -> None:
    grasps = _stage()(OBSERVATION, _scene(), _depths({1: math.nan, 2: 0.5}, target_id=2))
    pen = grasps.grasps[0]
    assert math.isnan(pen.width_m)
    assert not pen.feasible
    assert pen.quality == 0.0
    assert len(grasps.grasps) == 3  # object 3 has no depth entry at all: still a candidate


def test_angle_method_per_category_and_globally() -> None:
    depths = _depths({1: 0.5, 2: 0.5, 3: 0.4}, target_id=1)
    per_category = _stage(circle_angle="rotation_search")(OBSERVATION, _scene(), depths)
    assert [g.rule for g in per_category.grasps] == [
        "long.lsd",
        "circle.inner_contour+rotation_search",
        "columnar.lsd",
    ]
    everywhere = _stage(angle_method="rotation_search", long_angle="rules")(OBSERVATION, _scene(), depths)
    assert [g.rule for g in everywhere.grasps] == [
        "long.lsd",
        "circle.inner_contour+rotation_search",
        "columnar.lsd+rotation_search",
    ]
    rules = _stage()(OBSERVATION, _scene(), depths)
    # Both angle methods agree on rectangles; the centre stays the rule's.
    assert _axis_error_deg(everywhere.grasps[2].angle_rad, rules.grasps[2].angle_rad) <= 2.0
    assert math.dist(everywhere.grasps[2].center_px, rules.grasps[2].center_px) <= 2.0


def test_a_standing_bottle_falls_back_to_the_rotation_search() -> None:
    disc = np.zeros((H, W), np.uint8)
    cv2.circle(disc, (240, 180), 40, 1, -1)
    dets = DetectionArray(
        stamp_ns=11, width=W, height=H, detections=(_detection(4, disc > 0, "columnar", "plain"),)
    )
    (grasp,) = _stage()(OBSERVATION, dets, _depths({4: 0.45}, target_id=4)).grasps
    assert grasp.rule == "columnar.rotation_search"
    assert math.dist(grasp.center_px, (240.0, 180.0)) <= 1.0
    assert grasp.width_m == pytest.approx(81 * 0.45 / FX, abs=0.002)


@given(
    long_axis_deg=st.floats(-180, 180),
    category=st.sampled_from(["long", "columnar"]),
    method=st.sampled_from(["rules", "rotation_search"]),
)
@settings(max_examples=40, deadline=None)
def test_closing_axis_convention_on_rotated_rectangles(
    long_axis_deg: float, category: str, method: str
) -> None:
    mask = _box_mask((240.0, 180.0), (220.0, 40.0), long_axis_deg)
    sub: Subcategory = "long" if category == "long" else "plain"
    dets = DetectionArray(stamp_ns=11, width=W, height=H, detections=(_detection(1, mask, category, sub),))  # type: ignore[arg-type]
    (grasp,) = _stage(angle_method=method)(OBSERVATION, dets, _depths({1: 0.5}, target_id=1)).grasps
    assert -math.pi / 2 <= grasp.angle_rad < math.pi / 2
    assert _axis_error_deg(grasp.angle_rad, math.radians(long_axis_deg) + math.pi / 2) <= 2.0
    assert math.dist(grasp.center_px, (240.0, 180.0)) <= 2.0
    assert grasp.width_m == pytest.approx(0.040, abs=0.004)


def test_metres_per_pixel_follows_the_axis() -> None:
    intr = CameraIntrinsics(width=W, height=H, fx=400.0, fy=800.0, cx=0.0, cy=0.0)
    assert metres_per_pixel(intr, depth_m=0.8, angle_rad=0.0) == pytest.approx(0.002)
    assert metres_per_pixel(intr, depth_m=0.8, angle_rad=math.pi / 2) == pytest.approx(0.001)


def test_outputs_are_deterministic() -> None:
    depths = _depths({1: 0.5, 2: 0.5, 3: 0.4}, target_id=3)
    assert _stage()(OBSERVATION, _scene(), depths) == _stage()(OBSERVATION, _scene(), depths)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"jaw_m": 0.0}, "jaw_m"),
        ({"max_opening_m": -1.0}, "max_opening_m"),
        ({"rotation_step_deg": 0.0}, "rotation_step_deg"),
        ({"mug_body_kernel_ratio": 1.5}, "mug_body_kernel_ratio"),
        ({"opening": "laser"}, "opening"),
        ({"columnar_center": "middle"}, "columnar_center"),
        ({"below_top_mm": -1.0}, "below_top_mm"),
        ({"min_height_mm": -1.0}, "min_height_mm"),
        ({"footprint_erode_px": -1}, "footprint_erode_px"),
    ],
)
def test_config_is_validated(params: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RulesGraspConfig(**params).validate()  # type: ignore[arg-type]


def test_angle_for_resolves_global() -> None:
    config = RulesGraspConfig(angle_method="rotation_search", blade_angle="rules")
    assert config.angle_for("long") == "rotation_search"
    assert config.angle_for("blade") == "rules"


@pytest.mark.parametrize("seed", [1, 2, 4])
def test_synthetic_isolated_scene_grasps_match_the_truth(seed: int) -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.pipeline.cornell import cornell_match
    from grasplog.pipeline.stages.depth import ImputationDepthConfig, ImputationDepthStage

    scene = make_scene(seed=seed, preset="isolated")
    detections = scene.ground_truth_detections()
    depths = ImputationDepthStage(ImputationDepthConfig(), StageContext())(scene.observation, detections)
    grasps = _stage()(scene.observation, detections, depths)
    assert grasps.target_id == depths.target_id
    truth = {t.instance_id: t for t in scene.truth}
    symmetric = {"tape_roll", "puck", "washer", "nut"}
    for grasp in grasps.grasps:
        t = truth[grasp.instance_id]
        rects = list(t.grasps)
        if t.kind in symmetric:  # any closing axis grips a round object
            rects = [type(r)(r.center_px, grasp.angle_rad, r.width_px, r.jaw_px, r.width_m) for r in rects]
        assert any(cornell_match(grasp, r) for r in rects), (t.kind, grasp)
        assert grasp.feasible == (grasp.width_m <= 0.08)


@pytest.mark.parametrize(
    ("category", "subcategory"),
    [
        ("long", "long"),
        ("circle", "hollow"),
        ("circle", "solid"),
        ("columnar", "plain"),
        ("columnar", "with_handle"),
        ("blade", "blade_with_grasp"),
        ("blade", "round_grasp"),
    ],
)
@pytest.mark.parametrize("shape", ["pixel", "line", "edge"])
def test_degenerate_masks_still_give_a_normalised_grasp(
    category: Category, subcategory: Subcategory, shape: str
) -> None:
    mask = np.zeros((H, W), bool)
    if shape == "pixel":
        mask[10, 10] = True
    elif shape == "line":
        mask[10, 5:40] = True
    else:
        mask[:, :3] = True  # a sliver along the image border
    dets = DetectionArray(
        stamp_ns=11, width=W, height=H, detections=(_detection(1, mask, category, subcategory),)
    )
    for method in ("rules", "rotation_search"):
        (grasp,) = _stage(angle_method=method)(OBSERVATION, dets, _depths({1: 0.5}, target_id=1)).grasps
        assert -math.pi / 2 <= grasp.angle_rad < math.pi / 2
        assert math.isfinite(grasp.width_px)
        assert grasp.width_px >= 1.0


def _crossed_bottles() -> tuple[Scene, DetectionArray, ObjectDepthArray]:
    from grasplog.datasets import ObjectSpec, SceneSpec, render_scene
    from grasplog.pipeline.stages.depth import ImputationDepthConfig, ImputationDepthStage

    below = ObjectSpec("bottle", 0.21, 0.14, 0.4, lying=True)
    above = ObjectSpec("bottle", 0.20, 0.14, 0.4 + math.pi / 2, lying=True, color_rgb=(200, 40, 40))
    scene = render_scene(SceneSpec(objects=(below, above), noise=0.0, hole_rate=0.0))
    detections = scene.ground_truth_detections()
    depths = ImputationDepthStage(ImputationDepthConfig(), StageContext())(scene.observation, detections)
    return scene, detections, depths


def test_a_crossed_bottle_is_grasped_across_its_visible_body() -> None:
    from grasplog.pipeline.cornell import GraspRectangle, cornell_match_any

    scene, detections, depths = _crossed_bottles()
    truth = scene.truth[0]
    assert not truth.mask[round(truth.grasps[0].center_px[1]), round(truth.grasps[0].center_px[0])]
    grasps = {g.instance_id: g for g in _stage()(scene.observation, detections, depths).grasps}
    grasp = grasps[truth.instance_id]
    assert grasp.rule.endswith("+visible")
    # Across the body axis, as the truth closes.
    assert _axis_error_deg(grasp.angle_rad, truth.grasps[0].angle_rad) <= 6.0
    # Both jaws and the centre on the visible body, not on the bottle lying across it.
    axis = np.array([math.cos(grasp.angle_rad), math.sin(grasp.angle_rad)])
    for f in (-0.35, 0.0, 0.35):
        u, v = np.array(grasp.center_px) + f * grasp.width_px * axis
        assert truth.mask[round(v), round(u)], f
    jaw_px = grasp.jaw_m * scene.observation.calibration.color.fx / grasp.depth_m
    pred = GraspRectangle(grasp.center_px, grasp.angle_rad, grasp.width_px, jaw_px)
    assert cornell_match_any(pred, truth.positives(visible_only=True))
    assert grasp.feasible


def test_a_bottle_lying_on_others_is_not_taken_for_a_standing_one() -> None:
    scene, detections, depths = _crossed_bottles()
    top = scene.truth[1]
    assert top.base_z_m > 0.05
    grasps = {g.instance_id: g for g in _stage()(scene.observation, detections, depths).grasps}
    assert "+top" not in grasps[top.instance_id].rule


def test_metric_openings_use_the_segmenters_table_plane_cached_or_not(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.pipeline import frame_cache
    from grasplog.pipeline.stages.depth import ImputationDepthConfig, ImputationDepthStage
    from grasplog.pipeline.table import default_table_plane

    scene = make_scene(seed=3, preset="isolated")
    obs, detections = scene.observation, scene.ground_truth_detections()
    depths = ImputationDepthStage(ImputationDepthConfig(), StageContext())(obs, detections)
    frame_cache.clear()
    asked: list[int] = []
    fit = frame_cache.work_grid_plane

    def counted(observation: Observation, **kwargs: Any) -> Any:
        asked.append(kwargs["step"])
        return fit(observation, **kwargs)

    monkeypatch.setattr(frame_cache, "work_grid_plane", counted)
    cold = _stage()(obs, detections, depths)
    assert asked == [2]  # the classical segmenter's work grid at 640 px, its default fit
    plane = default_table_plane(obs, seed=0)
    assert plane is not None
    assert plane.inlier_fraction > 0.5
    assert _stage()(obs, detections, depths) == cold  # a cache hit gives the same grasps
    frame_cache.clear()
    assert _stage()(obs, detections, depths) == cold
