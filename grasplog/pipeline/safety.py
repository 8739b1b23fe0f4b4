"""The safety envelope: which arm commands may reach the arm.

Every command the plan stage produces is judged here before it leaves the pipeline. A
command is refused when it

- holds NaN or Inf where a value is used (joint targets, pose, speed, a gripper
  opening; ``gripper_width_m`` of a motion command is NaN by convention, "unchanged"),
- names joints other than the robot's, or puts a joint outside its URDF limits,
- moves a joint faster than its URDF velocity limit (× ``velocity_scale``) between two
  trajectory waypoints, given their ``time_from_start_ns``, or asks for a speed above it,
- puts the gripper outside the workspace (box, reach sphere, keep-out cylinder around
  the base axis) or the elbow, wrist, flange or gripper below the table plane,
- opens the gripper wider than it can.

Refused commands are kept, with ``accepted=False`` and the reason, and logged on the
``grasplog.safety`` logger: never silently dropped. Once a command of a sequence is
refused, the commands after it are refused too (they assume it ran).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np

from grasplog.pipeline.kinematics import RobotModel, Workspace, pose_matrix
from grasplog.types import ArmCommand, JointTrajectory, Pose

__all__ = ["SafetyEnvelope"]

_LOG = logging.getLogger("grasplog.safety")


class SafetyEnvelope:
    """Joint, velocity, workspace and finiteness limits of one arm.

    Args:
        robot: The arm model (joint names, limits, forward kinematics).
        workspace: Where the gripper may go; the robot's own workspace when None.
        velocity_scale: Fraction of the URDF velocity limits allowed (0 < s ≤ 1).
        max_gripper_width_m: Widest opening the gripper can take (m).
        tolerance_rad: Slack on joint limits for rounding (rad).
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        workspace: Workspace | None = None,
        velocity_scale: float = 1.0,
        max_gripper_width_m: float = 0.08,
        tolerance_rad: float = 1e-9,
    ) -> None:
        if not 0.0 < velocity_scale <= 1.0:
            msg = f"velocity_scale must be in (0, 1], got {velocity_scale}"
            raise ValueError(msg)
        self.robot = robot
        self.workspace = workspace if workspace is not None else robot.workspace
        self.velocity_scale = velocity_scale
        self.max_gripper_width_m = max_gripper_width_m
        self.tolerance_rad = tolerance_rad
        self._lower = np.asarray(robot.lower_rad)
        self._upper = np.asarray(robot.upper_rad)
        self._vmax = np.asarray(robot.velocity_limit_rad_s) * velocity_scale
        # Links moved by the third joint onwards must stay above the table.
        self._floor_links = tuple(
            name for name in robot.link_names if name not in _base_links(robot) and name != "gripper"
        )

    # ------------------------------------------------------------------ single checks

    def check_joints(
        self, names: Sequence[str], positions_rad: Sequence[float], *, workspace: bool = True
    ) -> str:
        """Why a joint target is unsafe (names, NaN/Inf, limits, workspace), or ``""``.

        ``workspace=False`` skips the workspace checks (for a trajectory's start, the
        pose the arm is already in: it must be allowed to move out of it).
        """
        return self._check_joints(names, positions_rad, workspace=workspace, memo=None)

    def _check_joints(
        self,
        names: Sequence[str],
        positions_rad: Sequence[float],
        *,
        workspace: bool,
        memo: dict[tuple[tuple[str, ...], bytes, bool], str] | None,
    ) -> str:
        """:meth:`check_joints`, answered from ``memo`` when the same target was judged before.

        One :meth:`judge` checks each move command's target twice (as a command and as its
        trajectory point): the key is the names, the positions' float64 bytes and the
        workspace flag, so a hit gives the very string a new check would.
        """
        key = None
        if memo is not None:
            key = (tuple(names), np.asarray(positions_rad, dtype=np.float64).tobytes(), workspace)
            hit = memo.get(key)
            if hit is not None:
                return hit
        reason = self._check_joints_now(names, positions_rad, workspace=workspace)
        if memo is not None and key is not None:
            memo[key] = reason
        return reason

    def _check_joints_now(
        self, names: Sequence[str], positions_rad: Sequence[float], *, workspace: bool
    ) -> str:
        if tuple(names) != self.robot.joint_names:
            return f"joint names {tuple(names)} are not the {self.robot.name}'s {self.robot.joint_names}"
        q = np.asarray(positions_rad, dtype=np.float64)
        if q.shape != (self.robot.nq,):
            return f"expected {self.robot.nq} joint targets, got {q.size}"
        if not np.all(np.isfinite(q)):
            return f"joint targets hold NaN/Inf: {tuple(q.tolist())}"
        for i, name in enumerate(names):
            if not self._lower[i] - self.tolerance_rad <= q[i] <= self._upper[i] + self.tolerance_rad:
                return f"joint {name} = {q[i]:.4f} rad is outside its limits [{self._lower[i]:.4f}, {self._upper[i]:.4f}] rad"
        if not workspace:
            return ""
        links = self.robot.frame_transforms(q)
        reason = self.workspace.violation(links["gripper"][:3, 3], what="gripper")
        if reason:
            return reason
        floor = self.workspace.min_xyz_m[2]
        for name in self._floor_links:
            z = float(links[name][2, 3])
            if z < floor:
                return f"link {name} would be at z = {z:.4f} m, below the table plane z = {floor:.4f} m"
        return ""

    def check_pose(self, pose: Pose | None) -> str:
        """Why a Cartesian gripper target is unsafe (missing, NaN/Inf, workspace), or ``""``."""
        if pose is None:
            return "move_cartesian without a pose_base"
        values = (*pose.position_m, *pose.orientation_xyzw)
        if not all(math.isfinite(v) for v in values):
            return f"pose holds NaN/Inf: {values}"
        norm = math.sqrt(sum(v * v for v in pose.orientation_xyzw))
        if abs(norm - 1.0) > 1e-3:
            return f"pose orientation is not a unit quaternion (norm {norm:.6f})"
        if pose.frame_id not in ("", "base_link"):
            return f"pose is in frame {pose.frame_id!r}, expected base_link"
        T = pose_matrix(pose.position_m, pose.orientation_xyzw)
        return self.workspace.violation(T[:3, 3], what="gripper")

    def check_speed(self, joint_names: Sequence[str], speed_rad_s: float) -> str:
        """Why a commanded joint speed cap is unsafe, or ``""``."""
        if not math.isfinite(speed_rad_s) or speed_rad_s <= 0.0:
            return f"max_velocity_rad_s must be finite and > 0, got {speed_rad_s}"
        limit = float(self._vmax.min())
        if speed_rad_s > limit + 1e-12:
            return (
                f"max_velocity_rad_s = {speed_rad_s:.4f} exceeds the slowest joint's limit {limit:.4f} rad/s"
            )
        return ""

    def check_command(self, command: ArmCommand) -> str:
        """Static checks of one command (no timing), or ``""`` when it is safe."""
        return self._check_command(command, memo=None)

    def _check_command(
        self, command: ArmCommand, *, memo: dict[tuple[tuple[str, ...], bytes, bool], str] | None
    ) -> str:
        if command.kind == "stop":
            return ""
        if command.kind == "gripper":
            width = command.gripper_width_m
            if not math.isfinite(width):
                return f"gripper width holds NaN/Inf: {width}"
            if not 0.0 <= width <= self.max_gripper_width_m:
                return f"gripper width {width:.4f} m is outside [0, {self.max_gripper_width_m:.4f}] m"
            return ""
        if math.isinf(command.gripper_width_m):
            return "gripper_width_m holds Inf"
        reason = self.check_speed(self.robot.joint_names, command.max_velocity_rad_s)
        if reason:
            return reason
        if command.kind == "move_joints":
            return self._check_joints(command.joint_names, command.target_rad, workspace=True, memo=memo)
        if command.kind == "move_cartesian":
            return self.check_pose(command.pose_base)
        return f"unknown command kind {command.kind!r}"

    def check_segment(self, q_from: Sequence[float], q_to: Sequence[float], dt_ns: int) -> str:
        """Why moving ``q_from`` → ``q_to`` in ``dt_ns`` is too fast, or ``""``."""
        delta = np.abs(np.asarray(q_to, dtype=np.float64) - np.asarray(q_from, dtype=np.float64))
        if not np.all(np.isfinite(delta)):
            return "segment holds NaN/Inf"
        if dt_ns <= 0:
            if float(delta.max(initial=0.0)) > 1e-12:
                return f"moves {float(delta.max()):.4f} rad in {dt_ns} ns (waypoint times must increase)"
            return ""
        speed = delta / (dt_ns * 1e-9)
        for i, name in enumerate(self.robot.joint_names):
            if speed[i] > self._vmax[i] * (1.0 + 1e-9):
                return f"joint {name} would move at {speed[i]:.4f} rad/s, above its limit {self._vmax[i]:.4f} rad/s"
        return ""

    def check_trajectory(self, trajectory: JointTrajectory) -> tuple[str, ...]:
        """One reason per point (``""`` when safe): static checks and speed from the previous point."""
        return self._check_trajectory(trajectory, memo=None)

    def _check_trajectory(
        self, trajectory: JointTrajectory, *, memo: dict[tuple[tuple[str, ...], bytes, bool], str] | None
    ) -> tuple[str, ...]:
        reasons: list[str] = []
        previous = None
        previous_t = 0
        for index, point in enumerate(trajectory.points):
            reason = self._check_joints(
                trajectory.joint_names, point.positions_rad, workspace=index > 0, memo=memo
            )
            width = point.gripper_width_m
            if not reason and math.isinf(width):
                reason = "gripper width holds Inf"
            if not reason and math.isfinite(width) and not 0.0 <= width <= self.max_gripper_width_m:
                reason = f"gripper width {width:.4f} m is outside [0, {self.max_gripper_width_m:.4f}] m"
            if not reason and previous is not None:
                reason = self.check_segment(
                    previous, point.positions_rad, point.time_from_start_ns - previous_t
                )
            reasons.append(reason)
            previous, previous_t = point.positions_rad, point.time_from_start_ns
        return tuple(reasons)

    # ------------------------------------------------------------------ judging

    def judge(
        self, commands: Sequence[ArmCommand], *, trajectory: JointTrajectory | None = None
    ) -> tuple[ArmCommand, ...]:
        """The commands with ``accepted`` and ``reason`` set; refusals are logged.

        With a ``trajectory``, command ``k`` executes trajectory point ``k + 1`` (point
        0 is the start) and is refused when that point is.
        """
        # Joint targets already judged as trajectory points are not judged again as commands.
        memo: dict[tuple[tuple[str, ...], bytes, bool], str] = {}
        point_reasons = self._check_trajectory(trajectory, memo=memo) if trajectory is not None else ()
        if trajectory is not None and len(point_reasons) != len(commands) + 1:
            msg = f"the plan has {len(commands)} commands for {len(point_reasons)} trajectory points; expected one command per point after the first"
            raise ValueError(msg)
        start_reason = point_reasons[0] if point_reasons else ""
        judged: list[ArmCommand] = []
        refused_at = -1
        for k, command in enumerate(commands):
            if not command.accepted:
                reason = command.reason or "refused upstream"
            elif refused_at >= 0:
                reason = f"follows refused command {refused_at}"
            elif start_reason:
                reason = f"the trajectory's start is unsafe: {start_reason}"
            else:
                reason = self._check_command(command, memo=memo) or (
                    point_reasons[k + 1] if point_reasons else ""
                )
            if reason:
                if refused_at < 0:
                    refused_at = k
                    _LOG.warning(
                        "safety envelope refused %s command %d (stamp %d ns): %s",
                        command.kind,
                        command.sequence,
                        command.stamp_ns,
                        reason,
                    )
                judged.append(dataclasses.replace(command, accepted=False, reason=reason))
            else:
                judged.append(dataclasses.replace(command, accepted=True, reason=""))
        return tuple(judged)


def _base_links(robot: RobotModel) -> frozenset[str]:
    """Links that do not move with joints 3..n (base, shoulder and upper arm links)."""
    names = {"base_link"}
    moving: set[str] = set()
    later = set(robot.joint_names[2:])
    # Walk the URDF tree: a link is "moving" once an edge with a later joint leads to it.
    children: dict[str, list[tuple[str, str]]] = {}
    for edge in robot.edges:
        children.setdefault(edge.parent, []).append((edge.joint_name, edge.child))
    stack: list[tuple[str, bool]] = [("base_link", False)]
    while stack:
        link, is_moving = stack.pop()
        (moving if is_moving else names).add(link)
        for joint, child in children.get(link, []):
            stack.append((child, is_moving or joint in later))
    return frozenset(names)
