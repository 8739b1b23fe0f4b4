"""The safety envelope refuses NaN/Inf, out-of-limit, too-fast and out-of-workspace commands."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from grasplog.pipeline.kinematics import load_robot
from grasplog.pipeline.safety import SafetyEnvelope
from grasplog.types import ArmCommand, JointTrajectory, Pose, TrajectoryPoint

ROBOT = load_robot("tm5_900")
HOME = tuple(ROBOT.home_rad)


def _move(q: tuple[float, ...], *, sequence: int = 0, speed: float = 0.5) -> ArmCommand:
    return ArmCommand(
        stamp_ns=7,
        sequence=sequence,
        kind="move_joints",
        joint_names=ROBOT.joint_names,
        target_rad=q,
        max_velocity_rad_s=speed,
    )


def _with(q: tuple[float, ...], index: int, value: float) -> tuple[float, ...]:
    out = list(q)
    out[index] = value
    return tuple(out)


def _trajectory(*points: tuple[tuple[float, ...], float]) -> JointTrajectory:
    return JointTrajectory(
        stamp_ns=7,
        joint_names=ROBOT.joint_names,
        points=tuple(TrajectoryPoint(positions_rad=q, time_from_start_ns=round(t * 1e9)) for q, t in points),
    )


@pytest.fixture
def envelope() -> SafetyEnvelope:
    return SafetyEnvelope(ROBOT)


def test_accepts_a_safe_move(envelope: SafetyEnvelope) -> None:
    assert envelope.check_command(_move(_with(HOME, 0, HOME[0] + 0.1))) == ""


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_refuses_nan_and_inf_targets(envelope: SafetyEnvelope, bad: float) -> None:
    assert "NaN/Inf" in envelope.check_command(_move(_with(HOME, 2, bad)))


def test_refuses_nan_speed_and_pose(envelope: SafetyEnvelope) -> None:
    assert "max_velocity" in envelope.check_command(_move(HOME, speed=math.nan))
    pose = Pose(position_m=(0.5, math.nan, 0.2), orientation_xyzw=(1.0, 0.0, 0.0, 0.0), frame_id="base_link")
    cartesian = ArmCommand(
        stamp_ns=0, sequence=0, kind="move_cartesian", pose_base=pose, max_velocity_rad_s=0.5
    )
    assert "NaN/Inf" in envelope.check_command(cartesian)
    inf_gripper = ArmCommand(stamp_ns=0, sequence=0, kind="gripper", gripper_width_m=math.inf)
    assert "NaN/Inf" in envelope.check_command(inf_gripper)


def test_refuses_out_of_limit_joint_naming_it(envelope: SafetyEnvelope) -> None:
    reason = envelope.check_command(_move(_with(HOME, 2, 2.8)))
    assert "elbow_joint" in reason
    assert "limits" in reason


def test_refuses_wrong_joint_names(envelope: SafetyEnvelope) -> None:
    command = dataclasses.replace(_move(HOME), joint_names=("a", "b", "c", "d", "e", "f"))
    assert "joint names" in envelope.check_command(command)


def test_refuses_a_speed_above_the_limits(envelope: SafetyEnvelope) -> None:
    assert "exceeds" in envelope.check_command(_move(HOME, speed=4.0))
    slow = SafetyEnvelope(ROBOT, velocity_scale=0.1)
    assert "exceeds" in slow.check_command(_move(HOME, speed=0.5))


def test_refuses_too_fast_between_waypoints(envelope: SafetyEnvelope) -> None:
    moved = _with(HOME, 0, HOME[0] + 1.0)
    # 1 rad in 0.2 s = 5 rad/s > π rad/s on shoulder_1_joint
    reasons = envelope.check_trajectory(_trajectory((HOME, 0.0), (moved, 0.2)))
    assert reasons[0] == ""
    assert "shoulder_1_joint" in reasons[1]
    assert "rad/s" in reasons[1]
    assert envelope.check_trajectory(_trajectory((HOME, 0.0), (moved, 0.5))) == ("", "")
    assert "increase" in envelope.check_trajectory(_trajectory((HOME, 1.0), (moved, 1.0)))[1]


def test_refuses_gripper_below_the_table(envelope: SafetyEnvelope) -> None:
    target = ROBOT.fk(HOME).copy()
    target[2, 3] = -0.02
    result = ROBOT.ik(target, q0=HOME)
    assert result.converged
    reason = envelope.check_command(_move(result.q))
    assert "workspace" in reason or "table" in reason


def test_refuses_elbow_below_the_table(envelope: SafetyEnvelope) -> None:
    # Upper arm tipped below horizontal, forearm folded back up: the gripper stays above
    # the table, the elbow (link_3) goes under it.
    q = (0.0, 2.0, -2.0, 0.0, 0.0, 0.0)
    assert ROBOT.fk(q)[2, 3] > 0.0
    reason = envelope.check_joints(ROBOT.joint_names, q)
    assert "link_3" in reason
    assert "below the table" in reason


def test_refuses_cartesian_targets_outside_the_workspace(envelope: SafetyEnvelope) -> None:
    def cartesian(p: tuple[float, float, float]) -> ArmCommand:
        pose = Pose(position_m=p, orientation_xyzw=(1.0, 0.0, 0.0, 0.0), frame_id="base_link")
        return ArmCommand(
            stamp_ns=0, sequence=0, kind="move_cartesian", pose_base=pose, max_velocity_rad_s=0.5
        )

    assert envelope.check_command(cartesian((0.5, 0.0, 0.2))) == ""
    assert "reach" in envelope.check_command(cartesian((1.0, 0.9, 0.3)))
    assert "keep-out" in envelope.check_command(cartesian((0.02, 0.0, 0.3)))
    assert "box" in envelope.check_command(cartesian((0.5, 0.0, -0.1)))
    missing = ArmCommand(stamp_ns=0, sequence=0, kind="move_cartesian", max_velocity_rad_s=0.5)
    assert "without a pose" in envelope.check_command(missing)


def test_gripper_width_limits(envelope: SafetyEnvelope) -> None:
    def grip(width: float) -> ArmCommand:
        return ArmCommand(stamp_ns=0, sequence=0, kind="gripper", gripper_width_m=width)

    assert envelope.check_command(grip(0.05)) == ""
    assert "outside" in envelope.check_command(grip(0.09))
    assert "outside" in envelope.check_command(grip(-0.01))
    assert envelope.check_command(ArmCommand(stamp_ns=0, sequence=0, kind="stop")) == ""


def test_judge_keeps_refused_commands_with_reasons_and_logs(
    envelope: SafetyEnvelope, caplog: pytest.LogCaptureFixture
) -> None:
    good = _move(_with(HOME, 0, HOME[0] + 0.1), sequence=0)
    bad = _move(_with(HOME, 2, math.nan), sequence=1)
    after = _move(HOME, sequence=2)
    with caplog.at_level(logging.WARNING, logger="grasplog.safety"):
        judged = envelope.judge((good, bad, after))
    assert [c.accepted for c in judged] == [True, False, False]
    assert "NaN/Inf" in judged[1].reason
    assert judged[2].reason == "follows refused command 1"
    assert judged[0].target_rad == good.target_rad
    assert any("refused" in r.message and "NaN/Inf" in r.message for r in caplog.records)


def test_judge_uses_the_trajectory_timing(envelope: SafetyEnvelope) -> None:
    moved = _with(HOME, 0, HOME[0] + 1.0)
    commands = (_move(moved, sequence=0),)
    fast = envelope.judge(commands, trajectory=_trajectory((HOME, 0.0), (moved, 0.1)))
    assert not fast[0].accepted
    assert "rad/s" in fast[0].reason
    slow = envelope.judge(commands, trajectory=_trajectory((HOME, 0.0), (moved, 2.0)))
    assert slow[0].accepted
    with pytest.raises(ValueError, match="one command per point"):
        envelope.judge(commands + commands, trajectory=_trajectory((HOME, 0.0), (moved, 2.0)))


def test_judge_passes_upstream_refusals_through(envelope: SafetyEnvelope) -> None:
    refused = dataclasses.replace(_move(HOME), accepted=False, reason="IK did not converge")
    judged = envelope.judge((refused,))
    assert not judged[0].accepted
    assert judged[0].reason == "IK did not converge"


def test_start_point_may_be_outside_the_workspace(envelope: SafetyEnvelope) -> None:
    """The arm must be allowed to move out of where it is, but not through NaN or past limits."""
    straight_up = (0.0,) * 6
    reasons = envelope.check_trajectory(_trajectory((straight_up, 0.0), (HOME, 10.0)))
    assert reasons == ("", "")
    nan_start = envelope.check_trajectory(_trajectory((_with(HOME, 0, math.nan), 0.0), (HOME, 10.0)))
    assert "NaN/Inf" in nan_start[0]


def test_envelope_argument_check() -> None:
    with pytest.raises(ValueError, match="velocity_scale"):
        SafetyEnvelope(ROBOT, velocity_scale=1.5)


def test_every_floor_link_moves_with_the_arm() -> None:
    envelope = SafetyEnvelope(load_robot("open_manipulator_p"))
    floor_links = set(envelope._floor_links)
    assert {"link4", "link5", "link6", "end_link", "tool0"} <= floor_links
    assert not {"base_link", "link1", "link2", "link3"} & floor_links
    np.testing.assert_array_equal(envelope._vmax, [6.5] * 6)


def test_judge_checks_each_joint_target_once_with_the_same_reasons(
    envelope: SafetyEnvelope, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Command k executes trajectory point k + 1: its target is judged once, as the point.
    under = (0.0, 2.0, -2.0, 0.0, 0.0, 0.0)  # elbow below the table
    targets = (_with(HOME, 0, HOME[0] + 0.1), _with(HOME, 0, HOME[0] + 0.2), under)
    commands = tuple(_move(q, sequence=k) for k, q in enumerate(targets))
    trajectory = _trajectory((HOME, 0.0), *((q, 2.0 * (k + 1)) for k, q in enumerate(targets)))
    calls: list[tuple[float, ...]] = []
    forward = ROBOT.frame_transforms

    def counted(q: object) -> object:
        calls.append(tuple(np.asarray(q, dtype=np.float64).tolist()))
        return forward(q)  # type: ignore[arg-type]

    monkeypatch.setattr(ROBOT, "frame_transforms", counted)
    judged = envelope.judge(commands, trajectory=trajectory)
    assert sorted(calls) == sorted(targets)  # the start skips the workspace; no target twice
    assert [c.accepted for c in judged] == [True, True, False]
    # The same reasons as judging the command and its point separately.
    alone = envelope.check_command(commands[2]) or envelope.check_trajectory(trajectory)[3]
    assert judged[2].reason == alone
    assert "link_3" in alone
