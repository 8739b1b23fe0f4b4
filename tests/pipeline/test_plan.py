"""The plan stage: seed 002's approach as a JointTrajectory, within limits, judged, deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog import topics
from grasplog.errors import ConfigError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.config import resolve_config
from grasplog.pipeline.geometry import pose_from_matrix
from grasplog.pipeline.kinematics import ROBOTS, load_robot, rotation_error_rad
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.plan import DlsPlanConfig, DlsPlanner
from grasplog.types import (
    ArmState,
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    Grasp,
    Observation,
)

INTRINSICS = CameraIntrinsics(width=4, height=4, fx=1.0, fy=1.0, cx=2.0, cy=2.0)
# A reachable grasp per robot: (x, y, z) m of the gripper in base_link.
REACHABLE = {
    "tm5_700": (0.40, -0.10, 0.03),
    "tm5_900": (0.50, 0.10, 0.05),
    "open_manipulator_p": (0.30, 0.05, 0.03),
}
LABELS = (
    "approach_1",
    "approach_2",
    "approach_3",
    "approach_4",
    "approach_5",
    "open",
    "rotate",
    "descend",
    "close",
    "lift",
)


def _top_grasp(position: tuple[float, float, float], yaw_rad: float) -> np.ndarray:
    """Gripper pointing down (+z = −z_base), closing axis at ``yaw_rad`` in the table plane."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, 0] = (c, s, 0.0)
    T[:3, 2] = (0.0, 0.0, -1.0)
    T[:3, 1] = np.cross(T[:3, 2], T[:3, 0])
    T[:3, 3] = position
    return T


def _grasp(T: np.ndarray, *, width_m: float = 0.04, feasible: bool = True) -> Grasp:
    return Grasp(
        instance_id=4,
        center_px=(2.0, 2.0),
        angle_rad=0.0,
        width_m=width_m,
        depth_m=0.5,
        category="columnar",
        subcategory="plain",
        feasible=feasible,
        pose_base=pose_from_matrix(T, frame_id="base_link"),
        stamp_ns=1234,
    )


def _observation(arm_state: ArmState | None = None) -> Observation:
    return Observation(
        color=ColorImage(stamp_ns=1234, pixels=np.zeros((4, 4, 3), np.uint8)),
        depth=None,
        calibration=CameraCalibration(color=INTRINSICS, depth=INTRINSICS),
        arm_state=arm_state,
    )


def _planner(robot: str, **params: float) -> DlsPlanner:
    return DlsPlanner(DlsPlanConfig(**params), StageContext(robot=robot))  # type: ignore[arg-type]


@pytest.mark.parametrize("robot", ROBOTS)
def test_plan_follows_seed002_approach(robot: str) -> None:
    planner = _planner(robot)
    model = load_robot(robot)
    T_grasp = _top_grasp(REACHABLE[robot], 0.7)
    trajectory, commands = planner(_observation(), _grasp(T_grasp))
    assert trajectory is not None
    assert len(trajectory.points) == 1 + len(LABELS)
    assert len(commands) == len(LABELS)
    assert all(c.accepted for c in commands), [c.reason for c in commands]
    assert [c.kind for c in commands] == ["move_joints"] * 5 + [
        "gripper",
        "move_joints",
        "move_joints",
        "gripper",
        "move_joints",
    ]
    assert [c.sequence for c in commands] == list(range(len(LABELS)))
    assert all(c.stamp_ns == 1234 and c.instance_id == 4 for c in commands)
    points = trajectory.points
    np.testing.assert_allclose(points[0].positions_rad, model.home_rad)
    times = [p.time_from_start_ns for p in points]
    assert times == sorted(times)
    assert len(set(times)) == len(times)
    # Every point inside the limits and no segment faster than the URDF limits.
    for p in points:
        assert model.within_limits(p.positions_rad)
    assert planner.envelope.check_trajectory(trajectory) == ("",) * len(points)
    # Descend reaches the grasp (up to the symmetric jaw flip), opening and closing as configured.
    T_descend = model.fk(points[8].positions_rad)
    assert np.linalg.norm(T_descend[:3, 3] - T_grasp[:3, 3]) < 1e-4
    assert T_descend[:3, 2] @ T_grasp[:3, 2] > 1 - 1e-6
    assert abs(T_descend[:3, 0] @ T_grasp[:3, 0]) > 1 - 1e-6
    assert points[6].gripper_width_m == pytest.approx(0.06)
    assert points[9].gripper_width_m == 0.0
    assert points[6].positions_rad == points[5].positions_rad
    # Pre-grasp 0.10 m back along the approach axis; lift 0.10 m straight up.
    np.testing.assert_allclose(
        model.fk(points[7].positions_rad)[:3, 3], T_grasp[:3, 3] - 0.1 * T_grasp[:3, 2], atol=1e-4
    )
    np.testing.assert_allclose(
        model.fk(points[10].positions_rad)[:3, 3], T_grasp[:3, 3] + [0, 0, 0.1], atol=1e-4
    )
    # Motion commands carry the trajectory's joint targets.
    for command, point in zip(commands, points[1:], strict=True):
        if command.kind == "move_joints":
            assert command.target_rad == point.positions_rad
            assert command.joint_names == model.joint_names


