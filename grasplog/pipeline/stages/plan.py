"""plan: IK and seed 002's approach trajectory for the target grasp, judged by the envelope.

Seed 002 §3.3: the arm "moves slowly from points 1 to 5 above the object", opens its
gripper, rotates to the grasp angle (4° and 82° in its Figs. 16-17), descends, grips and
lifts. The plan stage makes that sequence a :class:`JointTrajectory` for the robot of
``StageContext.robot``:

==  =========  ==========================================================================
#   step       pose of the ``gripper`` frame (``base_link``)
==  =========  ==========================================================================
0   start      the arm's state (``observation.arm_state``) or the robot's home
1-5 approach   interpolated from the start to the pre-grasp point (``approach_height_m``
               back along the grasp's approach axis), jaws not yet turned to the grasp
6   open       same joints; the opening is the grasp width + ``open_margin_m``
7   rotate     the pre-grasp point with the grasp orientation (the turn of the figures)
8   descend    the grasp pose
9   close      same joints; the opening is ``close_width_m``
10  lift       ``lift_height_m`` straight up (base +z)
==  =========  ==========================================================================

The jaws are symmetric, so of the grasp orientation and the same turned by π about the
approach axis the planner takes the one needing the smaller turn (falls back to the other
when IK fails). IK is damped least squares within the URDF joint limits, each waypoint
seeded from the previous one. Segment durations follow from the joint distance and
``max_joint_speed_rad_s`` (never faster than the URDF limits); the gripper takes
``gripper_time_s``. Command ``k`` executes trajectory point ``k + 1``; the safety envelope
judges every one, and refused commands carry the reason. Deterministic: the same
observation, target and config give the same output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from grasplog.errors import ConfigError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.geometry import pose_from_matrix
from grasplog.pipeline.kinematics import KinematicsError, RobotModel, load_robot, pose_matrix
from grasplog.pipeline.registry import StageContext, register
from grasplog.pipeline.safety import SafetyEnvelope
from grasplog.types import (
    ArmCommand,
    ArmCommandKind,
    FloatArray,
    Grasp,
    JointTrajectory,
    Matrix4,
    Observation,
    TrajectoryPoint,
)

__all__ = ["DlsPlanConfig", "DlsPlanner"]


@dataclass(frozen=True)
class DlsPlanConfig:
    """Parameters of the ``dls`` planner."""

    approach_height_m: float = 0.10
    """Pre-grasp distance back along the grasp's approach axis (m)."""
    lift_height_m: float = 0.10
    """Lift after closing, straight up in base_link (m)."""
    approach_waypoints: int = 5
    """Waypoints from the start to the pre-grasp point (seed 002: points 1 to 5)."""
    max_joint_speed_rad_s: float = 0.5
    """Joint speed cap of every motion (rad/s); the URDF limit applies when lower."""
    min_segment_s: float = 0.2
    """Shortest duration of a motion segment (s)."""
    gripper_time_s: float = 0.5
    """Time given to the gripper to open or close (s)."""
    open_margin_m: float = 0.02
    """Opening beyond the grasp width before descending (m)."""
    max_opening_m: float = 0.08
    """Widest the gripper opens (m; 80 mm in seed 000); wider grasps are refused."""
    close_width_m: float = 0.0
    """Commanded opening when closing (m; the jaws stop on the object)."""
    table_z_m: float = 0.0
    """Table plane in base_link (m): no link below it, the workspace's floor."""
    velocity_scale: float = 1.0
    """Fraction of the URDF velocity limits the safety envelope allows."""
    ik_max_iterations: int = 100
    """IK iteration budget per waypoint."""
    ik_damping: float = 1e-3
    """DLS damping added to the diagonal of J Jᵀ."""
    ik_tolerance_m: float = 1e-4
    """IK position tolerance (m)."""
    ik_tolerance_rad: float = 1e-3
    """IK rotation tolerance (rad)."""

    def validate(self) -> None:
        positive = {
            "approach_height_m": self.approach_height_m,
            "max_joint_speed_rad_s": self.max_joint_speed_rad_s,
            "min_segment_s": self.min_segment_s,
            "gripper_time_s": self.gripper_time_s,
            "max_opening_m": self.max_opening_m,
            "ik_tolerance_m": self.ik_tolerance_m,
            "ik_tolerance_rad": self.ik_tolerance_rad,
        }
        for name, value in positive.items():
            if not math.isfinite(value) or value <= 0:
                msg = f"plan.{name} must be a finite number > 0, got {value}"
                raise ConfigError(msg)
        non_negative = {
            "lift_height_m": self.lift_height_m,
            "open_margin_m": self.open_margin_m,
            "close_width_m": self.close_width_m,
            "ik_damping": self.ik_damping,
        }
        for name, value in non_negative.items():
            if not math.isfinite(value) or value < 0:
                msg = f"plan.{name} must be a finite number >= 0, got {value}"
                raise ConfigError(msg)
        if self.approach_waypoints < 1 or self.ik_max_iterations < 1:
            msg = f"plan.approach_waypoints and plan.ik_max_iterations must be >= 1, got {self.approach_waypoints} and {self.ik_max_iterations}"
            raise ConfigError(msg)
        if not 0.0 < self.velocity_scale <= 1.0:
            msg = f"plan.velocity_scale must be in (0, 1], got {self.velocity_scale}"
            raise ConfigError(msg)
        if self.close_width_m > self.max_opening_m:
            msg = f"plan.close_width_m ({self.close_width_m}) must not exceed plan.max_opening_m ({self.max_opening_m})"
            raise ConfigError(msg)
        if not math.isfinite(self.table_z_m):
            msg = f"plan.table_z_m must be finite, got {self.table_z_m}"
            raise ConfigError(msg)


