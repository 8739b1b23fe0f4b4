"""Metric openings on the table plane: an oblique camera over a ray-cast box and cylinder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.pipeline import frame_cache
from grasplog.pipeline.grasp_metric import (
    band_extent_m,
    image_angle_rad,
    narrowest_direction,
    object_footprint,
    plane_direction,
    plane_point,
    top_center_px,
)
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.grasp import RulesGraspStage
from grasplog.pipeline.tableplane import TablePlane
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    ObjectDepth,
    ObjectDepthArray,
    Observation,
    normalize_angle_rad,
)

H, W = 240, 320
INTR = CameraIntrinsics(width=W, height=H, fx=308.0, fy=308.0, cx=159.5, cy=119.5)
TILT_RAD = math.radians(62.0)  # the optical axis 62° from the table's normal: a RealSense on a tripod
#: A cereal box, 210 × 60 × 120 mm: wide in the image, 60 mm thin.
BOX_HALF_M = (0.105, 0.03, 0.06)
#: A standing cylinder's height (m).
CYLINDER_H_M = 0.12


def _camera_from_table() -> tuple[np.ndarray, np.ndarray]:
    """(R, t): p_camera = R @ p_table + t; the table is z = 0, the camera 0.5 m from the origin."""
    # Camera axes in table coordinates: x right, z (optical) towards the origin, y down the image.
    z_axis = np.array([0.0, math.sin(TILT_RAD), -math.cos(TILT_RAD)])
    x_axis = np.array([1.0, 0.0, 0.0])
    y_axis = np.cross(z_axis, x_axis)
    R = np.stack([x_axis, y_axis, z_axis])  # rows: camera axes in table frame
    centre = -0.5 * z_axis  # the camera sits 0.5 m back along its axis from the table origin
    return R, -R @ centre


def _ray_cast(
    *, box_half_m: tuple[float, float, float] | None = None, yaw_deg: float = 0.0, cylinder_r_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m) and object mask of the table with one box (half sizes, turned by yaw) or cylinder on it."""
    R, t = _camera_from_table()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays_cam = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], axis=-1)
    origin = -R.T @ t  # camera centre in table frame
    dirs = rays_cam @ R  # = (R.T @ ray) per pixel
    # The table plane z = 0.
    s_table = -origin[2] / dirs[..., 2]
    s_obj = np.full((H, W), np.inf)
    yaw = math.radians(yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    # Object frame: turned by yaw about the table's z.
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    o = rot @ origin
    d = dirs @ rot.T
    if box_half_m is not None:
        hx, hy, hz = box_half_m
        low = np.array([-hx, -hy, 0.0])
        high = np.array([hx, hy, 2 * hz])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (low - o) / d
            t1 = (high - o) / d
        near = np.nanmax(np.minimum(t0, t1), axis=-1)
        far = np.nanmin(np.maximum(t0, t1), axis=-1)
        hit = (near <= far) & (far > 0)
        s_obj = np.where(hit, near, np.inf)
    if cylinder_r_m > 0:
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2 * (o[0] * d[..., 0] + o[1] * d[..., 1])
        cc = o[0] ** 2 + o[1] ** 2 - cylinder_r_m**2
        disc = b * b - 4 * a * cc
        root = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z_hit = o[2] + root * d[..., 2]
        side = (disc > 0) & (z_hit >= 0) & (z_hit <= CYLINDER_H_M)
        s_top = (CYLINDER_H_M - o[2]) / d[..., 2]
        px, py = o[0] + s_top * d[..., 0], o[1] + s_top * d[..., 1]
        top = (px**2 + py**2 <= cylinder_r_m**2) & (s_top > 0)
        s_obj = np.where(side, root, np.inf)
        s_obj = np.where(top & (s_top < s_obj), s_top, s_obj)
    mask = np.isfinite(s_obj) & (s_obj < s_table)
    s = np.where(mask, s_obj, s_table)
    depth = (s * rays_cam[..., 2]).astype(np.float32)  # the ray's camera z is 1 per unit s
    return depth, mask


def _plane() -> TablePlane:
    R, t = _camera_from_table()
    normal = R @ np.array([0.0, 0.0, 1.0])
    offset = -float(normal @ t)
    if offset < 0:
        normal, offset = -normal, -offset
    return TablePlane(normal=tuple(float(x) for x in normal), offset_m=offset, inlier_fraction=1.0)


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.nonzero(mask)
    return int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1


@given(yaw_deg=st.floats(0.0, 180.0))
@settings(max_examples=8, deadline=None)
def test_an_oblique_box_is_as_thin_as_it_is(yaw_deg: float) -> None:
    depth, mask = _ray_cast(box_half_m=BOX_HALF_M, yaw_deg=yaw_deg)
    # Ray-cast depth has no mixed silhouette pixels: no erosion (it would shave the top's
    # far edge, seen at a grazing angle).
    fp = object_footprint(
        depth_m=depth, mask=mask, bbox_px=_bbox(mask), intrinsics=INTR, plane=_plane(), erode_px=0
    )
    assert fp is not None
    direction, width_m, _ = narrowest_direction(fp)
    assert width_m == pytest.approx(0.06, abs=0.006)  # the box's 60 mm, whatever the image shows
    # The narrow direction is the box's y axis turned by yaw (an undirected axis).
    direction_table = _camera_from_table()[0].T @ (direction[0] * fp.basis[0] + direction[1] * fp.basis[1])
    assert abs(direction_table[2]) < 1e-9  # a direction in the table plane
    got = math.atan2(direction_table[1], direction_table[0])
    assert abs(normalize_angle_rad(got - (math.radians(yaw_deg) + math.pi / 2))) <= math.radians(4.0)


def test_the_jaws_band_measures_the_solid_through_its_hidden_side() -> None:
    depth, mask = _ray_cast(box_half_m=BOX_HALF_M, yaw_deg=0.0)
    fp = object_footprint(depth_m=depth, mask=mask, bbox_px=_bbox(mask), intrinsics=INTR, plane=_plane())
    assert fp is not None
    rows, cols = np.nonzero(mask)
    centre_px = (float(cols.mean()), float(rows.mean()))
    z = float(np.median(depth[mask]))
    centre_m = plane_point(fp, INTR, center_px=centre_px, depth_m=z)
    # Image-horizontal: along the box's 210 mm length.
    along = plane_direction(fp, INTR, center_px=centre_px, depth_m=z, angle_rad=0.0)
    assert band_extent_m(fp, center_m=centre_m, direction=along, jaw_m=0.02) == pytest.approx(0.21, abs=0.01)
    # Image-vertical goes along the line of sight: the camera sees only the front face, and
    # the hull closes the box's 60 mm behind it.
    across = plane_direction(fp, INTR, center_px=centre_px, depth_m=z, angle_rad=math.pi / 2)
    width = band_extent_m(
        fp, center_m=np.array([centre_m[0], fp.points_m[:, 1].mean()]), direction=across, jaw_m=0.02
    )
    assert width is not None
    assert 0.03 < width <= 0.065
    assert (
        abs(normalize_angle_rad(image_angle_rad(fp, INTR, center_px=centre_px, depth_m=z, direction=along)))
        < 0.05
    )


def test_the_stage_finds_the_oblique_box_feasible_and_pinhole_does_not() -> None:
    depth, mask = _ray_cast(box_half_m=BOX_HALF_M, yaw_deg=35.0)
    obs = Observation(
        color=ColorImage(stamp_ns=5, pixels=np.zeros((H, W, 3), np.uint8)),
        depth=DepthImage(stamp_ns=5, raw=np.round(depth * 1000).astype(np.uint16)),
        calibration=CameraCalibration(color=INTR, depth=INTR),
    )
    det = Detection(1, _bbox(mask), "columnar", "plain", 1.0, mask)
    dets = DetectionArray(stamp_ns=5, width=W, height=H, detections=(det,))
    z = float(np.median(depth[mask]))
    depths = ObjectDepthArray(
        stamp_ns=5,
        objects=(ObjectDepth(1, (("valid_median", z),), "valid_median", z, 1.0),),
        target_id=1,
    )
    info = get_stage("grasp", "rules")

    def stage(**params: object) -> RulesGraspStage:
        made = info.factory(info.config_cls(**params), StageContext())
        assert isinstance(made, RulesGraspStage)
        return made

    (metric,) = stage()(obs, dets, depths).grasps
    (pinhole,) = stage(opening="pinhole")(obs, dets, depths).grasps
    assert pinhole.width_m > 0.08
    assert not pinhole.feasible  # the image-plane width of the box's front face
    assert metric.feasible
    assert 0.05 <= metric.width_m <= 0.075
    assert mask[round(metric.center_px[1]), round(metric.center_px[0])]
    assert -math.pi / 2 <= metric.angle_rad < math.pi / 2
    # The same observation object a second time: the cached depth and plane give the same bytes.
    (again,) = stage()(obs, dets, depths).grasps
    assert again == metric or (again.width_m, again.angle_rad, again.center_px) == (
        metric.width_m,
        metric.angle_rad,
        metric.center_px,
    )
    frame_cache.clear()
    (fresh,) = stage()(obs, dets, depths).grasps
    assert (fresh.width_m, fresh.angle_rad, fresh.center_px) == (
        metric.width_m,
        metric.angle_rad,
        metric.center_px,
    )


def test_top_centre_of_a_standing_cylinder_is_on_its_axis() -> None:
    depth, mask = _ray_cast(cylinder_r_m=0.033)
    fp = object_footprint(depth_m=depth, mask=mask, bbox_px=_bbox(mask), intrinsics=INTR, plane=_plane())
    assert fp is not None
    found = top_center_px(fp, INTR, below_top_m=0.05)
    assert found is not None
    pixel, axis_m = found
    R, t = _camera_from_table()
    truth = R @ np.array([0.0, 0.0, CYLINDER_H_M - 0.05]) + t  # the axis 50 mm under the top
    truth_px = (INTR.fx * truth[0] / truth[2] + INTR.cx, INTR.fy * truth[1] / truth[2] + INTR.cy)
    assert math.dist(pixel, truth_px) < 2.0
    assert math.hypot(*(axis_m - fp.basis @ (R @ np.zeros(3) + t))) < 0.01


def test_too_few_points_above_the_table_give_no_footprint() -> None:
    _, mask = _ray_cast(box_half_m=BOX_HALF_M)
    flat, nothing = _ray_cast()  # the bare table where the box's mask is: a label on the table
    assert not nothing.any()
    assert (
        object_footprint(depth_m=flat, mask=mask, bbox_px=_bbox(mask), intrinsics=INTR, plane=_plane())
        is None
    )
    empty = np.zeros_like(mask)
    assert (
        object_footprint(depth_m=flat, mask=empty, bbox_px=(0, 0, 0, 0), intrinsics=INTR, plane=_plane())
        is None
    )


def _observation(depth: np.ndarray, stamp_ns: int = 5) -> Observation:
    return Observation(
        color=ColorImage(stamp_ns=stamp_ns, pixels=np.zeros((H, W, 3), np.uint8)),
        depth=DepthImage(stamp_ns=stamp_ns, raw=np.round(depth * 1000).astype(np.uint16)),
        calibration=CameraCalibration(color=INTR, depth=INTR),
    )


def test_the_frame_cache_is_keyed_on_the_observation_object() -> None:
    frame_cache.clear()
    depth, _ = _ray_cast(box_half_m=BOX_HALF_M)
    first, second = _observation(depth), _observation(depth)
    a = frame_cache.color_depth_m(first)
    assert frame_cache.color_depth_m(first) is a  # computed once
    assert not a.flags.writeable
    b = frame_cache.color_depth_m(second)
    assert b is not a
    assert np.array_equal(a, b)
    plane = frame_cache.table_plane(first, seed=0, stage_index=4)
    assert plane is not None
    assert frame_cache.table_plane(first, seed=0, stage_index=4) is plane
    # A third observation evicts the oldest; the value computed again is the same.
    frame_cache.color_depth_m(_observation(depth))
    frame_cache.color_depth_m(_observation(depth))
    again = frame_cache.table_plane(first, seed=0, stage_index=4)
    assert again == plane
    assert math.acos(min(1.0, float(np.dot(plane.normal, _plane().normal)))) < math.radians(1.0)
    assert plane.offset_m == pytest.approx(_plane().offset_m, abs=0.003)


def _mug_on_table() -> tuple[Observation, Detection, ObjectDepthArray]:
    """A 90 mm wide cylinder (wider than the gripper) with a 12 mm thick handle on its side."""
    depth, body = _ray_cast(cylinder_r_m=0.045)
    rows, cols = np.nonzero(body)
    handle = np.zeros_like(body)
    mid_v = int(rows.mean())
    right = int(cols.max())
    handle[mid_v - 18 : mid_v + 18, right + 1 : right + 16] = True
    handle[mid_v - 12 : mid_v + 12, right + 1 : right + 10] = False  # the handle's loop
    depth = depth.copy()
    depth[handle] = depth[mid_v, right - 2]
    mask = body | handle
    obs = _observation(depth)
    z = float(np.median(depth[mask]))
    depths = ObjectDepthArray(
        stamp_ns=5, objects=(ObjectDepth(1, (("valid_median", z),), "valid_median", z, 1.0),), target_id=1
    )
    return obs, Detection(1, _bbox(mask), "columnar", "plain", 1.0, mask), depths


def test_a_body_too_wide_is_grasped_at_its_handle_when_allowed() -> None:
    obs, det, depths = _mug_on_table()
    dets = DetectionArray(stamp_ns=5, width=W, height=H, detections=(det,))
    info = get_stage("grasp", "rules")
    # Not eroded: the ray-cast top has no mixed pixels, and its far edge sets the width.
    with_fallback = info.factory(info.config_cls(handle_fallback=True, footprint_erode_px=0), StageContext())
    without = info.factory(info.config_cls(footprint_erode_px=0), StageContext())
    (body,) = without(obs, dets, depths).grasps
    assert not body.feasible
    assert body.width_m > 0.08
    (at_handle,) = with_fallback(obs, dets, depths).grasps
    assert at_handle.rule.startswith("columnar.handle")
    assert at_handle.feasible
    assert at_handle.center_px[0] > float(np.nonzero(det.mask)[1].mean()) + 10  # on the right side


def test_the_top_centre_option_moves_a_standing_cylinder_grasp_up() -> None:
    depth, mask = _ray_cast(cylinder_r_m=0.033)
    obs = _observation(depth)
    det = Detection(1, _bbox(mask), "columnar", "plain", 1.0, mask)
    dets = DetectionArray(stamp_ns=5, width=W, height=H, detections=(det,))
    z = float(np.median(depth[mask]))
    depths = ObjectDepthArray(
        stamp_ns=5, objects=(ObjectDepth(1, (("valid_median", z),), "valid_median", z, 1.0),), target_id=1
    )
    info = get_stage("grasp", "rules")
    (rule,) = info.factory(info.config_cls(), StageContext())(obs, dets, depths).grasps
    top_stage = info.factory(info.config_cls(columnar_center="top", below_top_mm=20.0), StageContext())
    (top,) = top_stage(obs, dets, depths).grasps
    assert top.rule.endswith("+top")
    assert top.center_px[1] < rule.center_px[1] - 5  # higher in the image: nearer the top
    assert mask[round(top.center_px[1]), round(top.center_px[0])]
    assert top.feasible
    assert top.width_m == pytest.approx(0.066, abs=0.012)
