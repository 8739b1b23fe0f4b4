"""Value types shared by every part of grasplog.

Frozen dataclasses, SI units (metres, radians), integer nanoseconds for time, and
frames in names (``T_base_from_camera @ p_camera`` reads right). This module imports
nothing else of grasplog, so every part may depend on it.

Arrays held by these types are never copied on construction and must not be mutated
afterwards; dataclasses holding arrays use ``eq=False`` (compare with the helpers in
tests, not with ``==``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

__all__ = [
    "CATEGORIES",
    "SUBCATEGORIES",
    "SUBCATEGORY_TO_CATEGORY",
    "ArmCommand",
    "ArmCommandKind",
    "ArmLink",
    "ArmState",
    "BoolMask",
    "CameraCalibration",
    "CameraInfo",
    "CameraIntrinsics",
    "CameraMount",
    "Category",
    "ColorImage",
    "DepthImage",
    "Detection",
    "DetectionArray",
    "Diagnostics",
    "Event",
    "EventKind",
    "FloatArray",
    "Grasp",
    "GraspArray",
    "InstanceImage",
    "JointTrajectory",
    "Matrix4",
    "ObjectDepth",
    "ObjectDepthArray",
    "Observation",
    "PipelineOutput",
    "Pose",
    "Segmenter",
    "Source",
    "StageStatus",
    "Subcategory",
    "TopicHealth",
    "TrajectoryPoint",
    "Transform",
    "UInt8Image",
    "UInt16Image",
    "normalize_angle_rad",
]

FloatArray = npt.NDArray[np.float64]
UInt8Image = npt.NDArray[np.uint8]
UInt16Image = npt.NDArray[np.uint16]
BoolMask = npt.NDArray[np.bool_]
#: A 4×4 homogeneous transform, row-major, float64.
Matrix4 = npt.NDArray[np.float64]

Category = Literal["long", "circle", "columnar", "blade"]
Subcategory = Literal["long", "hollow", "solid", "plain", "with_handle", "blade_with_grasp", "round_grasp"]
CATEGORIES: tuple[Category, ...] = ("long", "circle", "columnar", "blade")
SUBCATEGORIES: tuple[Subcategory, ...] = (
    "long",
    "hollow",
    "solid",
    "plain",
    "with_handle",
    "blade_with_grasp",
    "round_grasp",
)
SUBCATEGORY_TO_CATEGORY: Mapping[Subcategory, Category] = {
    "long": "long",
    "hollow": "circle",
    "solid": "circle",
    "plain": "columnar",
    "with_handle": "columnar",
    "blade_with_grasp": "blade",
    "round_grasp": "blade",
}

CameraMount = Literal["fixed", "hand"]
ArmCommandKind = Literal["move_joints", "move_cartesian", "gripper", "stop"]
EventKind = Literal["placement_start", "placement_end", "touch_point", "grasp_result", "note"]
StageStatus = Literal["ok", "skipped", "failed"]


def normalize_angle_rad(angle_rad: float) -> float:
    """Normalise an image-plane closing-axis angle to [-π/2, π/2).

    A closing axis has no direction, so angles π apart are the same axis.
    """
    wrapped = math.fmod(angle_rad + math.pi / 2, math.pi)
    if wrapped < 0:
        wrapped += math.pi
    result = wrapped - math.pi / 2
    # fmod can land exactly on +π/2 through rounding; fold it back.
    return -math.pi / 2 if result >= math.pi / 2 else result


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid pose: position (m) and unit quaternion (x, y, z, w) in ``frame_id``."""

    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    frame_id: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class Transform:
    """``T_parent_from_child`` as a 4×4 matrix, stamped (ns).

    ``matrix @ p_child`` gives the point in the parent frame.
    """

    stamp_ns: int
    parent_frame: str
    child_frame: str
    matrix: Matrix4


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one stream (pixels), with its distortion model."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"
    frame_id: str = "camera_color_optical_frame"

    def K(self) -> FloatArray:  # noqa: N802 - the conventional name of the matrix
        """The 3×3 camera matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """Stamped intrinsics, as on a ``camera_info`` topic."""

    stamp_ns: int
    intrinsics: CameraIntrinsics


@dataclass(frozen=True, slots=True, eq=False)
class CameraCalibration:
    """Everything needed to map colour pixels to depth, camera, world and arm base.

    Attributes:
        color: Intrinsics of the colour stream.
        depth: Intrinsics of the depth stream.
        color_to_depth: 2×3 affine mapping colour pixel (u, v, 1) to depth pixel
            (seed 002 eq. 2).
        depth_scale_m: Metres per unit of a 16UC1 depth image (0.001 for millimetres).
        native_depth_unit_m: The sensor's own depth unit (an L515 has 0.00025 m).
        mount: ``fixed`` (eye-to-hand, seed 000) or ``hand`` (eye-in-hand, seed 002).
        T_world_from_camera: Camera pose in the table frame, or None when unknown.
        T_base_from_world: Table frame in the arm base frame, or None.
        T_tool0_from_camera: Hand-eye transform for an eye-in-hand camera, or None.
    """

    color: CameraIntrinsics
    depth: CameraIntrinsics
    color_to_depth: FloatArray = field(default_factory=lambda: np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    depth_scale_m: float = 0.001
    native_depth_unit_m: float = 0.001
    mount: CameraMount = "fixed"
    T_world_from_camera: Matrix4 | None = None
    T_base_from_world: Matrix4 | None = None
    T_tool0_from_camera: Matrix4 | None = None

    def T_base_from_camera(self) -> Matrix4 | None:  # noqa: N802
        """Camera in arm base for a fixed camera, or None when extrinsics are missing."""
        if self.mount != "fixed":
            return None
        if self.T_world_from_camera is None or self.T_base_from_world is None:
            return None
        return self.T_base_from_world @ self.T_world_from_camera

    @property
    def has_extrinsics(self) -> bool:
        """True when a pixel can be mapped to the arm base frame."""
        if self.mount == "hand":
            return self.T_tool0_from_camera is not None
        return self.T_world_from_camera is not None and self.T_base_from_world is not None


# --------------------------------------------------------------------------- sensors


@dataclass(frozen=True, slots=True, eq=False)
class ColorImage:
    """A colour frame: ``pixels`` is H×W×3 uint8 in ``encoding`` order."""

    stamp_ns: int
    pixels: UInt8Image
    encoding: Literal["rgb8", "bgr8"] = "rgb8"
    frame_id: str = "camera_color_optical_frame"

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    def rgb(self) -> UInt8Image:
        """The pixels in RGB order (a view when already RGB)."""
        return self.pixels if self.encoding == "rgb8" else self.pixels[:, :, ::-1]


@dataclass(frozen=True, slots=True, eq=False)
class DepthImage:
    """A depth frame per REP 118: 16UC1 in units of ``depth_scale_m``, 0 = missing.

    ``raw`` may also be float32 metres (32FC1), where NaN or 0 is missing.
    """

    stamp_ns: int
    raw: npt.NDArray[np.uint16] | npt.NDArray[np.float32]
    depth_scale_m: float = 0.001
    frame_id: str = "camera_depth_optical_frame"

    @property
    def height(self) -> int:
        return int(self.raw.shape[0])

    @property
    def width(self) -> int:
        return int(self.raw.shape[1])

    def depth_m(self) -> npt.NDArray[np.float32]:
        """Depth in metres, float32, with 0 where the value is missing."""
        if self.raw.dtype == np.uint16:
            return self.raw.astype(np.float32) * np.float32(self.depth_scale_m)
        return np.nan_to_num(self.raw.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)

    def valid(self) -> BoolMask:
        """Pixels holding a measured depth."""
        return self.depth_m() > 0


@dataclass(frozen=True, slots=True, eq=False)
class ArmState:
    """Joint state of the arm (rad, rad/s, N·m) and its gripper opening (m)."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    position_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()
    gripper_width_m: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Observation:
    """What the pipeline sees for one colour frame.

    ``stamp_ns`` is the colour frame's capture stamp: the pairing key of every output.
    """

    color: ColorImage
    depth: DepthImage | None
    calibration: CameraCalibration
    arm_state: ArmState | None = None
    background: ColorImage | None = None

    @property
    def stamp_ns(self) -> int:
        return self.color.stamp_ns


