"""Arm models: pinocchio kinematics of the packaged URDFs, FK, damped-least-squares IK.

Three arms ship in ``grasplog/robots/`` (licences and PROVENANCE notes beside them):

- ``tm5_700``, ``tm5_900``: Techman TM5 nominal URDFs (seed 000's arm).
- ``open_manipulator_p``: ROBOTIS OpenMANIPULATOR-P, 6 DoF (seed 002's arm).

Frames follow DESIGN.md §3: the root link is ``base_link``; ``tool0`` is the flange
(+z out of the flange); ``gripper`` is the point between the fingertips with +z the
approach direction and +x the closing axis. The gripper offsets are documented in the
URDFs and PROVENANCE notes: 0.147 m from the flange for the OpenMANIPULATOR-P (the
ROBOTIS gripper's ``end_effector_link``), 0.150 m for the TM5 (an assumed 3-D printed
parallel gripper as in seed 000).

Joint limits are the URDFs'. For the OpenMANIPULATOR-P they are narrower than seed
002's Table 1 ("working range"):

======  =====================  ===============
joint   seed 002 Table 1 (°)   URDF (rad)
======  =====================  ===============
1       ±180                   ±π/2
2       ±90                    ±π/2
3       −90 … +90              ±π/2
4       ±180                   ±π/2
5       ±90                    ±π/2
6       ±180                   ±π/2
======  =====================  ===============

Joints 1, 4 and 6 are limited to ±90° by the URDF while the paper quotes ±180°; grasplog
keeps the URDF's (safer) range and exposes the paper's as :data:`SEED002_TABLE1_RANGE_DEG`.
A user whose arm really has the wider range edits the packaged URDF, not the code.

The URDF zero pose differs from the DH zero of seed 002 Table 3: see
``tests/pipeline/test_kinematics.py`` for the joint offsets that map one onto the other.

A :class:`RobotModel` is cached per name and shared; its pinocchio ``Data`` is guarded by
a lock, so one model may be used from the recorder thread and an arm-server thread.
"""

from __future__ import annotations

import functools
import math
import threading
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any, Final

import numpy as np

from grasplog.errors import InputError
from grasplog.types import FloatArray, Matrix4

__all__ = [
    "ROBOTS",
    "SEED002_TABLE1_RANGE_DEG",
    "IKResult",
    "KinematicsError",
    "LinkEdge",
    "RobotModel",
    "Workspace",
    "load_robot",
    "pose_matrix",
    "rotation_error_rad",
    "urdf_resource",
]

#: Names of the packaged arm models.
ROBOTS: Final = ("tm5_700", "tm5_900", "open_manipulator_p")

#: Seed 002 Table 1: the OpenMANIPULATOR-P's working range per joint (degrees, lower, upper).
SEED002_TABLE1_RANGE_DEG: Final[tuple[tuple[float, float], ...]] = (
    (-180.0, 180.0),
    (-90.0, 90.0),
    (-90.0, 90.0),
    (-180.0, 180.0),
    (-90.0, 90.0),
    (-180.0, 180.0),
)

# package folder, URDF file, home pose (rad), keep-out radius around the base axis (m)
_PACKAGED: Final[dict[str, tuple[str, str, tuple[float, ...], float]]] = {
    # TM5: shoulder forward, gripper pointing straight down ~0.45 m in front of the base.
    # Home poses: the gripper points straight down (closing axis along base +y), at
    # (0.40, 0, 0.30) m for the TM5-700, (0.45, 0, 0.35) m for the TM5-900 and
    # (0.30, 0, 0.10) m for the OpenMANIPULATOR-P, whose ±π/2 limits allow a vertical
    # gripper only below z ≈ 0.19 m.
    "tm5_700": (
        "techman_tm5",
        "tm5-700-nominal.urdf",
        (0.3107, -0.0713, 1.3497, 0.2924, 1.5708, 0.3107),
        0.12,
    ),
    "tm5_900": (
        "techman_tm5",
        "tm5-900-nominal.urdf",
        (0.2752, -0.1918, 1.6486, 0.114, 1.5708, 0.2752),
        0.12,
    ),
    "open_manipulator_p": (
        "open_manipulator_p",
        "open_manipulator_p.urdf",
        (0.0, 0.0581, 0.2546, 0.0, 1.2581, 0.0),
        0.06,
    ),
}