@dataclass(frozen=True, slots=True)
class _Step:
    label: str
    kind: ArmCommandKind
    q: FloatArray
    T: Matrix4
    gripper_width_m: float = math.nan


class _PlanFailure(Exception):  # noqa: N818 - internal signal
    pass


@register("plan", "dls", DlsPlanConfig)
class DlsPlanner:
    """Damped-least-squares IK and seed 002's approach (pre-grasp, open, rotate, descend, close, lift)."""

    def __init__(self, config: DlsPlanConfig, context: StageContext) -> None:
        self.config = config
        self.context = context
        try:
            self.robot: RobotModel = load_robot(context.robot)
        except KinematicsError as err:
            msg = f"pipeline.robot: {err}"
            raise ConfigError(msg) from err
        self.envelope = SafetyEnvelope(
            self.robot,
            workspace=self.robot.workspace.with_table_z(config.table_z_m),
            velocity_scale=config.velocity_scale,
            max_gripper_width_m=config.max_opening_m,
        )
        limits = np.asarray(self.robot.velocity_limit_rad_s) * config.velocity_scale
        self._speed_rad_s = np.minimum(limits, config.max_joint_speed_rad_s)
        self._command_speed_rad_s = float(self._speed_rad_s.min())

    # ------------------------------------------------------------------ public

    def __call__(
        self, observation: Observation, target: Grasp
    ) -> tuple[JointTrajectory | None, tuple[ArmCommand, ...]]:
        if target.pose_base is None:
            msg = f"the target (object {target.instance_id}) has no pose in base_link"
            raise StageSkipped(msg)
        stamp = observation.stamp_ns
        try:
            q_start = self._start(observation)
            T_grasp = pose_matrix(target.pose_base.position_m, target.pose_base.orientation_xyzw)
            steps = self._plan(q_start, T_grasp, target)
        except _PlanFailure as failure:
            return None, (self._refused_command(stamp, target, str(failure)),)
        trajectory = self._trajectory(stamp, q_start, steps)
        commands = tuple(self._command(stamp, k, step, target) for k, step in enumerate(steps))
        if not target.feasible or target.width_m > self.config.max_opening_m:
            reason = (
                f"grasp on object {target.instance_id} is infeasible: width {target.width_m:.4f} m, "
                f"gripper opens {self.config.max_opening_m:.4f} m"
            )
            commands = tuple(_refuse(c, reason) for c in commands)
        return trajectory, self.envelope.judge(commands, trajectory=trajectory)

    # ------------------------------------------------------------------ planning

    def _start(self, observation: Observation) -> FloatArray:
        state = observation.arm_state
        if state is None:
            return np.asarray(self.robot.home_rad, dtype=np.float64)
        by_name = dict(zip(state.joint_names, state.position_rad, strict=False))
        missing = [n for n in self.robot.joint_names if n not in by_name]
        if missing or len(state.joint_names) != len(state.position_rad):
            msg = f"the arm state's joints {state.joint_names} do not cover the {self.robot.name}'s {self.robot.joint_names}"
            raise _PlanFailure(msg)
        q = np.asarray([by_name[n] for n in self.robot.joint_names], dtype=np.float64)
        if not np.all(np.isfinite(q)):
            msg = f"the arm state holds NaN/Inf: {tuple(q.tolist())}"
            raise _PlanFailure(msg)
        return q

    def _plan(self, q_start: FloatArray, T_grasp: Matrix4, target: Grasp) -> list[_Step]:
        T_start = self.robot.fk(q_start, "gripper")
        flipped = T_grasp.copy()
        flipped[:3, :2] *= -1.0  # turned by π about the approach axis: x, y reversed
        candidates = sorted((T_grasp, flipped), key=lambda T: abs(_turn_about_z(T_start[:3, :3], T[:3, :3])))
        failures: list[str] = []
        for T_target in candidates:
            try:
                return self._plan_for(q_start, T_start, T_target, target)
            except _PlanFailure as failure:
                failures.append(str(failure))
        msg = (
            f"no joint solution for the grasp on object {target.instance_id}: "
            + "; with the jaws turned by π: ".join(failures)
        )
        raise _PlanFailure(msg)

    def _plan_for(
        self, q_start: FloatArray, T_start: Matrix4, T_target: Matrix4, target: Grasp
    ) -> list[_Step]:
        cfg = self.config
        approach = T_target[:3, 2]
        turn = _turn_about_z(T_start[:3, :3], T_target[:3, :3])
        T_pre = T_target.copy()
        T_pre[:3, 3] = T_target[:3, 3] - cfg.approach_height_m * approach
        T_pre_unturned = T_pre.copy()
        T_pre_unturned[:3, :3] = T_target[:3, :3] @ _rot_z(-turn)
        T_lift = T_target.copy()
        T_lift[2, 3] += cfg.lift_height_m
        opening = min(cfg.max_opening_m, target.width_m + cfg.open_margin_m)

        steps: list[_Step] = []
        q = q_start
        n = cfg.approach_waypoints
        for k in range(1, n + 1):
            T_k = _interpolate(T_start, T_pre_unturned, k / n)
            q = self._solve(T_k, q, f"approach waypoint {k}")
            steps.append(_Step(f"approach_{k}", "move_joints", q, T_k))
        steps.append(_Step("open", "gripper", q, steps[-1].T, opening))
        q = self._solve(T_pre, q, "rotate")
        steps.append(_Step("rotate", "move_joints", q, T_pre))
        q = self._solve(T_target, q, "descend")
        steps.append(_Step("descend", "move_joints", q, T_target))
        steps.append(_Step("close", "gripper", q, T_target, cfg.close_width_m))
        q = self._solve(T_lift, q, "lift")
        steps.append(_Step("lift", "move_joints", q, T_lift))
        return steps

    def _solve(self, T: Matrix4, q_seed: FloatArray, label: str) -> FloatArray:
        cfg = self.config
        best: Any = None
        for seed in (q_seed, np.asarray(self.robot.home_rad)):
            result = self.robot.ik(
                T,
                q0=seed,
                max_iterations=cfg.ik_max_iterations,
                tolerance_m=cfg.ik_tolerance_m,
                tolerance_rad=cfg.ik_tolerance_rad,
                damping=cfg.ik_damping,
            )
            if result.converged:
                return np.asarray(result.q, dtype=np.float64)
            if best is None or result.position_error_m < best.position_error_m:
                best = result
        msg = (
            f"IK did not converge for the {label} pose at {tuple(np.round(T[:3, 3], 4).tolist())} m "
            f"(best: position error {best.position_error_m:.4f} m, rotation error {best.rotation_error_rad:.4f} rad "
            f"after {best.iterations} iterations)"
        )
        raise _PlanFailure(msg)

    # ------------------------------------------------------------------ output

    def _trajectory(self, stamp_ns: int, q_start: FloatArray, steps: list[_Step]) -> JointTrajectory:
        zeros = tuple(0.0 for _ in self.robot.joint_names)
        points = [
            TrajectoryPoint(positions_rad=_floats(q_start), velocities_rad_s=zeros, time_from_start_ns=0)
        ]
        t_ns = 0
        previous = q_start
        for step in steps:
            if step.kind == "gripper":
                dt_s = self.config.gripper_time_s
            else:
                dt_s = max(
                    self.config.min_segment_s, float(np.max(np.abs(step.q - previous) / self._speed_rad_s))
                )
            t_ns += math.ceil(dt_s * 1e9)
            points.append(
                TrajectoryPoint(
                    positions_rad=_floats(step.q),
                    velocities_rad_s=zeros,
                    time_from_start_ns=t_ns,
                    gripper_width_m=step.gripper_width_m,
                )
            )
            previous = step.q
        return JointTrajectory(stamp_ns=stamp_ns, joint_names=self.robot.joint_names, points=tuple(points))

    def _command(self, stamp_ns: int, k: int, step: _Step, target: Grasp) -> ArmCommand:
        pose = pose_from_matrix(step.T, frame_id="base_link")
        if step.kind == "gripper":
            return ArmCommand(
                stamp_ns=stamp_ns,
                sequence=k,
                kind="gripper",
                gripper_width_m=step.gripper_width_m,
                max_velocity_rad_s=self._command_speed_rad_s,
                instance_id=target.instance_id,
                pose_base=pose,
            )
        return ArmCommand(
            stamp_ns=stamp_ns,
            sequence=k,
            kind="move_joints",
            joint_names=self.robot.joint_names,
            target_rad=_floats(step.q),
            pose_base=pose,
            max_velocity_rad_s=self._command_speed_rad_s,
            instance_id=target.instance_id,
        )

    def _refused_command(self, stamp_ns: int, target: Grasp, reason: str) -> ArmCommand:
        command = ArmCommand(
            stamp_ns=stamp_ns,
            sequence=0,
            kind="move_cartesian",
            joint_names=self.robot.joint_names,
            pose_base=target.pose_base,
            max_velocity_rad_s=self._command_speed_rad_s,
            instance_id=target.instance_id,
        )
        return self.envelope.judge((_refuse(command, reason),))[0]


