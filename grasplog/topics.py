"""The wire catalogue: topic names, message types, schema text, encode and decode.

Every message is ROS 2 CDR produced by rosbags' generated serializers (images are a
single memcpy; nothing goes through a per-field generic serializer). The
``grasplog_msgs`` definitions ship in ``grasplog/msg/`` and are registered on a private
type store, so that sessions carry their full message definitions and any ROS 2 tool
reads them without grasplog.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any, Final

import numpy as np

from grasplog.errors import TopicError
from grasplog.types import (
    SUBCATEGORY_TO_CATEGORY,
    ArmCommand,
    ArmState,
    BoolMask,
    CameraInfo,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    Diagnostics,
    Event,
    Grasp,
    GraspArray,
    InstanceImage,
    JointTrajectory,
    ObjectDepth,
    ObjectDepthArray,
    Pose,
    TopicHealth,
    TrajectoryPoint,
    Transform,
)

__all__ = [
    "ARM_COMMAND",
    "ARM_TRAJECTORY",
    "BACKGROUND",
    "CATALOGUE",
    "COLOR_COMPRESSED",
    "COLOR_IMAGE",
    "COLOR_INFO",
    "DEPTH_IMAGE",
    "DEPTH_INFO",
    "DETECTIONS",
    "DIAGNOSTICS",
    "EVENTS",
    "FORMAT_VERSION",
    "GRASP_CANDIDATES",
    "GRASP_TARGET",
    "GRIPPER_JOINT",
    "GROUND_TRUTH_PREFIX",
    "INSTANCES",
    "JOINT_STATES",
    "OBJECT_DEPTHS",
    "PIPELINE_TOPICS",
    "PROFILE",
    "REFINED",
    "ROBOT_DESCRIPTION",
    "TF",
    "TF_STATIC",
    "TopicSpec",
    "decode",
    "decode_mask_rle",
    "encode",
    "encode_mask_rle",
    "ground_truth",
    "schema_text",
    "spec_for",
    "stamp_of",
    "typestore",
]

#: Session format version (major.minor). Readers refuse a newer major.
FORMAT_VERSION: Final = "1.0"
PROFILE: Final = "ros2"

COLOR_IMAGE: Final = "/camera/color/image_raw"
COLOR_COMPRESSED: Final = "/camera/color/image_raw/compressed"
COLOR_INFO: Final = "/camera/color/camera_info"
DEPTH_IMAGE: Final = "/camera/depth/image_rect_raw"
DEPTH_INFO: Final = "/camera/depth/camera_info"
BACKGROUND: Final = "/camera/color/background"
ROBOT_DESCRIPTION: Final = "/robot_description"
TF: Final = "/tf"
TF_STATIC: Final = "/tf_static"
JOINT_STATES: Final = "/joint_states"
DETECTIONS: Final = "/perception/detections"
INSTANCES: Final = "/perception/instances"
REFINED: Final = "/perception/refined"
OBJECT_DEPTHS: Final = "/perception/object_depths"
GRASP_CANDIDATES: Final = "/grasp/candidates"
GRASP_TARGET: Final = "/grasp/target"
ARM_COMMAND: Final = "/arm/command"
ARM_TRAJECTORY: Final = "/arm/trajectory"
EVENTS: Final = "/events"
DIAGNOSTICS: Final = "/diagnostics"
GROUND_TRUTH_PREFIX: Final = "/ground_truth"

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


# --------------------------------------------------------------------------- type store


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


def _cls(msgtype: str) -> Any:
    return typestore().types[msgtype]


def _header(stamp_ns: int, frame_id: str) -> Any:
    if stamp_ns < 0:
        msg = f"a stamp must be >= 0 ns, got {stamp_ns}; stamps count from the epoch"
        raise TopicError(msg)
    time = _cls("builtin_interfaces/msg/Time")(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return _cls("std_msgs/msg/Header")(stamp=time, frame_id=frame_id)


def stamp_of(header: Any) -> int:
    """Header stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pose_msg(pose: Pose | None) -> Any:
    point = _cls("geometry_msgs/msg/Point")
    quat = _cls("geometry_msgs/msg/Quaternion")
    if pose is None:
        return _cls("geometry_msgs/msg/Pose")(position=point(x=0.0, y=0.0, z=0.0), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0))
    x, y, z = pose.position_m
    qx, qy, qz, qw = pose.orientation_xyzw
    return _cls("geometry_msgs/msg/Pose")(position=point(x=x, y=y, z=z), orientation=quat(x=qx, y=qy, z=qz, w=qw))


