"""What each slot's implementation is called with and returns.

Every stage is built as ``cls(config, context)`` and called with typed inputs. A stage
that cannot run on its input (no extrinsics, no target) raises :class:`StageSkipped`
with the reason; the pipeline records the reason and skips the stages after it that
depend on it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from grasplog.types import (
    ArmCommand,
    DetectionArray,
    Grasp,
    GraspArray,
    InstanceImage,
    JointTrajectory,
    ObjectDepthArray,
    Observation,
)

__all__ = [
    "ClassifyStage",
    "DepthStage",
    "GraspStage",
    "LocateStage",
    "PlanStage",
    "RefineStage",
    "SegmentStage",
    "StageSkipped",
    "instance_image",
]


class StageSkipped(Exception):  # noqa: N818 - a signal, not an error
    """Raised by a stage that has nothing to do on this input; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class SegmentStage(Protocol):
    """Observation → instances (masks, boxes, scores; classes when the model knows them)."""

    name: str

    def segment(self, observation: Observation) -> DetectionArray: ...

    def model_info(self) -> tuple[tuple[str, str], ...]: ...


class ClassifyStage(Protocol):
    """Assigns category and subcategory to every detection."""

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray: ...


class RefineStage(Protocol):
    """Cleans every mask (matting, binarisation, morphology)."""

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray: ...


class DepthStage(Protocol):
    """Per-object depth by every imputation method; the nearest object is the target."""

    def __call__(self, observation: Observation, detections: DetectionArray) -> ObjectDepthArray: ...


class GraspStage(Protocol):
    """Per-object grasp centre, closing axis and opening width (image plane)."""

    def __call__(
        self, observation: Observation, detections: DetectionArray, depths: ObjectDepthArray
    ) -> GraspArray: ...


class LocateStage(Protocol):
    """Adds camera- and base-frame poses to the grasps; returns them and the target."""

    def __call__(self, observation: Observation, grasps: GraspArray) -> tuple[GraspArray, Grasp | None]: ...


class PlanStage(Protocol):
    """IK and approach trajectory for the target, judged by the safety envelope."""

    def __call__(
        self, observation: Observation, target: Grasp
    ) -> tuple[JointTrajectory | None, tuple[ArmCommand, ...]]: ...


def instance_image(detections: DetectionArray) -> InstanceImage:
    """The mono16 instance-id image of a detection set (later instances paint over)."""
    ids = np.zeros((detections.height, detections.width), dtype=np.uint16)
    for det in detections.detections:
        # ``copyto`` with ``where`` paints the same pixels as boolean indexing, without
        # gathering the mask's indices first.
        np.copyto(ids, np.uint16(det.instance_id), where=det.mask)
    return InstanceImage(stamp_ns=detections.stamp_ns, ids=ids, frame_id=detections.frame_id)