def _refuse(command: ArmCommand, reason: str) -> ArmCommand:
    from dataclasses import replace

    return replace(command, accepted=False, reason=reason)


def _floats(q: FloatArray) -> tuple[float, ...]:
    return tuple(float(v) for v in q)


def _rot_z(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _turn_about_z(R_from: FloatArray, R_to: FloatArray) -> float:
    """Signed turn (rad) about ``R_to``'s z axis from ``R_from``'s x axis (projected) to ``R_to``'s."""
    z = R_to[:, 2]
    x_from = R_from[:, 0] - float(R_from[:, 0] @ z) * z
    if float(np.linalg.norm(x_from)) < 1e-6:  # start x along the approach axis: use its y
        x_from = np.cross(R_from[:, 1] - float(R_from[:, 1] @ z) * z, z)
    x_from = x_from / float(np.linalg.norm(x_from))
    x_to = R_to[:, 0]
    return math.atan2(float(np.cross(x_from, x_to) @ z), float(x_from @ x_to))


def _interpolate(T_a: Matrix4, T_b: Matrix4, s: float) -> Matrix4:
    """Straight-line position and geodesic rotation between two poses (s in [0, 1])."""
    import pinocchio as pin

    R_ab = T_a[:3, :3].T @ T_b[:3, :3]
    out = np.eye(4)
    out[:3, :3] = T_a[:3, :3] @ np.asarray(pin.exp3(s * np.asarray(pin.log3(R_ab))))
    out[:3, 3] = (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3]
    return out
