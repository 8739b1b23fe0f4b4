"""Ground truth of synthetic scenes: masks, depths, grasps, determinism, bench-v1's holes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grasplog.datasets import (
    KIND_CLASSES,
    SCENE_PRESETS,
    ObjectSpec,
    Scene,
    SceneSpec,
    make_scene,
    render_scene,
)
from grasplog.datasets.camera import CAMERA_PRESETS
from grasplog.datasets.shapes import build_object
from grasplog.datasets.synthetic import resolve_preset
from grasplog.errors import DatasetError
from grasplog.types import SUBCATEGORY_TO_CATEGORY, normalize_angle_rad


def _clean(objects: tuple[ObjectSpec, ...], **kwargs: object) -> Scene:
    spec = SceneSpec(objects=objects, noise=0.0, hole_rate=0.0, **kwargs)  # type: ignore[arg-type]
    return render_scene(spec)


def _hull_mask(scene: Scene, index: int) -> np.ndarray:
    """Independent projection: the union of each part's convex hull of projected vertices.

    Exact for parts with convex outlines (the projection of a convex solid is the hull
    of its projected vertices); parts with holes project to their filled outline.
    """
    truth = scene.truth[index]
    model = build_object(truth.kind, color_rgb=None, lying=truth.spec.lying, scale=truth.spec.scale)
    calib = scene.observation.calibration
    T_cw = np.linalg.inv(calib.T_world_from_camera)
    K = calib.color.K()
    mask = np.zeros((calib.color.height, calib.color.width), np.uint8)
    for part in model.parts:
        T = T_cw @ truth.T_world_from_object @ part.T_object_from_part
        pts = []
        for z in (part.z0, part.z1):
            local = np.concatenate([part.outline, np.full((len(part.outline), 1), z)], axis=1)
            pts.append(local @ T[:3, :3].T + T[:3, 3])
        cam = np.concatenate(pts)
        uv = (cam[:, :2] / cam[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv * 16).astype(np.int32)), 1, cv2.LINE_8, 4)
    return mask.astype(bool)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.parametrize(
    ("kind", "lying"),
    [
        ("puck", False),
        ("bottle", False),
        ("bottle", True),
        ("ruler", False),
        ("nut", False),
        ("pen", False),
        ("knife", False),
        ("screwdriver", False),
        ("hex_key", False),
    ],
)
def test_mask_matches_projection_of_convex_parts(kind: str, lying: bool) -> None:
    scene = _clean((ObjectSpec(kind, 0.18, 0.16, 0.4, lying=lying),))
    hull = _hull_mask(scene, 0)
    mask = scene.truth[0].mask
    filled = mask.copy()
    if kind == "nut":  # the hole shows the table: compare the filled outline
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = cv2.drawContours(np.zeros(mask.shape, np.uint8), contours, -1, 1, -1).astype(bool)
    assert _iou(filled, hull) > 0.85
    # Every disagreement is within one pixel of the projected outline.
    kernel = np.ones((3, 3), np.uint8)
    grown = cv2.dilate(hull.astype(np.uint8), kernel).astype(bool)
    shrunk = cv2.erode(hull.astype(np.uint8), kernel).astype(bool)
    assert not (filled & ~grown).any()
    assert not (shrunk & ~filled).any()
    assert scene.truth[0].occluded_fraction == pytest.approx(0.0, abs=0.01)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(sorted(KIND_CLASSES)),
    x=st.floats(0.08, 0.32),
    y=st.floats(0.06, 0.24),
    yaw=st.floats(-math.pi, math.pi),
)
def test_mask_stays_inside_projection_hull(kind: str, x: float, y: float, yaw: float) -> None:
    scene = _clean((ObjectSpec(kind, x, y, yaw),))
    hull = cv2.dilate(_hull_mask(scene, 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    mask = scene.truth[0].mask
    assert mask.sum() > 20
    assert (mask & ~hull).sum() <= 0.01 * mask.sum()


def _ray_plane_depth(scene: Scene, u: float, v: float, z_world: float) -> float:
    calib = scene.observation.calibration
    K = calib.color.K()
    ray_cam = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    T = calib.T_world_from_camera
    origin, direction = T[:3, 3], T[:3, :3] @ ray_cam
    s = (z_world - origin[2]) / direction[2]  # the ray's depth (camera z) is s, as ray_cam[2] = 1
    return float(s)


@pytest.mark.parametrize("mount", ["fixed", "hand"])
def test_depth_is_table_distance_minus_object_height(mount: str) -> None:
    scene = _clean((ObjectSpec("puck", 0.20, 0.15, 0.0),), mount=mount)
    truth = scene.truth[0]
    calib = scene.observation.calibration
    T_cw = np.linalg.inv(calib.T_world_from_camera)
    top = T_cw @ np.array([0.20, 0.15, truth.height_m, 1.0])
    K = calib.color.K()
    u, v = K[0, 0] * top[0] / top[2] + K[0, 2], K[1, 1] * top[1] / top[2] + K[1, 2]
    ui, vi = round(u), round(v)
    expected = _ray_plane_depth(scene, ui, vi, truth.height_m)
    assert scene.clean_depth_m[vi, ui] == pytest.approx(expected, abs=1e-5)
    table_u, table_v = 20, calib.color.height - 20
    assert scene.clean_depth_m[table_v, table_u] == pytest.approx(
        _ray_plane_depth(scene, table_u, table_v, 0.0), abs=1e-5
    )
    if mount == "hand":  # straight down: depth is the camera height minus the puck's height
        assert scene.clean_depth_m[vi, ui] == pytest.approx(0.45 - truth.height_m, abs=1e-5)
    # The measured depth (noise off) at the colour pixel's depth pixel agrees to the unit.
    A = calib.color_to_depth
    du, dv = A @ np.array([ui, vi, 1.0])
    raw = scene.observation.depth.raw[round(dv), round(du)]
    assert raw * calib.depth_scale_m == pytest.approx(expected, abs=0.0015)


def test_true_depth_is_mean_clean_depth_over_visible_mask() -> None:
    scene = make_scene(seed=4, preset="touching")
    for truth in scene.truth:
        if truth.mask.any():
            assert truth.true_depth_m == pytest.approx(
                float(scene.clean_depth_m[truth.mask].mean()), rel=1e-6
            )


def test_stacked_object_rests_on_the_one_below() -> None:
    below = ObjectSpec("bottle", 0.20, 0.15, 0.0, lying=True)
    above = ObjectSpec("bottle", 0.20, 0.15, math.pi / 2, lying=True, color_rgb=(200, 40, 40))
    scene = _clean((below, above))
    r = 0.033
    assert scene.truth[1].base_z_m == pytest.approx(2 * r, abs=1e-9)
    assert scene.truth[0].base_z_m == 0.0
    assert scene.truth[0].occluded_fraction > 0.1
    assert scene.truth[1].occluded_fraction < 0.01
    assert scene.truth[1].true_depth_m < scene.truth[0].true_depth_m
    masks = np.stack([t.mask for t in scene.truth])
    assert masks.sum(axis=0).max() == 1  # visible masks never overlap


def _on_mask(mask: np.ndarray, u: float, v: float) -> bool:
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))
    ui, vi = round(u), round(v)
    return bool(0 <= vi < mask.shape[0] and 0 <= ui < mask.shape[1] and grown[vi, ui])


_ACROSS_A_HOLE = {"ring_outside", "grip", "flats"}


@pytest.mark.parametrize("kind", sorted(KIND_CLASSES))
def test_grasp_rectangles_lie_on_the_object(kind: str) -> None:
    scene = _clean((ObjectSpec(kind, 0.21, 0.14, 0.7),))
    truth = scene.truth[0]
    assert truth.grasps
    for grasp in truth.grasps:
        assert -math.pi / 2 <= grasp.angle_rad < math.pi / 2
        axis = np.array([math.cos(grasp.angle_rad), math.sin(grasp.angle_rad)])
        center = np.array(grasp.center_px)
        for f in (-0.45, 0.45):  # where the fingers touch
            assert _on_mask(truth.mask, *(center + f * grasp.width_px * axis)), (kind, grasp.label, f)
        if grasp.label not in _ACROSS_A_HOLE:
            assert _on_mask(truth.mask, *center), (kind, grasp.label)
        # The jaws close from outside: just beyond the opening is off the object (for
        # low objects; a tall one's lower body shows beyond it in a tilted view).
        if (
            grasp.label in {"shaft", "body", "long_arm", "handle", "middle", "shank"}
            and truth.height_m < 0.05
        ):
            for f in (-0.5, 0.5):
                outside = center + (f * grasp.width_px + math.copysign(3.0, f)) * axis
                assert not truth.mask[round(outside[1]), round(outside[0])], (kind, grasp.label)


def test_grasp_angle_follows_the_object_yaw() -> None:
    for yaw in (0.0, 0.5, 1.2, -0.9):
        scene = _clean((ObjectSpec("pen", 0.20, 0.15, yaw),), mount="hand")
        grasp = scene.truth[0].grasps[0]
        # Straight down with image +u = world +x and +v = world -y: a closing axis along
        # object +y at yaw ψ appears at -(ψ + π/2) in the image.
        assert grasp.angle_rad == pytest.approx(normalize_angle_rad(-(yaw + math.pi / 2)), abs=1e-6)
        assert grasp.width_m == pytest.approx(0.011, abs=1e-9)


def test_classes_follow_the_design_table() -> None:
    for kind, (category, subcategory) in KIND_CLASSES.items():
        assert SUBCATEGORY_TO_CATEGORY[subcategory] == category, kind
    scene = make_scene(seed=2, preset="isolated", n_objects=4)
    for truth in scene.truth:
        assert (truth.category, truth.subcategory) == KIND_CLASSES[truth.kind]
    ids = [t.instance_id for t in scene.truth]
    assert ids == list(range(1, len(ids) + 1))


def test_calibration_square_is_a_marker_not_an_object() -> None:
    scene = _clean((ObjectSpec("calibration_square", 0.03, 0.03, 0.0), ObjectSpec("pen", 0.25, 0.15, 0.3)))
    assert [t.kind for t in scene.truth] == ["pen"]
    assert scene.truth[0].instance_id == 1
    (marker,) = scene.markers
    assert np.allclose(marker.corners_world_m[0, :2], (0.0, 0.0), atol=1e-12)  # the world origin
    side = np.linalg.norm(marker.corners_world_m[1] - marker.corners_world_m[0])
    assert side == pytest.approx(0.06)
    u, v = marker.corners_px.mean(axis=0)
    assert marker.mask[round(v), round(u)]
    assert scene.instance_ids[round(v), round(u)] == 0
    # The square is on the table, so it is part of the background plate too.
    plate = scene.background_plate.pixels.astype(int)
    assert plate[round(v), round(u)].mean() < 60


def test_ground_truth_helpers_agree_with_truth() -> None:
    scene = make_scene(seed=7, preset="stacked", stamp_ns=123)
    dets = scene.ground_truth_detections()
    depths = scene.ground_truth_depths()
    grasps = scene.ground_truth_grasps()
    visible = [t for t in scene.truth if t.mask.any()]
    assert len(dets) == len(visible) == len(depths.objects)
    assert dets.stamp_ns == depths.stamp_ns == grasps.stamp_ns == 123
    nearest = min(visible, key=lambda t: t.true_depth_m)
    assert depths.target_id == grasps.target_id == nearest.instance_id
    target = grasps.target()
    assert target is not None
    assert target.instance_id == nearest.instance_id
    assert target.pose_camera is not None
    assert target.pose_base is not None
    # The gripper sits between the fingertips, where the rectangle's centre looks.
    K = scene.observation.calibration.color.K()
    x, y, z = target.pose_camera.position_m
    assert (K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]) == pytest.approx(target.center_px, abs=1e-6)
    assert z == pytest.approx(target.depth_m)
    assert [g.instance_id for g in grasps.grasps] == [t.instance_id for t in visible]  # one each
    every = scene.ground_truth_grasps(all_grasps=True)
    assert len(every.grasps) == sum(len(t.grasps) for t in visible)
    for det in dets:
        x0, y0, x1, y1 = det.bbox_px
        assert det.mask[y0:y1, x0:x1].sum() == det.mask.sum()


def test_same_seed_same_arrays_different_seed_different() -> None:
    a = make_scene(seed=11, preset="bench-v1")
    b = make_scene(seed=11, preset="bench-v1")
    c = make_scene(seed=12, preset="bench-v1")
    assert np.array_equal(a.observation.color.pixels, b.observation.color.pixels)
    assert np.array_equal(a.observation.depth.raw, b.observation.depth.raw)
    assert np.array_equal(a.background_plate.pixels, b.background_plate.pixels)
    assert np.array_equal(a.instance_ids, b.instance_ids)
    assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a.truth, b.truth, strict=True))
    assert not np.array_equal(a.observation.color.pixels, c.observation.color.pixels)
    assert not np.array_equal(a.observation.depth.raw, c.observation.depth.raw)


@pytest.mark.parametrize("preset", SCENE_PRESETS)
def test_every_preset_renders_objects(preset: str) -> None:
    scene = make_scene(seed=1, preset=preset)
    assert scene.truth
    assert scene.observation.color.pixels.shape == (480, 640, 3)
    assert scene.observation.depth.raw.dtype == np.uint16
    assert sum(t.mask.any() for t in scene.truth) >= 1


def test_stacked_preset_has_overlapping_bottles_of_several_colours() -> None:
    scene = make_scene(seed=3, preset="stacked")
    assert {t.kind for t in scene.truth} == {"bottle"}
    assert len({t.spec.color_rgb for t in scene.truth}) == len(scene.truth)
    assert any(t.base_z_m > 0.05 for t in scene.truth)
    assert any(t.occluded_fraction > 0.05 for t in scene.truth)


def test_tools_preset_is_one_colour() -> None:
    scene = make_scene(seed=5, preset="tools")
    assert {t.kind for t in scene.truth} <= {"screw", "nut", "washer", "hex_key", "wrench"}
    assert len({t.spec.color_rgb for t in scene.truth}) == 1


def _missing_inside_objects(scene: Scene) -> float:
    objects = scene.instance_ids > 0
    calib = scene.observation.calibration
    vs, us = np.nonzero(objects)
    A = calib.color_to_depth
    du = np.round(A[0, 0] * us + A[0, 1] * vs + A[0, 2]).astype(int)
    dv = np.round(A[1, 0] * us + A[1, 1] * vs + A[1, 2]).astype(int)
    raw = scene.observation.depth.raw
    inside = (du >= 0) & (du < raw.shape[1]) & (dv >= 0) & (dv < raw.shape[0])
    measured = np.zeros(len(us), bool)
    measured[inside] = raw[dv[inside], du[inside]] > 0
    return 1.0 - float(measured.mean())


def test_bench_v1_worst_frames_miss_a_third_of_object_depth() -> None:
    missing = [_missing_inside_objects(make_scene(seed=seed, preset="bench-v1")) for seed in range(24)]
    assert max(missing) >= 0.30
    assert float(np.median(missing)) < 0.30  # most frames are usable
    assert min(missing) > 0.0  # no frame is perfect


def test_depth_band_where_fields_of_view_differ() -> None:
    scene = _clean((ObjectSpec("puck", 0.2, 0.15, 0.0),))
    raw = scene.observation.depth.raw
    left, top, right, bottom = resolve_preset(scene.spec).invalid_band_px
    assert left > 0
    assert not raw[:, :left].any()
    assert (
        raw[:, left:].all()
        if not (top or right or bottom)
        else raw[top : raw.shape[0] - bottom, left : raw.shape[1] - right].all()
    )


def test_l515_scene_has_its_resolutions_and_depth_unit() -> None:
    scene = make_scene(seed=0, preset="isolated", camera="l515", width=1280, height=720)
    calib = scene.observation.calibration
    assert scene.observation.color.pixels.shape == (720, 1280, 3)
    assert scene.observation.depth.raw.shape == (480, 640)
    assert calib.native_depth_unit_m == 0.00025
    assert calib.depth_scale_m == 0.001
    assert CAMERA_PRESETS["l515"].depth.width == 640


def test_bad_input_raises_dataset_error() -> None:
    with pytest.raises(DatasetError):
        make_scene(seed=0, preset="nope")
    with pytest.raises(DatasetError):
        render_scene(SceneSpec(objects=(ObjectSpec("teapot", 0.1, 0.1),)))
    with pytest.raises(DatasetError):
        SceneSpec(objects=(), background="marble")  # type: ignore[arg-type]
    with pytest.raises(DatasetError):
        render_scene(SceneSpec(objects=(), camera="kinect"))
    with pytest.raises(DatasetError):
        render_scene(SceneSpec(objects=(ObjectSpec("pen", 0.1, 0.1, lying=True),)))
