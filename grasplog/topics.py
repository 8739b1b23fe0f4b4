"""The wire catalogue: topic names, message types, schema text, encode and decode.

Every message is ROS 2 CDR produced by rosbags' generated serializers (images are a
single memcpy; nothing goes through a per-field generic serializer). The
``grasplog_msgs`` definitions ship in ``grasplog/msg/`` and are registered on a private
type store, so that sessions carry their full message definitions and any ROS 2 tool
reads them without grasplog.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from grasplog import codecs_pipeline as cp
from grasplog import codecs_sensor as cs
from grasplog.codecs_sensor import decode_mask_rle, encode_mask_rle
from grasplog.errors import TopicError
from grasplog.rosmsg import GRIPPER_JOINT, schema_text, stamp_of, typestore
from grasplog.types import PipelineOutput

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
    "output_messages",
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


def _spec(
    name: str,
    msgtype: str,
    stage: str,
    enc: Callable[[Any], Any],
    dec: Callable[[Any], Any],
    *,
    is_input: bool = False,
) -> TopicSpec:
    return TopicSpec(name=name, msgtype=msgtype, stage=stage, encoder=enc, decoder=dec, is_input=is_input)


CATALOGUE: Final[dict[str, TopicSpec]] = {
    s.name: s
    for s in (
        _spec(COLOR_IMAGE, "sensor_msgs/msg/Image", "source", cs.enc_color, cs.dec_color, is_input=True),
        _spec(
            COLOR_COMPRESSED,
            "sensor_msgs/msg/CompressedImage",
            "source",
            functools.partial(cs.enc_color, compressed_format="jpeg"),
            cs.dec_color,
            is_input=True,
        ),
        _spec(BACKGROUND, "sensor_msgs/msg/Image", "source", cs.enc_color, cs.dec_color, is_input=True),
        _spec(
            COLOR_INFO,
            "sensor_msgs/msg/CameraInfo",
            "source",
            cs.enc_camera_info,
            cs.dec_camera_info,
            is_input=True,
        ),
        _spec(
            DEPTH_INFO,
            "sensor_msgs/msg/CameraInfo",
            "source",
            cs.enc_camera_info,
            cs.dec_camera_info,
            is_input=True,
        ),
        _spec(DEPTH_IMAGE, "sensor_msgs/msg/Image", "source", cs.enc_depth, cs.dec_depth, is_input=True),
        _spec(ROBOT_DESCRIPTION, "std_msgs/msg/String", "session", cs.enc_string, cs.dec_string),
        _spec(TF, "tf2_msgs/msg/TFMessage", "arm", cs.enc_tf, cs.dec_tf, is_input=True),
        _spec(TF_STATIC, "tf2_msgs/msg/TFMessage", "calibration", cs.enc_tf, cs.dec_tf, is_input=True),
        _spec(
            JOINT_STATES,
            "sensor_msgs/msg/JointState",
            "arm",
            cs.enc_joint_state,
            cs.dec_joint_state,
            is_input=True,
        ),
        _spec(
            DETECTIONS, "grasplog_msgs/msg/DetectionArray", "classify", cp.enc_detections, cp.dec_detections
        ),
        _spec(INSTANCES, "sensor_msgs/msg/Image", "segment", cs.enc_instances, cs.dec_instances),
        _spec(REFINED, "sensor_msgs/msg/Image", "refine", cs.enc_instances, cs.dec_instances),
        _spec(
            OBJECT_DEPTHS,
            "grasplog_msgs/msg/ObjectDepthArray",
            "depth",
            cp.enc_object_depths,
            cp.dec_object_depths,
        ),
        _spec(GRASP_CANDIDATES, "grasplog_msgs/msg/GraspArray", "grasp", cp.enc_grasps, cp.dec_grasps),
        _spec(GRASP_TARGET, "grasplog_msgs/msg/Grasp", "locate", cp.enc_grasp, cp.dec_grasp),
        _spec(ARM_COMMAND, "grasplog_msgs/msg/ArmCommand", "plan", cp.enc_arm_command, cp.dec_arm_command),
        _spec(
            ARM_TRAJECTORY,
            "trajectory_msgs/msg/JointTrajectory",
            "plan",
            cp.enc_trajectory,
            cp.dec_trajectory,
        ),
        _spec(EVENTS, "grasplog_msgs/msg/Event", "operator", cp.enc_event, cp.dec_event, is_input=True),
        _spec(
            DIAGNOSTICS,
            "diagnostic_msgs/msg/DiagnosticArray",
            "recorder",
            cs.enc_diagnostics,
            cs.dec_diagnostics,
        ),
    )
}

#: Topics the pipeline writes, in stage order (upstream first).
PIPELINE_TOPICS: Final = (
    INSTANCES,
    DETECTIONS,
    REFINED,
    OBJECT_DEPTHS,
    GRASP_CANDIDATES,
    GRASP_TARGET,
    ARM_TRAJECTORY,
    ARM_COMMAND,
)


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
            return TopicSpec(
                name=topic,
                msgtype=base.msgtype,
                stage="ground_truth",
                encoder=base.encoder,
                decoder=base.decoder,
            )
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
    except (AttributeError, TypeError, ValueError, OverflowError, KeyError, struct.error) as err:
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
    except Exception as err:
        text = f"corrupt {spec.msgtype} message on {topic} ({len(data)} bytes): {type(err).__name__}: {err}"
        raise TopicError(text) from err


def output_messages(output: PipelineOutput) -> list[tuple[str, Any]]:
    """The (topic, value) pairs a pipeline output is written as, in stage order.

    Stages that did not run (None) are left out; each arm command is one message.
    """
    pairs: list[tuple[str, Any]] = [
        (INSTANCES, output.instances),
        (DETECTIONS, output.detections),
        (REFINED, output.refined),
        (OBJECT_DEPTHS, output.object_depths),
        (GRASP_CANDIDATES, output.candidates),
        (GRASP_TARGET, output.target),
        (ARM_TRAJECTORY, output.trajectory),
    ]
    pairs.extend((ARM_COMMAND, c) for c in output.commands)
    return [(t, v) for t, v in pairs if v is not None]
