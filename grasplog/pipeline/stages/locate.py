"""locate: image-plane grasps → ``gripper`` poses in the camera and arm base frames.

Pixel → camera by the pinhole model (seed 000 eqs. 10-16); camera → base by the
calibration's extrinsics: eye-to-hand ``T_base_from_camera = T_base_from_world @
T_world_from_camera`` (seed 000 eq. 28 lifted to SE(3)), eye-in-hand ``T_base_from_camera
= FK(q) @ T_tool0_from_camera`` (seed 002 eqs. 23-27). The ``gripper`` frame follows
DESIGN.md §3: +z the approach direction, +x the closing axis, origin between the
fingertips.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from grasplog.errors import CalibrationError, ConfigError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.geometry import (
    back_project,
    make_transform,
    pose_from_matrix,
    ray_plane_intersection,
)
from grasplog.pipeline.registry import StageContext, register
from grasplog.types import (
    ArmState,
    CameraCalibration,
    CameraIntrinsics,
    FloatArray,
    Grasp,
    GraspArray,
    Matrix4,
    Observation,
)

__all__ = [
    "ApproachMode",
    "PinholeLocateConfig",
    "PinholeLocator",
    "T_base_from_camera",
    "T_camera_from_gripper",
    "approach_direction_camera",
]

ApproachMode = Literal["table_normal", "camera_ray", "optical_axis"]

_DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True, slots=True)
class PinholeLocateConfig:
    """Parameters of the pinhole locator."""

    approach: ApproachMode = "table_normal"
    """Gripper +z: straight down onto the table (world or base -z), along the camera ray to the grasp point, or along the optical axis."""
    surface_offset_m: float = 0.0
    """How far past the measured surface (m, along the approach) the gripper origin goes; 0 = at the surface."""
    undistort: bool = True
    """Remove the colour stream's lens distortion from grasp pixels before back-projection."""
    axis_probe_px: float = 10.0
    """Half-length (px) of the image segment used to lift the closing axis into 3-D."""

    def validate(self) -> None:
        if not math.isfinite(self.surface_offset_m) or abs(self.surface_offset_m) > 0.5:
            msg = f"locate.surface_offset_m must be finite and within ±0.5 m, got {self.surface_offset_m}"
            raise ConfigError(msg)
        if not self.axis_probe_px > 0:
            msg = f"locate.axis_probe_px must be > 0, got {self.axis_probe_px}"
            raise ConfigError(msg)


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    out: FloatArray = v / n
    return out


def approach_direction_camera(
    calibration: CameraCalibration,
    point_camera_m: FloatArray,
    *,
    mode: ApproachMode,
    T_base_from_camera: Matrix4 | None = None,
) -> FloatArray:
    """The gripper's approach (+z) as a unit vector in the camera frame.

    ``table_normal`` points down onto the table: world -z when the camera's world
    pose is known, else base -z (the table parallel to the base), else it falls back
    to the camera ray.
    """
    if mode == "table_normal":
        if calibration.T_world_from_camera is not None:
            out: FloatArray = np.asarray(calibration.T_world_from_camera)[:3, :3].T @ _DOWN
            return _unit(out)
        if T_base_from_camera is not None:
            out = np.asarray(T_base_from_camera)[:3, :3].T @ _DOWN
            return _unit(out)
        mode = "camera_ray"
    if mode == "camera_ray" and float(np.linalg.norm(point_camera_m)) > 0:
        return _unit(np.asarray(point_camera_m, dtype=np.float64))
    return np.array([0.0, 0.0, 1.0])


