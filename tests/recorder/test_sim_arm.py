"""The simulated arm: velocity limits on a virtual clock, 100 Hz states, /tf, refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasplog.errors import ArmLinkError
from grasplog.pipeline.geometry import pose_from_matrix
from grasplog.pipeline.kinematics import load_robot, rotation_error_rad
from grasplog.recorder.sim_arm import SimulatedArm
from grasplog.types import ArmCommand

ROBOT = load_robot("tm5_900")
HOME = np.asarray(ROBOT.home_rad)
SECOND = 1_000_000_000


def _move(q: np.ndarray, *, speed: float = 1.0, sequence: int = 0) -> ArmCommand:
    return ArmCommand(
        stamp_ns=0,
        sequence=sequence,
        kind="move_joints",
        joint_names=ROBOT.joint_names,
        target_rad=tuple(float(v) for v in q),
        max_velocity_rad_s=speed,
    )


def test_states_at_100_hz_on_the_virtual_clock() -> None:
    arm = SimulatedArm(ROBOT)
    states = arm.advance_to(SECOND)
    assert len(states) == 100
    assert [s.stamp_ns for s in states] == [10_000_000 * (k + 1) for k in range(100)]
    assert arm.now_ns == SECOND
    np.testing.assert_allclose(states[-1].position_rad, HOME)
    with pytest.raises(ArmLinkError, match="forward"):
        arm.advance_to(SECOND - 1)


def test_moves_under_the_velocity_limit_and_arrives_synchronised() -> None:
    arm = SimulatedArm(ROBOT)
    target = HOME + np.array([1.0, -0.5, 0.3, 0.2, -0.4, 2.0])
    assert arm.submit(_move(target, speed=3.0)) == ""
    states = arm.advance_to(3 * SECOND)
    q = np.array([s.position_rad for s in states])
    dt_s = 0.01
    steps = np.abs(np.diff(np.vstack([HOME, q]), axis=0)) / dt_s
    limits = np.minimum(3.0, ROBOT.velocity_limit_rad_s)
    assert np.all(steps <= limits * (1 + 1e-9))
    np.testing.assert_allclose(q[-1], target, atol=1e-12)
    # The slowest joint (wrist_3: 2 rad at 3 rad/s) sets the duration; all joints arrive together.
    arrival = [int(np.argmax(np.isclose(q[:, j], target[j], atol=1e-12))) for j in range(6)]
    assert len(set(arrival)) == 1
    assert arrival[0] == math.ceil((2.0 / 3.0) / dt_s) - 1
    assert arm.idle


def test_commands_run_in_order() -> None:
    arm = SimulatedArm(ROBOT)
    first = HOME + 0.1
    second = HOME - 0.1
    arm.submit(_move(first, sequence=0))
    arm.submit(ArmCommand(stamp_ns=0, sequence=1, kind="gripper", gripper_width_m=0.05))
    arm.submit(_move(second, sequence=2))
    arm.advance_to(SECOND // 10)
    assert arm.state().gripper_width_m == 0.0  # still moving to the first target
    arm.advance_to(SECOND)
    assert 0.0 < arm.state().gripper_width_m <= 0.05
    arm.advance_to(3 * SECOND)
    state = arm.state()
    assert state.gripper_width_m == pytest.approx(0.05)
    np.testing.assert_allclose(state.position_rad, second, atol=1e-12)


def test_cartesian_target_is_reached() -> None:
    arm = SimulatedArm(ROBOT)
    T = ROBOT.fk(HOME)
    T[:3, 3] += (0.05, -0.05, -0.1)
    command = ArmCommand(
        stamp_ns=0,
        sequence=0,
        kind="move_cartesian",
        pose_base=pose_from_matrix(T, frame_id="base_link"),
        max_velocity_rad_s=0.5,
    )
    assert arm.submit(command) == ""
    arm.advance_to(5 * SECOND)
    reached = ROBOT.fk(arm.state().position_rad)
    assert np.linalg.norm(reached[:3, 3] - T[:3, 3]) < 1e-4
    assert rotation_error_rad(reached[:3, :3], T[:3, :3]) < 1e-3


def test_unsafe_and_refused_commands_are_not_executed() -> None:
    arm = SimulatedArm(ROBOT)
    bad = HOME.copy()
    bad[2] = 3.0
    assert "elbow_joint" in arm.submit(_move(bad))
    nan = HOME.copy()
    nan[0] = math.nan
    assert "NaN/Inf" in arm.submit(_move(nan))
    refused = ArmCommand(
        stamp_ns=0, sequence=0, kind="gripper", gripper_width_m=0.02, accepted=False, reason="x"
    )
    assert "upstream" in arm.submit(refused)
    assert arm.refused == 3
    assert arm.executed == 0
    arm.advance_to(SECOND)
    np.testing.assert_allclose(arm.state().position_rad, HOME)
    assert arm.state().gripper_width_m == 0.0


def test_stop_clears_the_queue() -> None:
    arm = SimulatedArm(ROBOT)
    arm.submit(_move(HOME + 0.5, speed=0.5))
    arm.advance_to(SECOND // 2)
    assert arm.submit(ArmCommand(stamp_ns=0, sequence=1, kind="stop")) == ""
    held = arm.state().position_rad
    arm.advance_to(2 * SECOND)
    assert arm.state().position_rad == held
    assert arm.idle


def test_tf_edges_compose_to_fk() -> None:
    arm = SimulatedArm(ROBOT, start_rad=HOME + 0.2)
    edges = {t.child_frame: t for t in (*arm.tf_static(5), *arm.tf(5))}
    assert all(t.stamp_ns == 5 for t in edges.values())
    assert {t.child_frame for t in arm.tf(5)} == {f"link_{k}" for k in range(1, 7)}

    def base_from(link: str) -> np.ndarray:
        if link == "base_link":
            return np.eye(4)
        edge = edges[link]
        return base_from(edge.parent_frame) @ edge.matrix

    np.testing.assert_allclose(base_from("gripper"), ROBOT.fk(HOME + 0.2), atol=1e-9)


def test_deterministic() -> None:
    def run() -> list[tuple[float, ...]]:
        arm = SimulatedArm(load_robot("open_manipulator_p"))
        q = np.asarray(arm.robot.home_rad) + 0.3
        arm.submit(
            ArmCommand(
                stamp_ns=0,
                sequence=0,
                kind="move_joints",
                joint_names=arm.robot.joint_names,
                target_rad=tuple(float(v) for v in q),
                max_velocity_rad_s=0.7,
            )
        )
        return [s.position_rad for s in arm.advance_to(SECOND)]

    assert run() == run()


def test_step_and_arguments() -> None:
    arm = SimulatedArm(ROBOT, rate_hz=50.0, start_ns=100)
    assert arm.period_ns == 20_000_000
    state = arm.step(5)
    assert state.stamp_ns == 105
    with pytest.raises(ArmLinkError, match="forward"):
        arm.step(-1)
    with pytest.raises(ArmLinkError, match="rate_hz"):
        SimulatedArm(ROBOT, rate_hz=0.0)
    with pytest.raises(ArmLinkError, match="limits"):
        SimulatedArm(ROBOT, start_rad=(10.0,) * 6)