# --------------------------------------------------------------------------- perception


@dataclass(frozen=True, slots=True, eq=False)
class Detection:
    """One object instance: box (px, x0 y0 inclusive, x1 y1 exclusive), class, mask."""

    instance_id: int
    bbox_px: tuple[int, int, int, int]
    category: Category
    subcategory: Subcategory
    score: float
    mask: BoolMask
    class_name: str = ""
    subcategory_probs: tuple[float, ...] = ()
    """The segmenter's probability of each of :data:`SUBCATEGORIES`, in that order, when
    it predicts them (``segment.learned``), else empty. Kept in memory for the classify
    stage (``classify.fused`` weighs it against the object's shape); the recorded
    ``Detection`` message carries the decided subcategory and the score."""


@dataclass(frozen=True, slots=True, eq=False)
class DetectionArray:
    """Every instance found in one colour frame (``width``×``height`` pixels)."""

    stamp_ns: int
    width: int
    height: int
    detections: tuple[Detection, ...] = ()
    frame_id: str = "camera_color_optical_frame"

    def __iter__(self) -> Iterator[Detection]:
        return iter(self.detections)

    def __len__(self) -> int:
        return len(self.detections)


@dataclass(frozen=True, slots=True, eq=False)
class InstanceImage:
    """A mono16 instance-id image: 0 = background, k = ``instance_id`` k."""

    stamp_ns: int
    ids: UInt16Image
    frame_id: str = "camera_color_optical_frame"