def _pose_from(msg: Any, frame_id: str) -> Pose:
    p, q = msg.position, msg.orientation
    return Pose(
        position_m=(float(p.x), float(p.y), float(p.z)),
        orientation_xyzw=(float(q.x), float(q.y), float(q.z), float(q.w)),
        frame_id=frame_id,
    )


def _f64(values: Sequence[float]) -> np.ndarray[Any, np.dtype[np.float64]]:
    return np.asarray(values, dtype=np.float64).reshape(-1)


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


# --------------------------------------------------------------------------- masks


def encode_mask_rle(mask: BoolMask) -> np.ndarray[Any, np.dtype[np.uint32]]:
    """Run lengths of a boolean mask over its row-major pixels, background first."""
    flat = np.ascontiguousarray(mask, dtype=np.bool_).reshape(-1)
    if flat.size == 0:
        return np.zeros(0, dtype=np.uint32)
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], change, [flat.size]))
    runs = np.diff(bounds).astype(np.uint32)
    if flat[0]:
        runs = np.concatenate((np.zeros(1, dtype=np.uint32), runs))
    return runs


def decode_mask_rle(runs: Sequence[int] | np.ndarray[Any, Any], *, width: int, height: int) -> BoolMask:
    """Inverse of :func:`encode_mask_rle` for a ``width``×``height`` frame."""
    counts = np.asarray(runs, dtype=np.int64)
    total = int(counts.sum())
    if total != width * height:
        msg = f"a mask RLE must cover {width}x{height} = {width * height} pixels, its runs sum to {total}; the message is corrupt or its width/height are wrong"
        raise TopicError(msg)
    values = (np.arange(counts.size) % 2).astype(np.bool_)
    return np.repeat(values, counts).reshape(height, width)


# --------------------------------------------------------------------------- encoders


def _enc_color(img: ColorImage, *, compressed_format: str = "", jpeg_quality: int = 90) -> Any:
    if img.pixels.ndim != 3 or img.pixels.shape[2] != 3 or img.pixels.dtype != np.uint8:
        msg = f"a colour image must be HxWx3 uint8, got shape {img.pixels.shape} dtype {img.pixels.dtype}; convert it with np.asarray(img, np.uint8)"
        raise TopicError(msg)
    if compressed_format:
        import cv2

        bgr = img.pixels[:, :, ::-1] if img.encoding == "rgb8" else img.pixels
        params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if compressed_format == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        ok, buf = cv2.imencode(".jpg" if compressed_format == "jpeg" else ".png", np.ascontiguousarray(bgr), params)
        if not ok:
            msg = f"OpenCV could not encode a {img.width}x{img.height} frame as {compressed_format}"
            raise TopicError(msg)
        return _cls("sensor_msgs/msg/CompressedImage")(header=_header(img.stamp_ns, img.frame_id), format=compressed_format, data=buf.reshape(-1))
    data = np.ascontiguousarray(img.pixels).reshape(-1)
    return _cls("sensor_msgs/msg/Image")(
        header=_header(img.stamp_ns, img.frame_id),
        height=img.height,
        width=img.width,
        encoding=img.encoding,
        is_bigendian=0,
        step=img.width * 3,
        data=data,
    )


