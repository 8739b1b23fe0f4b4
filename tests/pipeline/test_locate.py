"""The locate stage: grasp pixels → gripper poses in the camera and base frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.pipeline import geometry as g
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.locate import PinholeLocateConfig, PinholeLocator
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    Grasp,
    GraspArray,
    Observation,
    normalize_angle_rad,
)

COLOR = CameraIntrinsics(width=640, height=480, fx=615.0, fy=615.0, cx=320.0, cy=240.0)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    return g.make_transform(np.column_stack([x, np.cross(z, x), z]), eye)


T_WORLD_FROM_CAMERA = look_at(np.array([0.2, -0.35, 0.65]), np.array([0.2, 0.15, 0.0]))
T_BASE_FROM_WORLD = g.make_transform(g.rotation_about_axis([0, 0, 1], 0.4), [0.35, -0.2, -0.01])


def calibration(**kw: object) -> CameraCalibration:
    args: dict[str, object] = {
        "color": COLOR,
        "depth": COLOR,
        "T_world_from_camera": T_WORLD_FROM_CAMERA,
        "T_base_from_world": T_BASE_FROM_WORLD,
    }
    args.update(kw)
    return CameraCalibration(**args)  # type: ignore[arg-type]


def observation(calib: CameraCalibration) -> Observation:
    color = ColorImage(stamp_ns=5, pixels=np.zeros((480, 640, 3), np.uint8))
    return Observation(color=color, depth=None, calibration=calib)


def grasp_at_world(p_world: np.ndarray, angle_rad: float, instance_id: int = 1) -> Grasp:
    p_cam = g.transform_points(g.invert_transform(T_WORLD_FROM_CAMERA), p_world)[0]
    uv = g.project(p_cam[None], COLOR)[0]
    return Grasp(
        instance_id=instance_id,
        center_px=(float(uv[0]), float(uv[1])),
        angle_rad=angle_rad,
        width_m=0.03,
        depth_m=float(p_cam[2]),
        category="long",
        subcategory="long",
        width_px=40.0,
        stamp_ns=5,
    )


def locator(**kw: object) -> PinholeLocator:
    return PinholeLocator(PinholeLocateConfig(**kw), StageContext())  # type: ignore[arg-type]


def test_locate_is_registered_as_pinhole() -> None:
    info = get_stage("locate", "pinhole")
    assert info.factory is PinholeLocator


@given(
    x=st.floats(0.05, 0.35),
    y=st.floats(0.0, 0.3),
    angle=st.floats(-math.pi / 2, math.pi / 2 - 1e-6),
)
@settings(max_examples=60, deadline=None)
def test_grasp_pixel_maps_to_its_world_point_in_base(x: float, y: float, angle: float) -> None:
    p_world = np.array([x, y, 0.02])
    grasps = GraspArray(stamp_ns=5, grasps=(grasp_at_world(p_world, angle),), target_id=1)
    located, target = locator()(observation(calibration()), grasps)
    assert target is not None
    assert target.pose_base is not None
    assert target.pose_camera is not None
    assert target.pose_base.frame_id == "base_link"
    expected_base = g.transform_points(T_BASE_FROM_WORLD, p_world)[0]
    np.testing.assert_allclose(target.pose_base.position_m, expected_base, atol=1e-9)
    T_bg = g.matrix_from_pose(target.pose_base)
    # +z approaches straight down onto the table.
    np.testing.assert_allclose(T_bg[:3, 2], T_BASE_FROM_WORLD[:3, :3] @ [0, 0, -1.0], atol=1e-9)
    # +x, the closing axis, lies on the table and projects onto the image angle.
    T_cg = g.matrix_from_pose(target.pose_camera)
    p_cam, x_cam = T_cg[:3, 3], T_cg[:3, 0]
    uv0, uv1 = g.project(np.stack([p_cam, p_cam + 0.01 * x_cam]), COLOR)
    image_angle = math.atan2(uv1[1] - uv0[1], uv1[0] - uv0[0])
    assert abs(normalize_angle_rad(image_angle - angle)) < 1e-6
    assert located.grasps[0].pose_base is not None


def test_camera_ray_and_offset_modes() -> None:
    p_world = np.array([0.2, 0.1, 0.0])
    grasps = GraspArray(stamp_ns=5, grasps=(grasp_at_world(p_world, 0.3),), target_id=1)
    _, target = locator(approach="camera_ray", surface_offset_m=0.01)(observation(calibration()), grasps)
    assert target is not None
    assert target.pose_camera is not None
    T_cg = g.matrix_from_pose(target.pose_camera)
    p_cam = g.transform_points(g.invert_transform(T_WORLD_FROM_CAMERA), p_world)[0]
    ray = p_cam / np.linalg.norm(p_cam)
    np.testing.assert_allclose(T_cg[:3, 2], ray, atol=1e-9)
    np.testing.assert_allclose(T_cg[:3, 3], p_cam + 0.01 * ray, atol=1e-9)
    np.testing.assert_allclose(T_cg[:3, :3].T @ T_cg[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(T_cg[:3, :3]) == pytest.approx(1.0)


def test_grasps_without_depth_keep_no_pose_and_others_are_located() -> None:
    good = grasp_at_world(np.array([0.2, 0.1, 0.0]), 0.0, instance_id=2)
    bad = Grasp(
        instance_id=3,
        center_px=(100.0, 100.0),
        angle_rad=0.0,
        width_m=0.02,
        depth_m=math.nan,
        category="circle",
        subcategory="solid",
    )
    located, target = locator()(
        observation(calibration()), GraspArray(stamp_ns=5, grasps=(bad, good), target_id=3)
    )
    assert target is not None
    assert target.instance_id == 3
    assert target.pose_base is None
    assert located.grasps[1].pose_base is not None


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        ({"T_world_from_camera": None}, "no extrinsics"),
        ({"T_base_from_world": None}, "no extrinsics"),
        ({"mount": "hand", "T_tool0_from_camera": None}, "no extrinsics"),
        ({"mount": "hand", "T_tool0_from_camera": np.eye(4)}, "no arm state"),
    ],
)
def test_locate_skips_and_says_why_without_extrinsics(kw: dict[str, object], reason: str) -> None:
    grasps = GraspArray(stamp_ns=5, grasps=(grasp_at_world(np.array([0.2, 0.1, 0.0]), 0.0),), target_id=1)
    with pytest.raises(StageSkipped, match=reason):
        locator()(observation(calibration(**kw)), grasps)


@pytest.mark.parametrize("robot_name", ["open_manipulator_p", "tm5_900"])
def test_eye_in_hand_chain_uses_forward_kinematics(robot_name: str) -> None:
    from grasplog.pipeline.kinematics import load_robot
    from grasplog.types import ArmState

    robot = load_robot(robot_name)
    q = np.asarray(robot.home_rad) + 0.05
    T_tool0_from_camera = g.make_transform(g.rotation_about_axis([0, 0, 1], 0.3), [0.0, 0.06, 0.03])
    state = ArmState(stamp_ns=5, joint_names=robot.joint_names, position_rad=tuple(float(v) for v in q))
    calib = calibration(mount="hand", T_tool0_from_camera=T_tool0_from_camera)
    obs = Observation(
        color=ColorImage(stamp_ns=5, pixels=np.zeros((480, 640, 3), np.uint8)),
        depth=None,
        calibration=calib,
        arm_state=state,
    )
    p_cam = np.array([0.03, -0.02, 0.4])
    uv = g.project(p_cam[None], COLOR)[0]
    grasp = Grasp(
        instance_id=4,
        center_px=(float(uv[0]), float(uv[1])),
        angle_rad=0.2,
        width_m=0.03,
        depth_m=0.4,
        category="columnar",
        subcategory="plain",
    )
    located = PinholeLocator(PinholeLocateConfig(approach="optical_axis"), StageContext(robot=robot_name))
    _, target = located(obs, GraspArray(stamp_ns=5, grasps=(grasp,), target_id=4))
    assert target is not None
    assert target.pose_base is not None
    T_base_from_camera = robot.fk(q, frame="tool0") @ T_tool0_from_camera
    expected = g.transform_points(T_base_from_camera, p_cam)[0]
    np.testing.assert_allclose(target.pose_base.position_m, expected, atol=1e-9)
    # A different joint state moves the located point: the chain really uses the arm.
    moved = ArmState(stamp_ns=5, joint_names=robot.joint_names, position_rad=tuple(float(v) for v in q - 0.1))
    _, other = located(
        Observation(color=obs.color, depth=None, calibration=calib, arm_state=moved),
        GraspArray(stamp_ns=5, grasps=(grasp,), target_id=4),
    )
    assert other is not None
    assert other.pose_base is not None
    assert float(np.linalg.norm(np.subtract(other.pose_base.position_m, expected))) > 0.01
