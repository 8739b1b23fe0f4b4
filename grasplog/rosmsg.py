"""ROS 2 message plumbing: the type store with ``grasplog_msgs``, schema text, headers.

rosbags' generated serializers produce the CDR (an image is one memcpy); the
``grasplog_msgs`` definitions ship in ``grasplog/msg/`` and are registered on a private
type store so that sessions embed their full message definitions.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from importlib import resources
from typing import Any, Final

import numpy as np

from grasplog.errors import TopicError
from grasplog.types import Pose

__all__ = [
    "GRIPPER_JOINT",
    "f64",
    "floats",
    "header",
    "matrix_from",
    "msg_class",
    "pose_from",
    "pose_msg",
    "quat_from_matrix",
    "schema_text",
    "stamp_of",
    "typestore",
]

#: Name of the extra joint carrying the gripper opening (m) in JointState and
#: JointTrajectory messages.
GRIPPER_JOINT: Final = "gripper_width"

_MSG_PACKAGE: Final = "grasplog_msgs"
_MSG_NAMES: Final = (
    "Detection",
    "DetectionArray",
    "ObjectDepth",
    "ObjectDepthArray",
    "Grasp",
    "GraspArray",
    "ArmCommand",
    "Event",
)


@functools.cache
def typestore() -> Any:
    """The ROS 2 type store with ``grasplog_msgs`` registered (built once)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    add: dict[str, Any] = {}
    folder = resources.files("grasplog") / "msg"
    for name in _MSG_NAMES:
        text = (folder / f"{name}.msg").read_text(encoding="utf-8")
        add.update(get_types_from_msg(text, f"{_MSG_PACKAGE}/msg/{name}"))
    store.register(add)
    return store


@functools.cache
def schema_text(msgtype: str) -> str:
    """The ``ros2msg`` schema text of ``msgtype`` with its dependencies appended."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def msg_class(msgtype: str) -> Any:
    return typestore().types[msgtype]


def header(stamp_ns: int, frame_id: str) -> Any:
    if stamp_ns < 0:
        msg = f"a stamp must be >= 0 ns, got {stamp_ns}; stamps count from the epoch"
        raise TopicError(msg)
    time = msg_class("builtin_interfaces/msg/Time")(
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    return msg_class("std_msgs/msg/Header")(stamp=time, frame_id=frame_id)


def stamp_of(header: Any) -> int:
    """Header stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def pose_msg(pose: Pose | None) -> Any:
    point = msg_class("geometry_msgs/msg/Point")
    quat = msg_class("geometry_msgs/msg/Quaternion")
    if pose is None:
        return msg_class("geometry_msgs/msg/Pose")(
            position=point(x=0.0, y=0.0, z=0.0), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0)
        )
    x, y, z = pose.position_m
    qx, qy, qz, qw = pose.orientation_xyzw
    return msg_class("geometry_msgs/msg/Pose")(
        position=point(x=x, y=y, z=z), orientation=quat(x=qx, y=qy, z=qz, w=qw)
    )


def pose_from(msg: Any, frame_id: str) -> Pose:
    p, q = msg.position, msg.orientation
    return Pose(
        position_m=(float(p.x), float(p.y), float(p.z)),
        orientation_xyzw=(float(q.x), float(q.y), float(q.z), float(q.w)),
        frame_id=frame_id,
    )


def f64(values: Sequence[float]) -> np.ndarray[Any, np.dtype[np.float64]]:
    return np.asarray(values, dtype=np.float64).reshape(-1)


def floats(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def quat_from_matrix(m: Any) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation (3×3, or the top-left of a 4×4), w ≥ 0."""
    m = np.asarray(m, dtype=np.float64)
    r = m[:3, :3]
    tr = float(r[0, 0] + r[1, 1] + r[2, 2])
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w], dtype=np.float64)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def matrix_from(translation: Any, rotation: Any) -> np.ndarray[Any, np.dtype[np.float64]]:
    x, y, z, w = float(rotation.x), float(rotation.y), float(rotation.z), float(rotation.w)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = [float(translation.x), float(translation.y), float(translation.z)]
    return m