def _dec_color(msg: Any) -> ColorImage:
    if hasattr(msg, "format"):
        import cv2

        buf = np.asarray(msg.data, dtype=np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            err = f"a CompressedImage of format {msg.format!r} ({buf.size} bytes) did not decode; the payload is corrupt"
            raise TopicError(err)
        return ColorImage(stamp_ns=stamp_of(msg.header), pixels=np.ascontiguousarray(bgr[:, :, ::-1]), encoding="rgb8", frame_id=msg.header.frame_id)
    if msg.encoding not in ("rgb8", "bgr8"):
        err = f"a colour image must be rgb8 or bgr8, got {msg.encoding!r}; record colour as rgb8"
        raise TopicError(err)
    pixels = _image_array(msg, np.uint8, 3)
    return ColorImage(stamp_ns=stamp_of(msg.header), pixels=pixels, encoding=msg.encoding, frame_id=msg.header.frame_id)


def _image_array(msg: Any, dtype: Any, channels: int) -> Any:
    itemsize = np.dtype(dtype).itemsize
    row = msg.width * channels * itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size != msg.step * msg.height:
        err = f"an image of {msg.width}x{msg.height} {msg.encoding} needs step >= {row} and {msg.step * msg.height} bytes, got step {msg.step} and {data.size} bytes"
        raise TopicError(err)
    rows = data.reshape(msg.height, msg.step)[:, :row]
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    return arr.reshape(shape).astype(dtype, copy=False)


def _enc_depth(img: DepthImage) -> Any:
    raw = img.raw
    if raw.ndim != 2:
        msg = f"a depth image must be HxW, got shape {raw.shape}"
        raise TopicError(msg)
    if raw.dtype == np.uint16 and math.isclose(img.depth_scale_m, 0.001):
        encoding, data = "16UC1", np.ascontiguousarray(raw)
    elif raw.dtype == np.uint16:
        # REP 118: 16UC1 is always millimetres; finer native units go as 32FC1 metres.
        encoding, data = "32FC1", np.ascontiguousarray(img.depth_m(), dtype=np.float32)
    elif raw.dtype == np.float32:
        encoding, data = "32FC1", np.ascontiguousarray(raw)
    else:
        msg = f"depth must be uint16 (units of depth_scale_m) or float32 metres, got {raw.dtype}"
        raise TopicError(msg)
    return _cls("sensor_msgs/msg/Image")(
        header=_header(img.stamp_ns, img.frame_id),
        height=img.height,
        width=img.width,
        encoding=encoding,
        is_bigendian=0,
        step=img.width * data.itemsize,
        data=data.reshape(-1).view(np.uint8),
    )


def _dec_depth(msg: Any) -> DepthImage:
    stamp = stamp_of(msg.header)
    if msg.encoding in ("16UC1", "mono16"):
        return DepthImage(stamp_ns=stamp, raw=_image_array(msg, np.uint16, 1), depth_scale_m=0.001, frame_id=msg.header.frame_id)
    if msg.encoding == "32FC1":
        return DepthImage(stamp_ns=stamp, raw=_image_array(msg, np.float32, 1), depth_scale_m=1.0, frame_id=msg.header.frame_id)
    err = f"a depth image must be 16UC1 (mm) or 32FC1 (m) per REP 118, got {msg.encoding!r}"
    raise TopicError(err)


def _enc_instances(img: InstanceImage) -> Any:
    ids = np.ascontiguousarray(img.ids, dtype=np.uint16)
    return _cls("sensor_msgs/msg/Image")(
        header=_header(img.stamp_ns, img.frame_id),
        height=int(ids.shape[0]),
        width=int(ids.shape[1]),
        encoding="mono16",
        is_bigendian=0,
        step=int(ids.shape[1]) * 2,
        data=ids.reshape(-1).view(np.uint8),
    )


def _dec_instances(msg: Any) -> InstanceImage:
    if msg.encoding != "mono16":
        err = f"an instance image must be mono16, got {msg.encoding!r}"
        raise TopicError(err)
    return InstanceImage(stamp_ns=stamp_of(msg.header), ids=_image_array(msg, np.uint16, 1), frame_id=msg.header.frame_id)


def _enc_camera_info(info: CameraInfo) -> Any:
    k = info.intrinsics
    mat = k.K()
    proj = np.zeros((3, 4))
    proj[:, :3] = mat
    roi = _cls("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _cls("sensor_msgs/msg/CameraInfo")(
        header=_header(info.stamp_ns, k.frame_id),
        height=k.height,
        width=k.width,
        distortion_model=k.distortion_model,
        d=_f64(k.distortion),
        k=mat.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=proj.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _dec_camera_info(msg: Any) -> CameraInfo:
    k = np.asarray(msg.k, dtype=np.float64)
    intr = CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(k[0]),
        fy=float(k[4]),
        cx=float(k[2]),
        cy=float(k[5]),
        distortion=_floats(msg.d),
        distortion_model=str(msg.distortion_model),
        frame_id=str(msg.header.frame_id),
    )
    return CameraInfo(stamp_ns=stamp_of(msg.header), intrinsics=intr)


def _enc_string(text: str) -> Any:
    return _cls("std_msgs/msg/String")(data=text)


def _dec_string(msg: Any) -> str:
    return str(msg.data)


def _quat_from_matrix(m: np.ndarray[Any, Any]) -> tuple[float, float, float, float]:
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
    return float(x), float(y), float(z), float(w)


def _matrix_from(translation: Any, rotation: Any) -> np.ndarray[Any, np.dtype[np.float64]]:
    x, y, z, w = float(rotation.x), float(rotation.y), float(rotation.z), float(rotation.w)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = [float(translation.x), float(translation.y), float(translation.z)]
    return m


def _enc_tf(transforms: Sequence[Transform]) -> Any:
    out = []
    for t in transforms:
        m = np.asarray(t.matrix, dtype=np.float64)
        qx, qy, qz, qw = _quat_from_matrix(m)
        vec = _cls("geometry_msgs/msg/Vector3")(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3]))
        quat = _cls("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw)
        tfm = _cls("geometry_msgs/msg/Transform")(translation=vec, rotation=quat)
        out.append(_cls("geometry_msgs/msg/TransformStamped")(header=_header(t.stamp_ns, t.parent_frame), child_frame_id=t.child_frame, transform=tfm))
    return _cls("tf2_msgs/msg/TFMessage")(transforms=out)


def _dec_tf(msg: Any) -> tuple[Transform, ...]:
    return tuple(
        Transform(
            stamp_ns=stamp_of(t.header),
            parent_frame=str(t.header.frame_id),
            child_frame=str(t.child_frame_id),
            matrix=_matrix_from(t.transform.translation, t.transform.rotation),
        )
        for t in msg.transforms
    )


def _enc_joint_state(state: ArmState) -> Any:
    n = len(state.joint_names)
    if len(state.position_rad) != n or len(state.velocity_rad_s) not in (0, n) or len(state.effort) not in (0, n):
        msg = f"an ArmState needs one position (and optionally one velocity/effort) per joint: {n} names, {len(state.position_rad)} positions, {len(state.velocity_rad_s)} velocities, {len(state.effort)} efforts"
        raise TopicError(msg)
    names = [*state.joint_names, GRIPPER_JOINT]
    vel = [*state.velocity_rad_s, 0.0] if state.velocity_rad_s else []
    eff = [*state.effort, 0.0] if state.effort else []
    return _cls("sensor_msgs/msg/JointState")(
        header=_header(state.stamp_ns, ""),
        name=names,
        position=_f64([*state.position_rad, state.gripper_width_m]),
        velocity=_f64(vel),
        effort=_f64(eff),
    )


def _dec_joint_state(msg: Any) -> ArmState:
    names = list(msg.name)
    pos, vel, eff = list(msg.position), list(msg.velocity), list(msg.effort)
    gripper = 0.0
    if GRIPPER_JOINT in names:
        i = names.index(GRIPPER_JOINT)
        gripper = float(pos[i])
        names.pop(i)
        pos.pop(i)
        if vel:
            vel.pop(i)
        if eff:
            eff.pop(i)
    return ArmState(
        stamp_ns=stamp_of(msg.header),
        joint_names=tuple(str(n) for n in names),
        position_rad=_floats(pos),
        velocity_rad_s=_floats(vel),
        effort=_floats(eff),
        gripper_width_m=gripper,
    )


def _enc_detection(d: Detection) -> Any:
    x0, y0, x1, y1 = d.bbox_px
    return _cls("grasplog_msgs/msg/Detection")(
        instance_id=d.instance_id,
        x0=x0,
        y0=y0,
        x1=x1,
        y1=y1,
        category=d.category,
        subcategory=d.subcategory,
        class_name=d.class_name,
        score=np.float32(d.score),
        mask_rle=encode_mask_rle(d.mask),
    )


def _enc_detections(arr: DetectionArray) -> Any:
    for d in arr.detections:
        if d.mask.shape != (arr.height, arr.width):
            msg = f"detection {d.instance_id}'s mask is {d.mask.shape[1]}x{d.mask.shape[0]}, the frame is {arr.width}x{arr.height}; masks must be full-frame"
            raise TopicError(msg)
    return _cls("grasplog_msgs/msg/DetectionArray")(
        header=_header(arr.stamp_ns, arr.frame_id),
        width=arr.width,
        height=arr.height,
        detections=[_enc_detection(d) for d in arr.detections],
    )


def _dec_detections(msg: Any) -> DetectionArray:
    dets = []
    for d in msg.detections:
        if d.subcategory not in SUBCATEGORY_TO_CATEGORY:
            err = f"unknown subcategory {d.subcategory!r} in detection {d.instance_id}; expected one of {sorted(SUBCATEGORY_TO_CATEGORY)}"
            raise TopicError(err)
        dets.append(
            Detection(
                instance_id=int(d.instance_id),
                bbox_px=(int(d.x0), int(d.y0), int(d.x1), int(d.y1)),
                category=d.category,
                subcategory=d.subcategory,
                score=float(d.score),
                mask=decode_mask_rle(d.mask_rle, width=int(msg.width), height=int(msg.height)),
                class_name=str(d.class_name),
            )
        )
    return DetectionArray(
        stamp_ns=stamp_of(msg.header),
        width=int(msg.width),
        height=int(msg.height),
        detections=tuple(dets),
        frame_id=str(msg.header.frame_id),
    )


def _enc_object_depths(arr: ObjectDepthArray) -> Any:
    cls = _cls("grasplog_msgs/msg/ObjectDepth")
    objs = [
        cls(
            instance_id=o.instance_id,
            method_names=[name for name, _ in o.methods],
            method_depths_m=_f64([v for _, v in o.methods]),
            chosen_method=o.chosen_method,
            depth_m=o.depth_m,
            valid_fraction=o.valid_fraction,
            true_depth_m=o.true_depth_m,
        )
        for o in arr.objects
    ]
    return _cls("grasplog_msgs/msg/ObjectDepthArray")(header=_header(arr.stamp_ns, arr.frame_id), objects=objs, target_id=arr.target_id)


def _dec_object_depths(msg: Any) -> ObjectDepthArray:
    objs = tuple(
        ObjectDepth(
            instance_id=int(o.instance_id),
            methods=tuple(zip((str(n) for n in o.method_names), _floats(o.method_depths_m), strict=True)),
            chosen_method=str(o.chosen_method),
            depth_m=float(o.depth_m),
            valid_fraction=float(o.valid_fraction),
            true_depth_m=float(o.true_depth_m),
        )
        for o in msg.objects
    )
    return ObjectDepthArray(stamp_ns=stamp_of(msg.header), objects=objs, target_id=int(msg.target_id), frame_id=str(msg.header.frame_id))


def _enc_grasp(g: Grasp, frame_id: str = "camera_color_optical_frame") -> Any:
    return _cls("grasplog_msgs/msg/Grasp")(
        header=_header(g.stamp_ns, frame_id),
        instance_id=g.instance_id,
        center_u=float(g.center_px[0]),
        center_v=float(g.center_px[1]),
        angle_rad=float(g.angle_rad),
        width_m=float(g.width_m),
        width_px=float(g.width_px),
        jaw_m=float(g.jaw_m),
        depth_m=float(g.depth_m),
        category=g.category,
        subcategory=g.subcategory,
        rule=g.rule,
        quality=float(g.quality),
        feasible=bool(g.feasible),
        has_pose_camera=g.pose_camera is not None,
        pose_camera=_pose_msg(g.pose_camera),
        has_pose_base=g.pose_base is not None,
        pose_base=_pose_msg(g.pose_base),
    )


def _dec_grasp(msg: Any) -> Grasp:
    if msg.subcategory not in SUBCATEGORY_TO_CATEGORY:
        err = f"unknown subcategory {msg.subcategory!r} in grasp on object {msg.instance_id}"
        raise TopicError(err)
    return Grasp(
        instance_id=int(msg.instance_id),
        center_px=(float(msg.center_u), float(msg.center_v)),
        angle_rad=float(msg.angle_rad),
        width_m=float(msg.width_m),
        depth_m=float(msg.depth_m),
        category=msg.category,
        subcategory=msg.subcategory,
        quality=float(msg.quality),
        feasible=bool(msg.feasible),
        jaw_m=float(msg.jaw_m),
        width_px=float(msg.width_px),
        rule=str(msg.rule),
        pose_camera=_pose_from(msg.pose_camera, str(msg.header.frame_id)) if msg.has_pose_camera else None,
        pose_base=_pose_from(msg.pose_base, "base_link") if msg.has_pose_base else None,
        stamp_ns=stamp_of(msg.header),
    )


def _enc_grasps(arr: GraspArray) -> Any:
    return _cls("grasplog_msgs/msg/GraspArray")(
        header=_header(arr.stamp_ns, arr.frame_id),
        grasps=[_enc_grasp(g, arr.frame_id) for g in arr.grasps],
        target_id=arr.target_id,
    )


def _dec_grasps(msg: Any) -> GraspArray:
    return GraspArray(
        stamp_ns=stamp_of(msg.header),
        grasps=tuple(_dec_grasp(g) for g in msg.grasps),
        target_id=int(msg.target_id),
        frame_id=str(msg.header.frame_id),
    )


def _enc_arm_command(c: ArmCommand) -> Any:
    return _cls("grasplog_msgs/msg/ArmCommand")(
        header=_header(c.stamp_ns, "base_link"),
        sequence=c.sequence,
        kind=c.kind,
        joint_names=list(c.joint_names),
        target_rad=_f64(c.target_rad),
        has_pose=c.pose_base is not None,
        pose_base=_pose_msg(c.pose_base),
        gripper_width_m=float(c.gripper_width_m),
        max_velocity_rad_s=float(c.max_velocity_rad_s),
        accepted=bool(c.accepted),
        reason=c.reason,
        instance_id=c.instance_id,
    )


def _dec_arm_command(msg: Any) -> ArmCommand:
    return ArmCommand(
        stamp_ns=stamp_of(msg.header),
        sequence=int(msg.sequence),
        kind=msg.kind,
        joint_names=tuple(str(n) for n in msg.joint_names),
        target_rad=_floats(msg.target_rad),
        pose_base=_pose_from(msg.pose_base, "base_link") if msg.has_pose else None,
        gripper_width_m=float(msg.gripper_width_m),
        max_velocity_rad_s=float(msg.max_velocity_rad_s),
        accepted=bool(msg.accepted),
        reason=str(msg.reason),
        instance_id=int(msg.instance_id),
    )


def _enc_trajectory(t: JointTrajectory) -> Any:
    point_cls = _cls("trajectory_msgs/msg/JointTrajectoryPoint")
    dur = _cls("builtin_interfaces/msg/Duration")
    points = []
    for p in t.points:
        if len(p.positions_rad) != len(t.joint_names):
            msg = f"a trajectory point needs {len(t.joint_names)} positions, got {len(p.positions_rad)}"
            raise TopicError(msg)
        vel = [*p.velocities_rad_s, 0.0] if p.velocities_rad_s else []
        points.append(
            point_cls(
                positions=_f64([*p.positions_rad, p.gripper_width_m]),
                velocities=_f64(vel),
                accelerations=_f64([]),
                effort=_f64([]),
                time_from_start=dur(sec=p.time_from_start_ns // 1_000_000_000, nanosec=p.time_from_start_ns % 1_000_000_000),
            )
        )
    return _cls("trajectory_msgs/msg/JointTrajectory")(
        header=_header(t.stamp_ns, t.frame_id), joint_names=[*t.joint_names, GRIPPER_JOINT], points=points
    )


def _dec_trajectory(msg: Any) -> JointTrajectory:
    names = [str(n) for n in msg.joint_names]
    has_gripper = bool(names) and names[-1] == GRIPPER_JOINT
    n = len(names) - 1 if has_gripper else len(names)
    points = []
    for p in msg.points:
        pos = _floats(p.positions)
        vel = _floats(p.velocities)
        points.append(
            TrajectoryPoint(
                positions_rad=pos[:n],
                velocities_rad_s=vel[:n],
                time_from_start_ns=int(p.time_from_start.sec) * 1_000_000_000 + int(p.time_from_start.nanosec),
                gripper_width_m=pos[n] if has_gripper else math.nan,
            )
        )
    return JointTrajectory(stamp_ns=stamp_of(msg.header), joint_names=tuple(names[:n]), points=tuple(points), frame_id=str(msg.header.frame_id))


def _enc_event(e: Event) -> Any:
    return _cls("grasplog_msgs/msg/Event")(
        header=_header(e.stamp_ns, "base_link"),
        kind=e.kind,
        placement_id=e.placement_id,
        point_id=e.point_id,
        pixel_uv=_f64(e.pixel_uv),
        position_base_m=_f64(e.position_base_m),
        text=e.text,
    )


def _dec_event(msg: Any) -> Event:
    uv = _floats(msg.pixel_uv)
    pos = _floats(msg.position_base_m)
    return Event(
        stamp_ns=stamp_of(msg.header),
        kind=msg.kind,
        placement_id=int(msg.placement_id),
        point_id=int(msg.point_id),
        pixel_uv=(uv[0], uv[1]),
        position_base_m=(pos[0], pos[1], pos[2]),
        text=str(msg.text),
    )


_LEVELS: Final = {"ok": 0, "warn": 1, "error": 2}
_HEALTH_KEYS: Final = ("received", "written", "dropped", "gaps", "max_gap_ns")


def _enc_diagnostics(d: Diagnostics) -> Any:
    status_cls = _cls("diagnostic_msgs/msg/DiagnosticStatus")
    kv = _cls("diagnostic_msgs/msg/KeyValue")
    statuses = [status_cls(level=_LEVELS[d.level], name="grasplog/recorder", message=d.message, hardware_id="", values=[])]
    for t in d.topics:
        level = 1 if t.dropped else 0
        values = [kv(key=k, value=str(getattr(t, k))) for k in _HEALTH_KEYS]
        statuses.append(status_cls(level=level, name=t.topic, message="dropping" if t.dropped else "ok", hardware_id="", values=values))
    return _cls("diagnostic_msgs/msg/DiagnosticArray")(header=_header(d.stamp_ns, ""), status=statuses)


def _dec_diagnostics(msg: Any) -> Diagnostics:
    level_names = {v: k for k, v in _LEVELS.items()}
    summary_level = "ok"
    summary_msg = ""
    topics = []
    for s in msg.status:
        raw_level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
        if s.name == "grasplog/recorder":
            summary_level = level_names.get(int(raw_level), "error")
            summary_msg = str(s.message)
            continue
        values = {str(v.key): str(v.value) for v in s.values}
        topics.append(TopicHealth(topic=str(s.name), **{k: int(values.get(k, "0")) for k in _HEALTH_KEYS}))
    return Diagnostics(stamp_ns=stamp_of(msg.header), topics=tuple(topics), level=summary_level, message=summary_msg)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- catalogue


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """How one topic travels: its ROS 2 type, the pipeline stage behind it, codecs."""

    name: str
    msgtype: str
    stage: str
    encoder: Callable[[Any], Any]
    decoder: Callable[[Any], Any]
    #: True for topics the live pipeline consumes (recorded losslessly by default).
    is_input: bool = False


def _spec(name: str, msgtype: str, stage: str, enc: Callable[[Any], Any], dec: Callable[[Any], Any], *, is_input: bool = False) -> TopicSpec:
    return TopicSpec(name=name, msgtype=msgtype, stage=stage, encoder=enc, decoder=dec, is_input=is_input)


CATALOGUE: Final[dict[str, TopicSpec]] = {
    s.name: s
    for s in (
        _spec(COLOR_IMAGE, "sensor_msgs/msg/Image", "source", _enc_color, _dec_color, is_input=True),
        _spec(
            COLOR_COMPRESSED,
            "sensor_msgs/msg/CompressedImage",
            "source",
            functools.partial(_enc_color, compressed_format="jpeg"),
            _dec_color,
            is_input=True,
        ),
        _spec(BACKGROUND, "sensor_msgs/msg/Image", "source", _enc_color, _dec_color, is_input=True),
        _spec(COLOR_INFO, "sensor_msgs/msg/CameraInfo", "source", _enc_camera_info, _dec_camera_info, is_input=True),
        _spec(DEPTH_INFO, "sensor_msgs/msg/CameraInfo", "source", _enc_camera_info, _dec_camera_info, is_input=True),
        _spec(DEPTH_IMAGE, "sensor_msgs/msg/Image", "source", _enc_depth, _dec_depth, is_input=True),
        _spec(ROBOT_DESCRIPTION, "std_msgs/msg/String", "session", _enc_string, _dec_string),
        _spec(TF, "tf2_msgs/msg/TFMessage", "arm", _enc_tf, _dec_tf, is_input=True),
        _spec(TF_STATIC, "tf2_msgs/msg/TFMessage", "calibration", _enc_tf, _dec_tf, is_input=True),
        _spec(JOINT_STATES, "sensor_msgs/msg/JointState", "arm", _enc_joint_state, _dec_joint_state, is_input=True),
        _spec(DETECTIONS, "grasplog_msgs/msg/DetectionArray", "classify", _enc_detections, _dec_detections),
        _spec(INSTANCES, "sensor_msgs/msg/Image", "segment", _enc_instances, _dec_instances),
        _spec(REFINED, "sensor_msgs/msg/Image", "refine", _enc_instances, _dec_instances),
        _spec(OBJECT_DEPTHS, "grasplog_msgs/msg/ObjectDepthArray", "depth", _enc_object_depths, _dec_object_depths),
        _spec(GRASP_CANDIDATES, "grasplog_msgs/msg/GraspArray", "grasp", _enc_grasps, _dec_grasps),
        _spec(GRASP_TARGET, "grasplog_msgs/msg/Grasp", "locate", _enc_grasp, _dec_grasp),
        _spec(ARM_COMMAND, "grasplog_msgs/msg/ArmCommand", "plan", _enc_arm_command, _dec_arm_command),
        _spec(ARM_TRAJECTORY, "trajectory_msgs/msg/JointTrajectory", "plan", _enc_trajectory, _dec_trajectory),
        _spec(EVENTS, "grasplog_msgs/msg/Event", "operator", _enc_event, _dec_event, is_input=True),
        _spec(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", "recorder", _enc_diagnostics, _dec_diagnostics),
    )
}

#: Topics the pipeline writes, in stage order (upstream first).
PIPELINE_TOPICS: Final = (INSTANCES, DETECTIONS, REFINED, OBJECT_DEPTHS, GRASP_CANDIDATES, GRASP_TARGET, ARM_TRAJECTORY, ARM_COMMAND)


def ground_truth(topic: str) -> str:
    """The ground-truth topic scoring ``topic`` (``/perception/detections`` → ``/ground_truth/perception/detections``)."""
    return GROUND_TRUTH_PREFIX + topic


def spec_for(topic: str) -> TopicSpec:
    """The spec of a catalogue topic or of a ``/ground_truth/...`` mirror of one."""
    spec = CATALOGUE.get(topic)
    if spec is not None:
        return spec
    if topic.startswith(GROUND_TRUTH_PREFIX + "/"):
        base = CATALOGUE.get(topic[len(GROUND_TRUTH_PREFIX) :])
        if base is not None:
            return TopicSpec(name=topic, msgtype=base.msgtype, stage="ground_truth", encoder=base.encoder, decoder=base.decoder)
    msg = f"unknown topic {topic!r}; grasplog topics are {sorted(CATALOGUE)} and their /ground_truth mirrors"
    raise TopicError(msg)


def encode(topic: str, value: Any) -> memoryview:
    """Serialize ``value`` (a grasplog type) to ROS 2 CDR for ``topic``."""
    spec = spec_for(topic)
    try:
        msg = spec.encoder(value)
        return typestore().serialize_cdr(msg, spec.msgtype)  # type: ignore[no-any-return]
    except TopicError:
        raise
    except (AttributeError, TypeError, ValueError, OverflowError, KeyError) as err:
        text = f"cannot encode a {type(value).__name__} for {topic} ({spec.msgtype}): {err}"
        raise TopicError(text) from err


def decode(topic: str, data: bytes | memoryview, *, msgtype: str | None = None) -> Any:
    """Deserialize CDR ``data`` of ``topic`` into its grasplog type.

    ``msgtype`` is the type recorded in the file; a mismatch with the catalogue is an
    error (a foreign ``sensor_msgs/msg/Image`` on a grasplog topic decodes fine).
    """
    spec = spec_for(topic)
    if msgtype is not None and msgtype != spec.msgtype:
        text = f"{topic} should carry {spec.msgtype}, the file says {msgtype}; it was not written by grasplog or by a compatible tool"
        raise TopicError(text)
    try:
        msg = typestore().deserialize_cdr(bytes(data) if isinstance(data, memoryview) else data, spec.msgtype)
        return spec.decoder(msg)
    except TopicError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags raises many types on corrupt CDR
        text = f"corrupt {spec.msgtype} message on {topic} ({len(data)} bytes): {type(err).__name__}: {err}"
        raise TopicError(text) from err