@dataclass(frozen=True, slots=True)
class ObjectDepth:
    """One object's distance along the optical axis (m) by every imputation method.

    Attributes:
        methods: ``(method name, depth_m)`` pairs in a fixed order; NaN when a method
            has no valid pixel to work with.
        chosen_method: The configured method; ``depth_m`` is its value.
        valid_fraction: Share of the mask's pixels with a measured depth.
        true_depth_m: Ground truth when known (synthetic scenes), else NaN.
    """

    instance_id: int
    methods: tuple[tuple[str, float], ...]
    chosen_method: str
    depth_m: float
    valid_fraction: float
    true_depth_m: float = math.nan

    def value(self, method: str) -> float:
        """The estimate of one method (KeyError when it was not computed)."""
        for name, depth_m in self.methods:
            if name == method:
                return depth_m
        raise KeyError(method)


@dataclass(frozen=True, slots=True)
class ObjectDepthArray:
    """Per-object depths of one frame and the nearest object (the target, 0 = none)."""

    stamp_ns: int
    objects: tuple[ObjectDepth, ...] = ()
    target_id: int = 0
    frame_id: str = "camera_color_optical_frame"


@dataclass(frozen=True, slots=True)
class Grasp:
    """A parallel-jaw grasp on one object.

    ``stamp_ns`` is the colour frame's stamp (the same as its GraspArray's).
    ``angle_rad`` is the image-plane direction of the closing axis (DESIGN.md §3),
    measured from +u towards +v, in [-π/2, π/2). ``width_m`` is the opening needed
    along that axis, ``jaw_m`` the jaw width (the Cornell rectangle's height).
    """

    instance_id: int
    center_px: tuple[float, float]
    angle_rad: float
    width_m: float
    depth_m: float
    category: Category
    subcategory: Subcategory
    quality: float = 1.0
    feasible: bool = True
    jaw_m: float = 0.02
    width_px: float = 0.0
    rule: str = ""
    pose_camera: Pose | None = None
    pose_base: Pose | None = None
    stamp_ns: int = 0


@dataclass(frozen=True, slots=True)
class GraspArray:
    """Grasp candidates of one frame; ``target_id`` is the object chosen (0 = none)."""

    stamp_ns: int
    grasps: tuple[Grasp, ...] = ()
    target_id: int = 0
    frame_id: str = "camera_color_optical_frame"

    def target(self) -> Grasp | None:
        """The grasp on the target object, or None."""
        for grasp in self.grasps:
            if grasp.instance_id == self.target_id:
                return grasp
        return None


# --------------------------------------------------------------------------- arm