class KinematicsError(InputError):
    """A kinematics call got an unusable argument (wrong length, NaN, unknown frame)."""


@dataclass(frozen=True, slots=True)
class Workspace:
    """Where the gripper may go, in ``base_link`` (m).

    Attributes:
        center_m: Centre of the reach sphere: the shoulder (second joint's origin).
        reach_m: Radius of the reach sphere: the summed link lengths from the shoulder to
            the gripper, so nothing outside it is kinematically reachable.
        min_xyz_m: Lower corner of the allowed box; ``z`` is the table plane (nothing
            below it is allowed for the elbow, wrist, flange or gripper).
        max_xyz_m: Upper corner of the allowed box.
        keepout_radius_m: The gripper stays at least this far from the base's z axis.
    """

    center_m: tuple[float, float, float]
    reach_m: float
    min_xyz_m: tuple[float, float, float]
    max_xyz_m: tuple[float, float, float]
    keepout_radius_m: float

    def violation(self, position_m: Sequence[float] | FloatArray, *, what: str = "gripper") -> str:
        """Why ``position_m`` is outside the workspace, or ``""`` when inside."""
        p = np.asarray(position_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return f"{what} position {tuple(p.tolist())} is not a finite 3-vector"
        lo, hi = np.asarray(self.min_xyz_m), np.asarray(self.max_xyz_m)
        for axis, name in enumerate("xyz"):
            if not lo[axis] <= p[axis] <= hi[axis]:
                return f"{what} {name} = {p[axis]:.4f} m is outside the workspace box [{lo[axis]:.4f}, {hi[axis]:.4f}] m"
        distance = float(np.linalg.norm(p - np.asarray(self.center_m)))
        if distance > self.reach_m:
            return f"{what} is {distance:.4f} m from the shoulder, beyond the reach of {self.reach_m:.4f} m"
        radial = math.hypot(float(p[0]), float(p[1]))
        if radial < self.keepout_radius_m:
            return f"{what} is {radial:.4f} m from the base axis, inside the keep-out radius of {self.keepout_radius_m:.4f} m"
        return ""

    def with_table_z(self, table_z_m: float) -> Workspace:
        """The same workspace with its floor at ``table_z_m``."""
        lo = (self.min_xyz_m[0], self.min_xyz_m[1], table_z_m)
        return Workspace(self.center_m, self.reach_m, lo, self.max_xyz_m, self.keepout_radius_m)


@dataclass(frozen=True, slots=True)
class IKResult:
    """Outcome of :meth:`RobotModel.ik`.

    Attributes:
        q: Joint positions (rad), inside the joint limits; the best iterate when not converged.
        converged: Both tolerances were met.
        position_error_m: Distance between the reached and the target frame origin.
        rotation_error_rad: Angle of the rotation between reached and target frame.
        iterations: Iterations used.
    """

    q: tuple[float, ...]
    converged: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


@dataclass(frozen=True, slots=True)
class LinkEdge:
    """One URDF joint as a ``/tf`` edge: ``parent`` → ``child`` link, its type."""

    joint_name: str
    joint_type: str
    parent: str
    child: str


def pose_matrix(position_m: Sequence[float], orientation_xyzw: Sequence[float]) -> Matrix4:
    """The 4×4 transform of a position (m) and a quaternion (x, y, z, w), normalised."""
    x, y, z, w = (float(v) for v in orientation_xyzw)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm) or norm < 1e-9:
        msg = f"expected a unit quaternion (x, y, z, w), got {tuple(orientation_xyzw)}; give a finite non-zero quaternion"
        raise KinematicsError(msg)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [float(v) for v in position_m]
    return T


