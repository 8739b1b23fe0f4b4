"""Small synthetic values of every catalogue topic and a tiny-session writer (shared by tests)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from grasplog import topics
from grasplog.recorder import SessionInfo, SessionWriter, VirtualClock
from grasplog.types import (
    ArmCommand,
    ArmState,
    CameraCalibration,
    CameraInfo,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    Event,
    Grasp,
    GraspArray,
    InstanceImage,
    JointTrajectory,
    ObjectDepth,
    ObjectDepthArray,
    Pose,
    TrajectoryPoint,
    Transform,
)

WIDTH, HEIGHT = 64, 48
START_NS = 1_700_000_000_000_000_000
FRAME_NS = 33_333_333
URDF = '<robot name="tiny"><link name="base_link"/></robot>'


def tiny_calibration() -> CameraCalibration:
    color = CameraIntrinsics(
        width=WIDTH, height=HEIGHT, fx=60.0, fy=61.0, cx=31.5, cy=23.5, distortion=(0.1, 0, 0, 0, 0)
    )
    depth = CameraIntrinsics(
        width=WIDTH, height=HEIGHT, fx=60.0, fy=61.0, cx=31.5, cy=23.5, frame_id="camera_depth_optical_frame"
    )
    T = np.eye(4)
    T[:3, 3] = (0.1, -0.2, 0.6)
    return CameraCalibration(color=color, depth=depth, T_world_from_camera=T, T_base_from_world=np.eye(4))


def frame_values(stamp_ns: int, rng: np.random.Generator) -> list[tuple[str, Any]]:
    """One value of every catalogue topic (and a ground-truth mirror) at ``stamp_ns``."""
    calib = tiny_calibration()
    ids = np.zeros((HEIGHT, WIDTH), np.uint16)
    ids[10:20, 5:30] = 1
    mask = ids == 1
    det = Detection(1, (5, 10, 30, 20), "long", "long", 0.9, mask, class_name="pen")
    grasp = Grasp(
        instance_id=1,
        center_px=(17.0, 15.0),
        angle_rad=0.25,
        width_m=0.02,
        depth_m=0.55,
        category="long",
        subcategory="long",
        pose_camera=Pose((0.01, 0.02, 0.55), (0.0, 0.0, 0.0, 1.0), "camera_color_optical_frame"),
        pose_base=Pose((0.3, 0.1, 0.05), (0.0, 0.0, 0.0, 1.0), "base_link"),
        stamp_ns=stamp_ns,
    )
    depths = ObjectDepthArray(
        stamp_ns, (ObjectDepth(1, (("mean", 0.55), ("median", 0.548)), "median", 0.548, 0.9),), target_id=1
    )
    joints = ("j1", "j2", "j3")
    return [
        (topics.COLOR_IMAGE, ColorImage(stamp_ns, rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8))),
        (
            topics.COLOR_COMPRESSED,
            ColorImage(stamp_ns, rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)),
        ),
        (topics.BACKGROUND, ColorImage(stamp_ns, np.full((HEIGHT, WIDTH, 3), 90, np.uint8))),
        (topics.COLOR_INFO, CameraInfo(stamp_ns, calib.color)),
        (topics.DEPTH_INFO, CameraInfo(stamp_ns, calib.depth)),
        (topics.DEPTH_IMAGE, DepthImage(stamp_ns, rng.integers(0, 4000, (HEIGHT, WIDTH), dtype=np.uint16))),
        (topics.ROBOT_DESCRIPTION, URDF),
        (topics.TF, (Transform(stamp_ns, "base_link", "tool0", np.eye(4)),)),
        (topics.TF_STATIC, (Transform(stamp_ns, "world", "camera_color_optical_frame", np.eye(4)),)),
        (
            topics.JOINT_STATES,
            ArmState(stamp_ns, joints, (0.1, -0.2, 0.3), (0.0, 0.0, 0.0), gripper_width_m=0.04),
        ),
        (topics.DETECTIONS, DetectionArray(stamp_ns, WIDTH, HEIGHT, (det,))),
        (topics.INSTANCES, InstanceImage(stamp_ns, ids)),
        (topics.REFINED, InstanceImage(stamp_ns, ids)),
        (topics.OBJECT_DEPTHS, depths),
        (topics.GRASP_CANDIDATES, GraspArray(stamp_ns, (grasp,), target_id=1)),
        (topics.GRASP_TARGET, grasp),
        (topics.ARM_COMMAND, ArmCommand(stamp_ns, 1, "move_joints", joints, (0.1, 0.2, 0.3))),
        (
            topics.ARM_TRAJECTORY,
            JointTrajectory(stamp_ns, joints, (TrajectoryPoint((0.0, 0.1, 0.2), time_from_start_ns=5),)),
        ),
        (topics.EVENTS, Event(stamp_ns, "note", text="hello", pixel_uv=(1.0, math.nan))),
        (topics.ground_truth(topics.OBJECT_DEPTHS), depths),
    ]


def write_tiny_session(path: Path, *, frames: int = 5, seed: int = 0, **writer_args: Any) -> Path:
    """Write ``frames`` frames of every topic at 30 fps from a virtual clock."""
    rng = np.random.default_rng(seed)
    clock = VirtualClock(START_NS)
    info = SessionInfo(start_time_ns=START_NS, scenario="tiny", tool_versions=(("grasplog", "test"),))
    with SessionWriter(path, clock=clock, session_info=info, **writer_args) as writer:
        writer.set_calibration(tiny_calibration())
        writer.set_pipeline(
            '{"a":1}', "015abd7f5cc57a2dd94b7590f04ad8084273905ee33ec5cebeae62276a97f862", [("m", "ab")]
        )
        writer.add_attachment("robot.urdf", URDF.encode(), "application/xml")
        for i in range(frames):
            stamp = START_NS + i * FRAME_NS
            clock.set(stamp)
            for topic, value in frame_values(stamp, rng):
                writer.write(topic, value)
        writer.set_timing({"segment": "1.5"})
    return path
