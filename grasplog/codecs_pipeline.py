"""Codecs of the pipeline and session topics: detections, depths, grasps, arm, events.

Each ``enc_*`` builds a rosbags message object from a grasplog value, each ``dec_*``
turns a deserialized message back into the grasplog value, exactly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from grasplog.codecs_sensor import decode_mask_rle, encode_mask_rle
from grasplog.errors import TopicError
from grasplog.rosmsg import (
    GRIPPER_JOINT,
    f64,
    floats,
    header,
    msg_class,
    pose_from,
    pose_msg,
    stamp_of,
)
from grasplog.types import (
    SUBCATEGORY_TO_CATEGORY,
    ArmCommand,
    Detection,
    DetectionArray,
    Event,
    Grasp,
    GraspArray,
    JointTrajectory,
    ObjectDepth,
    ObjectDepthArray,
    TrajectoryPoint,
)


def enc_detection(d: Detection) -> Any:
    x0, y0, x1, y1 = d.bbox_px
    return msg_class("grasplog_msgs/msg/Detection")(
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


def enc_detections(arr: DetectionArray) -> Any:
    for d in arr.detections:
        if d.mask.shape != (arr.height, arr.width):
            msg = f"detection {d.instance_id}'s mask is {d.mask.shape[1]}x{d.mask.shape[0]}, the frame is {arr.width}x{arr.height}; masks must be full-frame"
            raise TopicError(msg)
    return msg_class("grasplog_msgs/msg/DetectionArray")(
        header=header(arr.stamp_ns, arr.frame_id),
        width=arr.width,
        height=arr.height,
        detections=[enc_detection(d) for d in arr.detections],
    )


def dec_detections(msg: Any) -> DetectionArray:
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


def enc_object_depths(arr: ObjectDepthArray) -> Any:
    cls = msg_class("grasplog_msgs/msg/ObjectDepth")
    objs = [
        cls(
            instance_id=o.instance_id,
            method_names=[name for name, _ in o.methods],
            method_depths_m=f64([v for _, v in o.methods]),
            chosen_method=o.chosen_method,
            depth_m=o.depth_m,
            valid_fraction=o.valid_fraction,
            true_depth_m=o.true_depth_m,
        )
        for o in arr.objects
    ]
    return msg_class("grasplog_msgs/msg/ObjectDepthArray")(
        header=header(arr.stamp_ns, arr.frame_id), objects=objs, target_id=arr.target_id
    )


def dec_object_depths(msg: Any) -> ObjectDepthArray:
    objs = tuple(
        ObjectDepth(
            instance_id=int(o.instance_id),
            methods=tuple(zip((str(n) for n in o.method_names), floats(o.method_depths_m), strict=True)),
            chosen_method=str(o.chosen_method),
            depth_m=float(o.depth_m),
            valid_fraction=float(o.valid_fraction),
            true_depth_m=float(o.true_depth_m),
        )
        for o in msg.objects
    )
    return ObjectDepthArray(
        stamp_ns=stamp_of(msg.header),
        objects=objs,
        target_id=int(msg.target_id),
        frame_id=str(msg.header.frame_id),
    )


def enc_grasp(g: Grasp, frame_id: str = "camera_color_optical_frame") -> Any:
    return msg_class("grasplog_msgs/msg/Grasp")(
        header=header(g.stamp_ns, frame_id),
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
        pose_camera=pose_msg(g.pose_camera),
        has_pose_base=g.pose_base is not None,
        pose_base=pose_msg(g.pose_base),
    )


def dec_grasp(msg: Any) -> Grasp:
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
        pose_camera=pose_from(msg.pose_camera, str(msg.header.frame_id)) if msg.has_pose_camera else None,
        pose_base=pose_from(msg.pose_base, "base_link") if msg.has_pose_base else None,
        stamp_ns=stamp_of(msg.header),
    )


def enc_grasps(arr: GraspArray) -> Any:
    return msg_class("grasplog_msgs/msg/GraspArray")(
        header=header(arr.stamp_ns, arr.frame_id),
        grasps=[enc_grasp(g, arr.frame_id) for g in arr.grasps],
        target_id=arr.target_id,
    )


def dec_grasps(msg: Any) -> GraspArray:
    return GraspArray(
        stamp_ns=stamp_of(msg.header),
        grasps=tuple(dec_grasp(g) for g in msg.grasps),
        target_id=int(msg.target_id),
        frame_id=str(msg.header.frame_id),
    )


def enc_arm_command(c: ArmCommand) -> Any:
    return msg_class("grasplog_msgs/msg/ArmCommand")(
        header=header(c.stamp_ns, "base_link"),
        sequence=c.sequence,
        kind=c.kind,
        joint_names=list(c.joint_names),
        target_rad=f64(c.target_rad),
        has_pose=c.pose_base is not None,
        pose_base=pose_msg(c.pose_base),
        gripper_width_m=float(c.gripper_width_m),
        max_velocity_rad_s=float(c.max_velocity_rad_s),
        accepted=bool(c.accepted),
        reason=c.reason,
        instance_id=c.instance_id,
    )


def dec_arm_command(msg: Any) -> ArmCommand:
    return ArmCommand(
        stamp_ns=stamp_of(msg.header),
        sequence=int(msg.sequence),
        kind=msg.kind,
        joint_names=tuple(str(n) for n in msg.joint_names),
        target_rad=floats(msg.target_rad),
        pose_base=pose_from(msg.pose_base, "base_link") if msg.has_pose else None,
        gripper_width_m=float(msg.gripper_width_m),
        max_velocity_rad_s=float(msg.max_velocity_rad_s),
        accepted=bool(msg.accepted),
        reason=str(msg.reason),
        instance_id=int(msg.instance_id),
    )


def enc_trajectory(t: JointTrajectory) -> Any:
    point_cls = msg_class("trajectory_msgs/msg/JointTrajectoryPoint")
    dur = msg_class("builtin_interfaces/msg/Duration")
    points = []
    for p in t.points:
        if len(p.positions_rad) != len(t.joint_names):
            msg = f"a trajectory point needs {len(t.joint_names)} positions, got {len(p.positions_rad)}"
            raise TopicError(msg)
        vel = [*p.velocities_rad_s, 0.0] if p.velocities_rad_s else []
        points.append(
            point_cls(
                positions=f64([*p.positions_rad, p.gripper_width_m]),
                velocities=f64(vel),
                accelerations=f64([]),
                effort=f64([]),
                time_from_start=dur(
                    sec=p.time_from_start_ns // 1_000_000_000, nanosec=p.time_from_start_ns % 1_000_000_000
                ),
            )
        )
    return msg_class("trajectory_msgs/msg/JointTrajectory")(
        header=header(t.stamp_ns, t.frame_id), joint_names=[*t.joint_names, GRIPPER_JOINT], points=points
    )


def dec_trajectory(msg: Any) -> JointTrajectory:
    names = [str(n) for n in msg.joint_names]
    has_gripper = bool(names) and names[-1] == GRIPPER_JOINT
    n = len(names) - 1 if has_gripper else len(names)
    points = []
    for p in msg.points:
        pos = floats(p.positions)
        vel = floats(p.velocities)
        points.append(
            TrajectoryPoint(
                positions_rad=pos[:n],
                velocities_rad_s=vel[:n],
                time_from_start_ns=int(p.time_from_start.sec) * 1_000_000_000
                + int(p.time_from_start.nanosec),
                gripper_width_m=pos[n] if has_gripper else math.nan,
            )
        )
    return JointTrajectory(
        stamp_ns=stamp_of(msg.header),
        joint_names=tuple(names[:n]),
        points=tuple(points),
        frame_id=str(msg.header.frame_id),
    )


def enc_event(e: Event) -> Any:
    return msg_class("grasplog_msgs/msg/Event")(
        header=header(e.stamp_ns, "base_link"),
        kind=e.kind,
        placement_id=e.placement_id,
        point_id=e.point_id,
        pixel_uv=f64(e.pixel_uv),
        position_base_m=f64(e.position_base_m),
        text=e.text,
    )


def dec_event(msg: Any) -> Event:
    uv = floats(msg.pixel_uv)
    pos = floats(msg.position_base_m)
    return Event(
        stamp_ns=stamp_of(msg.header),
        kind=msg.kind,
        placement_id=int(msg.placement_id),
        point_id=int(msg.point_id),
        pixel_uv=(uv[0], uv[1]),
        position_base_m=(pos[0], pos[1], pos[2]),
        text=str(msg.text),
    )