def test_rotate_turns_by_the_grasp_angle_only() -> None:
    """Waypoint 5 keeps the start's jaw direction; 'rotate' turns it by the grasp yaw (seed 002's 4° / 82°)."""
    robot = load_robot("tm5_900")
    start = robot.fk(robot.home_rad)
    start_yaw = math.atan2(start[1, 0], start[0, 0])
    for turn_deg in (4.0, 82.0, -30.0):
        T = _top_grasp(REACHABLE["tm5_900"], start_yaw + math.radians(turn_deg))
        trajectory, _ = _planner("tm5_900")(_observation(), _grasp(T))
        assert trajectory is not None
        R5 = robot.fk(trajectory.points[5].positions_rad)[:3, :3]
        R_rot = robot.fk(trajectory.points[7].positions_rad)[:3, :3]
        assert rotation_error_rad(R5, R_rot) == pytest.approx(math.radians(abs(turn_deg)), abs=2e-3)


def test_jaw_flip_takes_the_smaller_turn() -> None:
    robot = load_robot("tm5_900")
    start = robot.fk(robot.home_rad)
    start_yaw = math.atan2(start[1, 0], start[0, 0])
    T = _top_grasp(REACHABLE["tm5_900"], start_yaw + math.radians(170.0))  # same axis as −10°
    trajectory, _ = _planner("tm5_900")(_observation(), _grasp(T))
    assert trajectory is not None
    R5 = robot.fk(trajectory.points[5].positions_rad)[:3, :3]
    R_rot = robot.fk(trajectory.points[7].positions_rad)[:3, :3]
    assert rotation_error_rad(R5, R_rot) == pytest.approx(math.radians(10.0), abs=2e-3)


def test_plan_starts_from_the_arm_state() -> None:
    robot = load_robot("tm5_900")
    q = np.asarray(robot.home_rad) + 0.05
    # Joint order shuffled: the planner matches by name.
    order = (5, 3, 1, 0, 2, 4)
    state = ArmState(
        stamp_ns=1000,
        joint_names=tuple(robot.joint_names[i] for i in order),
        position_rad=tuple(float(q[i]) for i in order),
    )
    trajectory, commands = _planner("tm5_900")(
        _observation(state), _grasp(_top_grasp(REACHABLE["tm5_900"], 0.3))
    )
    assert trajectory is not None
    assert all(c.accepted for c in commands)
    np.testing.assert_allclose(trajectory.points[0].positions_rad, q)


def test_arm_state_of_another_robot_is_refused() -> None:
    state = ArmState(stamp_ns=0, joint_names=("joint1",), position_rad=(0.0,))
    trajectory, commands = _planner("tm5_900")(
        _observation(state), _grasp(_top_grasp(REACHABLE["tm5_900"], 0.3))
    )
    assert trajectory is None
    assert len(commands) == 1
    assert not commands[0].accepted
    assert "do not cover" in commands[0].reason