def T_camera_from_gripper(  # noqa: N802
    grasp: Grasp,
    intrinsics: CameraIntrinsics,
    calibration: CameraCalibration,
    *,
    config: PinholeLocateConfig,
    T_base_from_camera: Matrix4 | None = None,
) -> Matrix4 | None:
    """The ``gripper`` frame of ``grasp`` in the camera frame, or None without a usable depth.

    The origin is the back-projected grasp centre at ``grasp.depth_m`` (seed 000
    eqs. 14-16) moved ``surface_offset_m`` along the approach. The closing axis is the
    image direction ``angle_rad`` lifted onto the plane through the grasp point normal
    to the approach, so a tilted camera still closes along the table.
    """
    if not (math.isfinite(grasp.depth_m) and grasp.depth_m > 0):
        return None
    u, v = grasp.center_px
    point = back_project([[u, v]], [grasp.depth_m], intrinsics, undistort=config.undistort)[0]
    z_axis = approach_direction_camera(
        calibration, point, mode=config.approach, T_base_from_camera=T_base_from_camera
    )
    h = max(config.axis_probe_px, 0.5 * grasp.width_px)
    du, dv = math.cos(grasp.angle_rad) * h, math.sin(grasp.angle_rad) * h
    probes = [[u - du, v - dv], [u + du, v + dv]]
    ends = ray_plane_intersection(
        probes,
        intrinsics,
        plane_point_camera_m=point,
        plane_normal_camera=z_axis,
        undistort=config.undistort,
    )
    if not np.isfinite(ends).all():
        ends = back_project(probes, [grasp.depth_m, grasp.depth_m], intrinsics, undistort=config.undistort)
    x_axis = ends[1] - ends[0]
    x_axis = x_axis - float(x_axis @ z_axis) * z_axis
    if float(np.linalg.norm(x_axis)) < 1e-12:
        return None
    x_axis = _unit(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    rotation = np.column_stack([x_axis, y_axis, z_axis])
    return make_transform(rotation, point + config.surface_offset_m * z_axis)


def _joint_positions(state: ArmState, names: tuple[str, ...]) -> list[float]:
    by_name = dict(zip(state.joint_names, state.position_rad, strict=False))
    missing = [n for n in names if n not in by_name]
    if missing:
        msg = f"the arm state lacks joint(s) {', '.join(missing)} of the robot model (it has {', '.join(state.joint_names)}); record the arm the pipeline is configured for"
        raise CalibrationError(msg)
    return [float(by_name[n]) for n in names]


def T_base_from_camera(  # noqa: N802
    calibration: CameraCalibration, arm_state: ArmState | None, *, robot: Any = None
) -> Matrix4:
    """Camera → arm base for either mount; raises :class:`StageSkipped` when it is unknown.

    ``robot`` is a kinematics model with ``joint_names`` and ``fk(q, frame=...)``,
    needed for an eye-in-hand camera.
    """
    if calibration.mount == "fixed":
        if calibration.T_world_from_camera is None or calibration.T_base_from_world is None:
            raise StageSkipped(
                "no extrinsics: the calibration lacks T_world_from_camera or T_base_from_world (run `grasplog calibrate`)"
            )
        return np.asarray(calibration.T_base_from_world) @ np.asarray(calibration.T_world_from_camera)
    if calibration.T_tool0_from_camera is None:
        raise StageSkipped("no extrinsics: the eye-in-hand calibration lacks T_tool0_from_camera")
    if arm_state is None:
        raise StageSkipped("no arm state: an eye-in-hand camera needs the joint state of its frame")
    if robot is None:
        raise StageSkipped("no robot model to compute the eye-in-hand camera pose")
    q = _joint_positions(arm_state, tuple(robot.joint_names))
    T_base_from_tool0 = np.asarray(robot.fk(np.asarray(q, dtype=np.float64), frame="tool0"), dtype=np.float64)
    return T_base_from_tool0 @ np.asarray(calibration.T_tool0_from_camera)


@register("locate", "pinhole", PinholeLocateConfig)
class PinholeLocator:
    """Pinhole back-projection, then camera → base by the calibration (both mounts)."""

    def __init__(self, config: PinholeLocateConfig, context: StageContext) -> None:
        self.config = config
        self.context = context
        self._robot: Any = None

    def _robot_model(self) -> Any:
        if self._robot is None:
            from grasplog.pipeline.kinematics import load_robot

            self._robot = load_robot(self.context.robot)
        return self._robot

    def __call__(self, observation: Observation, grasps: GraspArray) -> tuple[GraspArray, Grasp | None]:
        calib = observation.calibration
        needs_robot = (
            calib.mount == "hand"
            and calib.T_tool0_from_camera is not None
            and observation.arm_state is not None
        )
        robot = self._robot_model() if needs_robot else None
        T_bc = T_base_from_camera(calib, observation.arm_state, robot=robot)
        located: list[Grasp] = []
        for grasp in grasps.grasps:
            T_cg = T_camera_from_gripper(
                grasp, calib.color, calib, config=self.config, T_base_from_camera=T_bc
            )
            if T_cg is None:
                located.append(grasp)
                continue
            located.append(
                dataclasses.replace(
                    grasp,
                    pose_camera=pose_from_matrix(T_cg, frame_id=grasps.frame_id),
                    pose_base=pose_from_matrix(T_bc @ T_cg, frame_id="base_link"),
                )
            )
        out = GraspArray(
            stamp_ns=grasps.stamp_ns,
            grasps=tuple(located),
            target_id=grasps.target_id,
            frame_id=grasps.frame_id,
        )
        return out, out.target()