@dataclass(frozen=True, slots=True)
class TrajectoryPoint:
    """One waypoint: joint positions (rad), velocities (rad/s), time from start (ns).

    ``gripper_width_m`` is the opening commanded at this waypoint (NaN = unchanged);
    on the wire it is the extra joint ``gripper_width`` of the trajectory.
    """

    positions_rad: tuple[float, ...]
    velocities_rad_s: tuple[float, ...] = ()
    time_from_start_ns: int = 0
    gripper_width_m: float = math.nan


@dataclass(frozen=True, slots=True)
class JointTrajectory:
    """A joint-space trajectory for ``joint_names``."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    points: tuple[TrajectoryPoint, ...] = ()
    frame_id: str = "base_link"


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """A command for the arm, as the plan stage produced it and the envelope judged it.

    Attributes:
        sequence: Per-session command counter (the arm link numbers datagrams itself).
        kind: What the arm should do.
        joint_names: Joints ``target_rad`` refers to.
        target_rad: Joint targets for ``move_joints``.
        pose_base: Tool pose target for ``move_cartesian`` (``gripper`` frame in base).
        gripper_width_m: Opening for ``gripper`` commands.
        max_velocity_rad_s: Joint speed limit the arm must respect.
        accepted: False when the safety envelope refused the command.
        reason: Why it was refused (empty when accepted).
        instance_id: The object the command is for (0 = none).
    """

    stamp_ns: int
    sequence: int
    kind: ArmCommandKind
    joint_names: tuple[str, ...] = ()
    target_rad: tuple[float, ...] = ()
    pose_base: Pose | None = None
    gripper_width_m: float = math.nan
    max_velocity_rad_s: float = 1.0
    accepted: bool = True
    reason: str = ""
    instance_id: int = 0


# --------------------------------------------------------------------------- session


@dataclass(frozen=True, slots=True)
class Event:
    """An operator or experiment event (placements, measured touch points, results).

    ``position_base_m`` is a measured position in the arm base frame (NaN when none);
    ``pixel_uv`` the pixel it refers to (NaN when none).
    """

    stamp_ns: int
    kind: EventKind
    placement_id: int = -1
    point_id: int = -1
    pixel_uv: tuple[float, float] = (math.nan, math.nan)
    position_base_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    text: str = ""


@dataclass(frozen=True, slots=True)
class TopicHealth:
    """Recorder counters of one topic: what came in, what was written, what was lost."""

    topic: str
    received: int = 0
    written: int = 0
    dropped: int = 0
    gaps: int = 0
    max_gap_ns: int = 0


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """Recorder health at ``stamp_ns``: per-topic counters and a summary level."""

    stamp_ns: int
    topics: tuple[TopicHealth, ...] = ()
    level: Literal["ok", "warn", "error"] = "ok"
    message: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class PipelineOutput:
    """Every stage's typed output for one observation.

    A stage that did not run is None and has its reason in ``status``.
    """

    stamp_ns: int
    detections: DetectionArray | None = None
    instances: InstanceImage | None = None
    refined: InstanceImage | None = None
    object_depths: ObjectDepthArray | None = None
    candidates: GraspArray | None = None
    target: Grasp | None = None
    trajectory: JointTrajectory | None = None
    commands: tuple[ArmCommand, ...] = ()
    status: tuple[tuple[str, StageStatus, str], ...] = ()
    latency_ns: tuple[tuple[str, int], ...] = ()


# --------------------------------------------------------------------------- protocols


@runtime_checkable
class Source(Protocol):
    """Yields observations in capture order; ``close`` releases the device."""

    def __iter__(self) -> Iterator[Observation]: ...

    def close(self) -> None: ...


@runtime_checkable
class Segmenter(Protocol):
    """Finds object instances in an observation (classical, learned or user model).

    ``name`` is the registered stage name; ``model_info`` returns (model name, sha256)
    pairs recorded in ``grasplog.models`` (empty for model-free segmenters).
    """

    name: str

    def segment(self, observation: Observation) -> DetectionArray: ...

    def model_info(self) -> tuple[tuple[str, str], ...]: ...


@runtime_checkable
class ArmLink(Protocol):
    """Sends arm commands and reports the arm's state."""

    def send(self, command: ArmCommand) -> bool: ...

    def state(self) -> ArmState | None: ...

    def close(self) -> None: ...