def rotation_error_rad(R_a: FloatArray, R_b: FloatArray) -> float:
    """Angle (rad) of the rotation taking ``R_a`` onto ``R_b``."""
    cos = (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


class RobotModel:
    """A packaged arm: joint limits, FK of every link, DLS IK of any frame.

    Build with :func:`load_robot`. Joint vectors are in the order of ``joint_names``.
    """

    def __init__(
        self,
        *,
        name: str,
        urdf_text: str,
        home_rad: Sequence[float],
        keepout_radius_m: float,
        package_folder: Any = None,
    ) -> None:
        import pinocchio as pin

        self._pin: Any = pin
        self.name = name
        #: The packaged URDF (mesh paths relative to its folder, see :meth:`mesh_bytes`), for /robot_description.
        self.urdf_text = urdf_text
        self._package_folder = package_folder
        try:
            self._model: Any = pin.buildModelFromXML(urdf_text)
        except (RuntimeError, ValueError) as err:
            msg = f"pinocchio cannot parse the packaged URDF of {name}: {err}; reinstall grasplog"
            raise KinematicsError(msg) from err
        self._data: Any = self._model.createData()
        self._lock = threading.Lock()
        model = self._model
        self.joint_names: tuple[str, ...] = tuple(str(model.names[i]) for i in range(1, model.njoints))
        self.nq: int = int(model.nq)
        self.lower_rad: tuple[float, ...] = tuple(float(v) for v in model.lowerPositionLimit)
        self.upper_rad: tuple[float, ...] = tuple(float(v) for v in model.upperPositionLimit)
        self.velocity_limit_rad_s: tuple[float, ...] = tuple(float(v) for v in model.velocityLimit)
        self._lower = np.asarray(self.lower_rad)
        self._upper = np.asarray(self.upper_rad)
        self.home_rad: tuple[float, ...] = tuple(float(v) for v in home_rad)
        if len(self.home_rad) != self.nq or not self.within_limits(self.home_rad):
            msg = f"home pose of {name} {self.home_rad} is not within its joint limits"
            raise KinematicsError(msg)
        self._body_frames: tuple[tuple[str, int], ...] = tuple(
            (str(f.name), i) for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY
        )
        self.link_names: tuple[str, ...] = tuple(n for n, _ in self._body_frames)
        self._frame_ids: dict[str, int] = dict(self._body_frames)
        self.edges: tuple[LinkEdge, ...] = _urdf_edges(urdf_text)
        self.workspace: Workspace = self._build_workspace(keepout_radius_m)

    # ------------------------------------------------------------------ helpers

    def frame_id(self, frame: str) -> int:
        """pinocchio's id of a link frame (``gripper``, ``tool0``, ``base_link``...)."""
        fid = self._frame_ids.get(frame)
        if fid is None:
            msg = f"{self.name} has no frame {frame!r}; frames are {', '.join(self.link_names)}"
            raise KinematicsError(msg)
        return fid

    def _q(self, q: Sequence[float] | FloatArray, what: str = "q") -> FloatArray:
        arr = np.asarray(q, dtype=np.float64).reshape(-1)
        if arr.shape != (self.nq,):
            msg = f"{what} must hold {self.nq} joint positions of {self.name} ({', '.join(self.joint_names)}), got {arr.shape[0]}"
            raise KinematicsError(msg)
        if not math.isfinite(float(arr.sum())):  # NaN or Inf anywhere (cheaper than isfinite().all())
            msg = f"{what} must be finite, got {tuple(arr.tolist())}"
            raise KinematicsError(msg)
        return arr

    def within_limits(self, q: Sequence[float] | FloatArray, *, tolerance_rad: float = 1e-9) -> bool:
        """True when every joint of ``q`` is inside its URDF limits."""
        arr = np.asarray(q, dtype=np.float64)
        return bool(
            arr.shape == (self.nq,)
            and np.all(np.isfinite(arr))
            and np.all(arr >= self._lower - tolerance_rad)
            and np.all(arr <= self._upper + tolerance_rad)
        )

    def clip(self, q: Sequence[float] | FloatArray) -> FloatArray:
        """``q`` clipped into the joint limits."""
        clipped: FloatArray = np.clip(self._q(q), self._lower, self._upper)
        return clipped

    def _build_workspace(self, keepout_radius_m: float) -> Workspace:
        pin = self._pin
        model = self._model
        data = model.createData()
        pin.framesForwardKinematics(model, data, np.zeros(self.nq))
        # The shoulder: on the first joint's axis at the second joint's height.
        shoulder = np.array([*data.oMi[1].translation[:2], data.oMi[2].translation[2]])
        # Sum of the link lengths from the shoulder joint to the gripper frame.
        gripper = model.frames[self.frame_id("gripper")]
        reach = float(np.linalg.norm(gripper.placement.translation))
        joint = int(gripper.parentJoint)
        while joint > 2:
            reach += float(np.linalg.norm(model.jointPlacements[joint].translation))
            joint = int(model.parents[joint])
        top = float(shoulder[2]) + reach
        return Workspace(
            center_m=(float(shoulder[0]), float(shoulder[1]), float(shoulder[2])),
            reach_m=reach,
            min_xyz_m=(-reach, -reach, 0.0),
            max_xyz_m=(reach, reach, top),
            keepout_radius_m=keepout_radius_m,
        )

    def mesh_bytes(self, filename: str) -> bytes:
        """The bytes of a mesh the URDF references (``meshes/...``, relative to the URDF), for viewers."""
        if self._package_folder is None or filename.startswith(("/", "package://")) or ".." in filename:
            msg = f"{self.name} has no packaged mesh {filename!r}; URDF mesh paths are relative, like meshes/link1.stl"
            raise KinematicsError(msg)
        try:
            data: bytes = self._package_folder.joinpath(filename).read_bytes()
        except OSError as err:
            msg = f"{self.name} has no packaged mesh {filename!r}: {err}"
            raise KinematicsError(msg) from err
        return data

    # ------------------------------------------------------------------ forward kinematics

    def fk(self, q: Sequence[float] | FloatArray, frame: str = "gripper") -> Matrix4:
        """``T_base_from_frame`` (4×4) at joint positions ``q`` (rad)."""
        arr = self._q(q)
        fid = self.frame_id(frame)
        pin = self._pin
        with self._lock:
            pin.forwardKinematics(self._model, self._data, arr)
            matrix: Matrix4 = pin.updateFramePlacement(self._model, self._data, fid).homogeneous
        return matrix

    def frame_transforms(self, q: Sequence[float] | FloatArray) -> dict[str, Matrix4]:
        """``T_base_from_link`` of every link at ``q``, keyed by link name."""
        arr = self._q(q)
        pin = self._pin
        with self._lock:
            pin.framesForwardKinematics(self._model, self._data, arr)
            return {
                name: np.array(self._data.oMf[fid].homogeneous, dtype=np.float64)
                for name, fid in self._body_frames
            }

    def edge_transforms(self, q: Sequence[float] | FloatArray) -> tuple[tuple[LinkEdge, Matrix4], ...]:
        """``T_parent_from_child`` of every URDF joint at ``q`` (for ``/tf`` and ``/tf_static``)."""
        links = self.frame_transforms(q)
        out: list[tuple[LinkEdge, Matrix4]] = []
        for edge in self.edges:
            T_base_parent = links[edge.parent]
            T_base_child = links[edge.child]
            out.append((edge, _inverse(T_base_parent) @ T_base_child))
        return tuple(out)

    # ------------------------------------------------------------------ inverse kinematics

    def ik(
        self,
        T_base_from_gripper_target: Matrix4,
        *,
        q0: Sequence[float] | FloatArray | None = None,
        frame: str = "gripper",
        max_iterations: int = 100,
        tolerance_m: float = 1e-4,
        tolerance_rad: float = 1e-3,
        damping: float = 1e-3,
        max_step_rad: float = 0.5,
    ) -> IKResult:
        """Joint positions placing ``frame`` at the target, by damped least squares.

        Each iteration solves ``dq = Jᵀ (J Jᵀ + damping·I)⁻¹ e`` with ``e`` the local
        se(3) error ``log6(T_current⁻¹ T_target)`` and ``J`` the frame Jacobian in the
        local frame, limits the step to ``max_step_rad`` and clips ``q`` into the joint
        limits. Deterministic: the same arguments give the same result.

        Args:
            T_base_from_gripper_target: Target pose of ``frame`` in ``base_link`` (4×4).
            q0: Seed joint positions (rad); the home pose when None.
            frame: The frame to place (``gripper`` by default, or ``tool0``...).
            max_iterations: Iteration budget.
            tolerance_m: Position tolerance (m).
            tolerance_rad: Rotation tolerance (rad).
            damping: Added to the diagonal of ``J Jᵀ`` (m², rad²).
            max_step_rad: Largest joint step per iteration (rad).
        """
        pin = self._pin
        T = np.asarray(T_base_from_gripper_target, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            msg = f"the IK target must be a finite 4×4 transform, got shape {T.shape}"
            raise KinematicsError(msg)
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            msg = "the IK target's rotation is not orthonormal; build it with pose_matrix() or re-orthonormalise it"
            raise KinematicsError(msg)
        if max_iterations < 0 or damping < 0 or tolerance_m <= 0 or tolerance_rad <= 0:
            msg = f"IK needs max_iterations >= 0, damping >= 0 and positive tolerances, got {max_iterations}, {damping}, {tolerance_m}, {tolerance_rad}"
            raise KinematicsError(msg)
        q = self.clip(self.home_rad if q0 is None else self._q(q0, "q0"))
        fid = self.frame_id(frame)
        target = pin.SE3(R.copy(), T[:3, 3].copy())
        damping_eye = damping * np.eye(6)
        target_position = target.translation.copy()
        lower, upper = self._lower, self._upper
        local = pin.ReferenceFrame.LOCAL
        model, data = self._model, self._data
        best: tuple[float, FloatArray, float, float] | None = None
        iterations = 0
        with self._lock:
            for iterations in range(max_iterations + 1):
                pin.computeJointJacobians(model, data, q)  # also runs forward kinematics
                current = pin.updateFramePlacement(model, data, fid)
                error = pin.log6(current.actInv(target)).vector
                offset = target_position - current.translation
                position_error = math.sqrt(float(offset @ offset))
                rotation_error = math.sqrt(float(error[3:] @ error[3:]))
                score = position_error + 0.1 * rotation_error
                if best is None or score < best[0]:
                    best = (score, q, position_error, rotation_error)
                if position_error <= tolerance_m and rotation_error <= tolerance_rad:
                    best = (score, q, position_error, rotation_error)
                    break
                if iterations == max_iterations:
                    break
                J = pin.getFrameJacobian(model, data, fid, local)
                dq = J.T @ np.linalg.solve(J @ J.T + damping_eye, error)
                largest = float(np.abs(dq).max())
                if largest > max_step_rad:
                    dq *= max_step_rad / largest
                q = np.minimum(np.maximum(q + dq, lower), upper)  # a new array: best keeps its own
        assert best is not None
        _, q_best, position_error, rotation_error = best
        return IKResult(
            q=tuple(float(v) for v in q_best),
            converged=position_error <= tolerance_m and rotation_error <= tolerance_rad,
            position_error_m=position_error,
            rotation_error_rad=rotation_error,
            iterations=iterations,
        )

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, joints={self.joint_names})"


def _inverse(T: Matrix4) -> Matrix4:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _urdf_edges(urdf_text: str) -> tuple[LinkEdge, ...]:
    root = ET.fromstring(urdf_text)
    edges = []
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            continue
        edges.append(
            LinkEdge(
                joint_name=joint.get("name", ""),
                joint_type=joint.get("type", ""),
                parent=parent.get("link", ""),
                child=child.get("link", ""),
            )
        )
    # Parents before children (breadth first from the root), ties in URDF order.
    children = {e.child for e in edges}
    ordered: list[LinkEdge] = []
    frontier = sorted({e.parent for e in edges} - children)
    while frontier:
        step = [e for e in edges if e.parent in frontier]
        ordered.extend(step)
        frontier = [e.child for e in step]
    return tuple(ordered)


def urdf_resource(name: str) -> Any:
    """The packaged URDF of ``name`` as an importlib.resources Traversable."""
    if name not in _PACKAGED:
        msg = f"unknown robot {name!r}; packaged robots are {', '.join(ROBOTS)}"
        raise KinematicsError(msg)
    folder, filename, _, _ = _PACKAGED[name]
    return resources.files("grasplog.robots").joinpath(folder, filename)


@functools.cache
def load_robot(name: str) -> RobotModel:
    """The packaged model ``name`` (one of :data:`ROBOTS`), built once and cached."""
    resource = urdf_resource(name)
    folder, _, home, keepout = _PACKAGED[name]
    return RobotModel(
        name=name,
        urdf_text=resource.read_text(encoding="utf-8"),
        home_rad=home,
        keepout_radius_m=keepout,
        package_folder=resources.files("grasplog.robots").joinpath(folder),
    )
