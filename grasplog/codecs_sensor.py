"""Codecs of the sensor and arm topics: images, camera info, TF, joint states, health.

Each ``enc_*`` builds a rosbags message object from a grasplog value, each ``dec_*``
turns a deserialized message back into the grasplog value, exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final, Literal

import numpy as np

from grasplog.errors import TopicError
from grasplog.rosmsg import (
    GRIPPER_JOINT,
    f64,
    floats,
    header,
    matrix_from,
    msg_class,
    quat_from_matrix,
    stamp_of,
)
from grasplog.types import (
    ArmState,
    BoolMask,
    CameraInfo,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Diagnostics,
    InstanceImage,
    TopicHealth,
    Transform,
)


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


def enc_color(img: ColorImage, *, compressed_format: str = "", jpeg_quality: int = 90) -> Any:
    if img.pixels.ndim != 3 or img.pixels.shape[2] != 3 or img.pixels.dtype != np.uint8:
        msg = f"a colour image must be HxWx3 uint8, got shape {img.pixels.shape} dtype {img.pixels.dtype}; convert it with np.asarray(img, np.uint8)"
        raise TopicError(msg)
    if compressed_format:
        import cv2

        bgr = img.pixels[:, :, ::-1] if img.encoding == "rgb8" else img.pixels
        params = (
            [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
            if compressed_format == "jpeg"
            else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        )
        ok, buf = cv2.imencode(
            ".jpg" if compressed_format == "jpeg" else ".png", np.ascontiguousarray(bgr), params
        )
        if not ok:
            msg = f"OpenCV could not encode a {img.width}x{img.height} frame as {compressed_format}"
            raise TopicError(msg)
        return msg_class("sensor_msgs/msg/CompressedImage")(
            header=header(img.stamp_ns, img.frame_id), format=compressed_format, data=buf.reshape(-1)
        )
    data = np.ascontiguousarray(img.pixels).reshape(-1)
    return msg_class("sensor_msgs/msg/Image")(
        header=header(img.stamp_ns, img.frame_id),
        height=img.height,
        width=img.width,
        encoding=img.encoding,
        is_bigendian=0,
        step=img.width * 3,
        data=data,
    )


def dec_color(msg: Any) -> ColorImage:
    if hasattr(msg, "format"):
        import cv2

        buf = np.asarray(msg.data, dtype=np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            err = f"a CompressedImage of format {msg.format!r} ({buf.size} bytes) did not decode; the payload is corrupt"
            raise TopicError(err)
        return ColorImage(
            stamp_ns=stamp_of(msg.header),
            pixels=np.ascontiguousarray(bgr[:, :, ::-1]),
            encoding="rgb8",
            frame_id=msg.header.frame_id,
        )
    if msg.encoding not in ("rgb8", "bgr8"):
        err = f"a colour image must be rgb8 or bgr8, got {msg.encoding!r}; record colour as rgb8"
        raise TopicError(err)
    pixels = image_array(msg, np.uint8, 3)
    return ColorImage(
        stamp_ns=stamp_of(msg.header), pixels=pixels, encoding=msg.encoding, frame_id=msg.header.frame_id
    )


def image_array(msg: Any, dtype: Any, channels: int) -> Any:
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


def enc_depth(img: DepthImage) -> Any:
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
    return msg_class("sensor_msgs/msg/Image")(
        header=header(img.stamp_ns, img.frame_id),
        height=img.height,
        width=img.width,
        encoding=encoding,
        is_bigendian=0,
        step=img.width * data.itemsize,
        data=data.reshape(-1).view(np.uint8),
    )


def dec_depth(msg: Any) -> DepthImage:
    stamp = stamp_of(msg.header)
    if msg.encoding in ("16UC1", "mono16"):
        return DepthImage(
            stamp_ns=stamp,
            raw=image_array(msg, np.uint16, 1),
            depth_scale_m=0.001,
            frame_id=msg.header.frame_id,
        )
    if msg.encoding == "32FC1":
        return DepthImage(
            stamp_ns=stamp,
            raw=image_array(msg, np.float32, 1),
            depth_scale_m=1.0,
            frame_id=msg.header.frame_id,
        )
    err = f"a depth image must be 16UC1 (mm) or 32FC1 (m) per REP 118, got {msg.encoding!r}"
    raise TopicError(err)


def enc_instances(img: InstanceImage) -> Any:
    ids = np.ascontiguousarray(img.ids, dtype=np.uint16)
    return msg_class("sensor_msgs/msg/Image")(
        header=header(img.stamp_ns, img.frame_id),
        height=int(ids.shape[0]),
        width=int(ids.shape[1]),
        encoding="mono16",
        is_bigendian=0,
        step=int(ids.shape[1]) * 2,
        data=ids.reshape(-1).view(np.uint8),
    )


def dec_instances(msg: Any) -> InstanceImage:
    if msg.encoding != "mono16":
        err = f"an instance image must be mono16, got {msg.encoding!r}"
        raise TopicError(err)
    return InstanceImage(
        stamp_ns=stamp_of(msg.header), ids=image_array(msg, np.uint16, 1), frame_id=msg.header.frame_id
    )


def enc_camera_info(info: CameraInfo) -> Any:
    k = info.intrinsics
    mat = k.K()
    proj = np.zeros((3, 4))
    proj[:, :3] = mat
    roi = msg_class("sensor_msgs/msg/RegionOfInterest")(
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return msg_class("sensor_msgs/msg/CameraInfo")(
        header=header(info.stamp_ns, k.frame_id),
        height=k.height,
        width=k.width,
        distortion_model=k.distortion_model,
        d=f64(k.distortion),
        k=mat.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=proj.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def dec_camera_info(msg: Any) -> CameraInfo:
    k = np.asarray(msg.k, dtype=np.float64)
    intr = CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(k[0]),
        fy=float(k[4]),
        cx=float(k[2]),
        cy=float(k[5]),
        distortion=floats(msg.d),
        distortion_model=str(msg.distortion_model),
        frame_id=str(msg.header.frame_id),
    )
    return CameraInfo(stamp_ns=stamp_of(msg.header), intrinsics=intr)


def enc_string(text: str) -> Any:
    return msg_class("std_msgs/msg/String")(data=text)


def dec_string(msg: Any) -> str:
    return str(msg.data)


def enc_tf(transforms: Sequence[Transform]) -> Any:
    out = []
    for t in transforms:
        m = np.asarray(t.matrix, dtype=np.float64)
        qx, qy, qz, qw = quat_from_matrix(m)
        vec = msg_class("geometry_msgs/msg/Vector3")(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3]))
        quat = msg_class("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw)
        tfm = msg_class("geometry_msgs/msg/Transform")(translation=vec, rotation=quat)
        out.append(
            msg_class("geometry_msgs/msg/TransformStamped")(
                header=header(t.stamp_ns, t.parent_frame), child_frame_id=t.child_frame, transform=tfm
            )
        )
    return msg_class("tf2_msgs/msg/TFMessage")(transforms=out)


def dec_tf(msg: Any) -> tuple[Transform, ...]:
    return tuple(
        Transform(
            stamp_ns=stamp_of(t.header),
            parent_frame=str(t.header.frame_id),
            child_frame=str(t.child_frame_id),
            matrix=matrix_from(t.transform.translation, t.transform.rotation),
        )
        for t in msg.transforms
    )


def enc_joint_state(state: ArmState) -> Any:
    n = len(state.joint_names)
    if (
        len(state.position_rad) != n
        or len(state.velocity_rad_s) not in (0, n)
        or len(state.effort) not in (0, n)
    ):
        msg = f"an ArmState needs one position (and optionally one velocity/effort) per joint: {n} names, {len(state.position_rad)} positions, {len(state.velocity_rad_s)} velocities, {len(state.effort)} efforts"
        raise TopicError(msg)
    names = [*state.joint_names, GRIPPER_JOINT]
    vel = [*state.velocity_rad_s, 0.0] if state.velocity_rad_s else []
    eff = [*state.effort, 0.0] if state.effort else []
    return msg_class("sensor_msgs/msg/JointState")(
        header=header(state.stamp_ns, ""),
        name=names,
        position=f64([*state.position_rad, state.gripper_width_m]),
        velocity=f64(vel),
        effort=f64(eff),
    )


def dec_joint_state(msg: Any) -> ArmState:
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
        position_rad=floats(pos),
        velocity_rad_s=floats(vel),
        effort=floats(eff),
        gripper_width_m=gripper,
    )


_LEVELS: Final = {"ok": 0, "warn": 1, "error": 2}
_LEVEL_NAMES: Final[dict[int, Literal["ok", "warn", "error"]]] = {0: "ok", 1: "warn", 2: "error"}
_HEALTH_KEYS: Final = ("received", "written", "dropped", "gaps", "max_gap_ns")


def enc_diagnostics(d: Diagnostics) -> Any:
    status_cls = msg_class("diagnostic_msgs/msg/DiagnosticStatus")
    kv = msg_class("diagnostic_msgs/msg/KeyValue")
    statuses = [
        status_cls(
            level=_LEVELS[d.level], name="grasplog/recorder", message=d.message, hardware_id="", values=[]
        )
    ]
    for t in d.topics:
        level = 1 if t.dropped else 0
        values = [kv(key=k, value=str(getattr(t, k))) for k in _HEALTH_KEYS]
        statuses.append(
            status_cls(
                level=level,
                name=t.topic,
                message="dropping" if t.dropped else "ok",
                hardware_id="",
                values=values,
            )
        )
    return msg_class("diagnostic_msgs/msg/DiagnosticArray")(header=header(d.stamp_ns, ""), status=statuses)


def dec_diagnostics(msg: Any) -> Diagnostics:
    summary_level: Literal["ok", "warn", "error"] = "ok"
    summary_msg = ""
    topics = []
    for s in msg.status:
        raw_level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
        if s.name == "grasplog/recorder":
            summary_level = _LEVEL_NAMES.get(int(raw_level), "error")
            summary_msg = str(s.message)
            continue
        values = {str(v.key): str(v.value) for v in s.values}
        topics.append(TopicHealth(topic=str(s.name), **{k: int(values.get(k, "0")) for k in _HEALTH_KEYS}))
    return Diagnostics(
        stamp_ns=stamp_of(msg.header), topics=tuple(topics), level=summary_level, message=summary_msg
    )