def test_unreachable_target_is_refused_with_the_ik_reason() -> None:
    trajectory, commands = _planner("open_manipulator_p")(
        _observation(), _grasp(_top_grasp((0.9, 0.0, 0.3), 0.0))
    )
    assert trajectory is None
    assert len(commands) == 1
    assert commands[0].kind == "move_cartesian"
    assert not commands[0].accepted
    assert "IK did not converge" in commands[0].reason


@pytest.mark.parametrize(("width_m", "feasible"), [(0.09, True), (0.03, False)])
def test_infeasible_grasp_is_planned_but_refused(width_m: float, feasible: bool) -> None:
    trajectory, commands = _planner("tm5_900")(
        _observation(), _grasp(_top_grasp(REACHABLE["tm5_900"], 0.3), width_m=width_m, feasible=feasible)
    )
    assert trajectory is not None
    assert commands
    assert not any(c.accepted for c in commands)
    assert "infeasible" in commands[0].reason


def test_target_below_the_table_is_refused_by_the_envelope() -> None:
    trajectory, commands = _planner("tm5_900", table_z_m=0.1)(
        _observation(), _grasp(_top_grasp(REACHABLE["tm5_900"], 0.3))
    )
    assert trajectory is not None
    first_refused = next(i for i, c in enumerate(commands) if not c.accepted)
    assert commands[first_refused].kind == "move_joints"
    assert "box" in commands[first_refused].reason
    assert all(not c.accepted for c in commands[first_refused:])
    assert all(c.accepted for c in commands[:first_refused])


def test_missing_pose_skips() -> None:
    grasp = Grasp(
        instance_id=1,
        center_px=(0, 0),
        angle_rad=0,
        width_m=0.02,
        depth_m=0.5,
        category="long",
        subcategory="long",
    )
    with pytest.raises(StageSkipped, match="no pose"):
        _planner("tm5_900")(_observation(), grasp)


def test_output_bytes_are_deterministic() -> None:
    grasp = _grasp(_top_grasp(REACHABLE["open_manipulator_p"], 1.1))

    def run() -> bytes:
        trajectory, commands = _planner("open_manipulator_p")(_observation(), grasp)
        assert trajectory is not None
        parts = [bytes(topics.encode(topics.ARM_TRAJECTORY, trajectory))]
        parts += [bytes(topics.encode(topics.ARM_COMMAND, c)) for c in commands]
        return b"".join(parts)

    assert run() == run()


def test_registered_as_plan_dls_with_a_validated_config() -> None:
    info = get_stage("plan", "dls")
    assert info.factory is DlsPlanner
    config = resolve_config(
        [{"plan": {"approach_height_m": 0.2}, "pipeline": {"robot": "open_manipulator_p"}}]
    )
    assert config.stage("plan").params.approach_height_m == 0.2
    with pytest.raises(ConfigError, match="approach_height_m"):
        resolve_config([{"plan": {"approach_height_m": -0.1}}])
    with pytest.raises(ConfigError, match="close_width_m"):
        resolve_config([{"plan": {"close_width_m": 0.1}}])
    with pytest.raises(ConfigError, match="unknown robot"):
        DlsPlanner(DlsPlanConfig(), StageContext(robot="ur5"))


@settings(max_examples=25, deadline=None)
@given(
    x=st.floats(0.35, 0.65),
    y=st.floats(-0.25, 0.25),
    z=st.floats(0.01, 0.25),
    yaw=st.floats(-math.pi, math.pi),
)
def test_any_accepted_plan_respects_limits(x: float, y: float, z: float, yaw: float) -> None:
    """Invariant: whatever the target, accepted commands stay inside joint, speed and workspace limits."""
    planner = _planner("tm5_900")
    robot = planner.robot
    trajectory, commands = planner(_observation(), _grasp(_top_grasp((x, y, z), yaw)))
    assert commands
    for command in commands:
        assert command.accepted or command.reason
        if command.accepted and command.kind == "move_joints":
            assert robot.within_limits(command.target_rad)
            assert robot.workspace.violation(robot.fk(command.target_rad)[:3, 3]) == ""
    if trajectory is not None and all(c.accepted for c in commands):
        assert planner.envelope.check_trajectory(trajectory) == ("",) * len(trajectory.points)
