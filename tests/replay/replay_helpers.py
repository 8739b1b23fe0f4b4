"""Small stages and sessions for the replay tests.

The ``replaytest`` stages are registered by the ``replaytest_stages`` fixture (and
removed after): simple, fast, deterministic stand-ins whose outputs reveal what the
engine fed them (the depth and arm-state stamps go into each detection's class name).
Sessions are written with the real SessionWriter, the real Pipeline and a virtual clock.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from grasplog import topics
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.config import PipelineConfig, resolve_config
from grasplog.pipeline.core import Pipeline
from grasplog.pipeline.registry import _REGISTRY, register
from grasplog.recorder.clock import VirtualClock
from grasplog.recorder.metadata import SessionInfo
from grasplog.recorder.writer import SessionWriter
from grasplog.types import (
    ArmState,
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    Grasp,
    GraspArray,
    ObjectDepth,
    ObjectDepthArray,
    Observation,
)

FRAME_NS = 100_000_000
WIDTH, HEIGHT = 64, 48


@dataclass(frozen=True)
class SegmentConfig:
    threshold: int = 128
    """Red level above which a pixel belongs to an object."""


@dataclass(frozen=True)
class EmptyConfig:
    pass


@dataclass(frozen=True)
class RefineConfig:
    kernel_px: int = 1
    """Square dilation kernel (px); 1 leaves masks unchanged."""


@dataclass(frozen=True)
class DepthConfig:
    method: Literal["mean", "median"] = "median"
    """Which statistic of the valid depths is the object's depth."""


class ReplaySegmenter:
    """Objects are the connected bright-red regions; class_name reports the inputs seen."""

    name = "replaytest"

    def __init__(self, config: SegmentConfig, context: Any) -> None:
        self.config = config

    def model_info(self) -> tuple[tuple[str, str], ...]:
        return ()

    def segment(self, observation: Observation) -> DetectionArray:
        import cv2

        red = observation.color.pixels[:, :, 0]
        count, labels = cv2.connectedComponents((red > self.config.threshold).astype(np.uint8))
        seen = (
            f"depth={observation.depth.stamp_ns if observation.depth is not None else -1};"
            f"arm={observation.arm_state.stamp_ns if observation.arm_state is not None else -1}"
        )
        detections = []
        for k in range(1, count):
            mask = labels == k
            ys, xs = np.nonzero(mask)
            box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
            detections.append(
                Detection(
                    instance_id=k,
                    bbox_px=box,
                    category="long",
                    subcategory="long",
                    score=1.0,
                    mask=mask,
                    class_name=seen,
                )
            )
        return DetectionArray(
            stamp_ns=observation.stamp_ns,
            width=observation.color.width,
            height=observation.color.height,
            detections=tuple(detections),
        )


class ReplayClassify:
    def __init__(self, config: EmptyConfig, context: Any) -> None:
        pass

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        return detections


class ReplayRefine:
    """Dilates every mask with a square kernel."""

    def __init__(self, config: RefineConfig, context: Any) -> None:
        self.kernel = config.kernel_px

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        import cv2

        kernel = np.ones((self.kernel, self.kernel), np.uint8)
        out = []
        for d in detections.detections:
            mask = cv2.dilate(d.mask.astype(np.uint8), kernel).astype(bool)
            out.append(
                Detection(d.instance_id, d.bbox_px, d.category, d.subcategory, d.score, mask, d.class_name)
            )
        return DetectionArray(detections.stamp_ns, detections.width, detections.height, tuple(out))


class ReplayDepth:
    """Mean and median of the valid depths in each mask; the nearest object is the target."""

    def __init__(self, config: DepthConfig, context: Any) -> None:
        self.method = config.method

    def __call__(self, observation: Observation, detections: DetectionArray) -> ObjectDepthArray:
        if observation.depth is None:
            raise StageSkipped("no depth frame")
        depth_m = observation.depth.depth_m()
        objects = []
        for d in detections.detections:
            values = depth_m[d.mask & (depth_m > 0)].astype(np.float64)
            mean = float(values.mean()) if values.size else float("nan")
            median = float(np.median(values)) if values.size else float("nan")
            chosen = mean if self.method == "mean" else median
            objects.append(
                ObjectDepth(
                    instance_id=d.instance_id,
                    methods=(("mean", mean), ("median", median)),
                    chosen_method=self.method,
                    depth_m=chosen,
                    valid_fraction=float(values.size) / max(1, int(d.mask.sum())),
                )
            )
        target = min(objects, key=lambda o: o.depth_m).instance_id if objects else 0
        return ObjectDepthArray(stamp_ns=detections.stamp_ns, objects=tuple(objects), target_id=target)


@dataclass(frozen=True)
class GraspConfig:
    stamp_offset_ns: int = 0
    """A bug to inject: stamp the grasps this much off their colour frame (ns)."""


class ReplayGrasp:
    """A grasp at each mask's centroid, closing along +u."""

    def __init__(self, config: GraspConfig, context: Any) -> None:
        self.offset = config.stamp_offset_ns

    def __call__(
        self, observation: Observation, detections: DetectionArray, depths: ObjectDepthArray
    ) -> GraspArray:
        by_id = {o.instance_id: o for o in depths.objects}
        grasps = []
        for d in detections.detections:
            ys, xs = np.nonzero(d.mask)
            grasps.append(
                Grasp(
                    instance_id=d.instance_id,
                    center_px=(float(xs.mean()), float(ys.mean())),
                    angle_rad=0.0,
                    width_m=0.04,
                    depth_m=by_id[d.instance_id].depth_m,
                    category=d.category,
                    subcategory=d.subcategory,
                    width_px=float(xs.max() - xs.min() + 1),
                    stamp_ns=detections.stamp_ns,
                )
            )
        return GraspArray(
            stamp_ns=detections.stamp_ns + self.offset, grasps=tuple(grasps), target_id=depths.target_id
        )


class ReplayLocate:
    def __init__(self, config: EmptyConfig, context: Any) -> None:
        pass

    def __call__(self, observation: Observation, grasps: GraspArray) -> Any:
        raise StageSkipped("the replay test calibration has no extrinsics")


class ReplayPlan:
    def __init__(self, config: EmptyConfig, context: Any) -> None:
        pass

    def __call__(self, observation: Observation, target: Grasp) -> Any:  # pragma: no cover - never located
        return None, ()


STAGES = (
    ("segment", ReplaySegmenter, SegmentConfig),
    ("classify", ReplayClassify, EmptyConfig),
    ("refine", ReplayRefine, RefineConfig),
    ("depth", ReplayDepth, DepthConfig),
    ("grasp", ReplayGrasp, GraspConfig),
    ("locate", ReplayLocate, EmptyConfig),
    ("plan", ReplayPlan, EmptyConfig),
)


def register_stages() -> Iterator[None]:
    """Register the replaytest stages for one test, and remove them after."""
    for slot, cls, cfg in STAGES:
        register(slot, "replaytest", cfg)(cls)
    try:
        yield
    finally:
        for slot, _, _ in STAGES:
            _REGISTRY.pop((slot, "replaytest"), None)  # test-only cleanup of the registry


def replaytest_config(**params: dict[str, Any]) -> PipelineConfig:
    """Every slot on its replaytest stage; ``params`` maps slot -> parameters."""
    layer: dict[str, Any] = {slot: {"impl": "replaytest", **params.get(slot, {})} for slot, _, _ in STAGES}
    return resolve_config([layer])


def calibration() -> CameraCalibration:
    k = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=60.0, fy=60.0, cx=WIDTH / 2, cy=HEIGHT / 2)
    d = CameraIntrinsics(
        width=WIDTH,
        height=HEIGHT,
        fx=60.0,
        fy=60.0,
        cx=WIDTH / 2,
        cy=HEIGHT / 2,
        frame_id="camera_depth_optical_frame",
    )
    return CameraCalibration(color=k, depth=d)


def color_frame(index: int, stamp_ns: int) -> ColorImage:
    """Two red blocks that move with the frame index on a dark background."""
    pixels = np.full((HEIGHT, WIDTH, 3), 30, np.uint8)
    x = 4 + index % 20
    pixels[10:20, x : x + 12, 0] = 220
    pixels[30:40, 40:50, 0] = 200 if index % 3 else 90  # the second block vanishes every third frame
    return ColorImage(stamp_ns=stamp_ns, pixels=pixels)


def depth_frame(index: int, stamp_ns: int) -> DepthImage:
    raw = np.full((HEIGHT, WIDTH), 800, np.uint16)
    raw[8:22, :] = 500 + index
    raw[30:40, 40:50] = 650
    raw[::7, ::5] = 0  # holes
    return DepthImage(stamp_ns=stamp_ns, raw=raw)


@dataclass(frozen=True)
class SessionPlan:
    """How a test session is timed: offsets in ns relative to each colour frame."""

    frames: int = 6
    depth_stamp_offset_ns: int = 30_000_000
    depth_log_delay_ns: int = 40_000_000
    joint_period_ns: int = 35_000_000
    output_delay_ns: int = 20_000_000
    outputs_on: Sequence[int] | None = None  # frame indexes with recorded outputs (None = all)
    color_encoding: Literal["raw", "jpeg"] = "raw"
    depth_frames: int | None = None  # depth frames written (None = one per colour frame)


def write_session(path: Path, config: PipelineConfig, plan: SessionPlan = SessionPlan()) -> Path:
    """Record a session: calibration, colour, depth, joint states, events and live outputs.

    Colour frame i is stamped and logged at ``(i + 1) * FRAME_NS``; its depth frame is
    stamped ``depth_stamp_offset_ns`` later and logged ``depth_log_delay_ns`` after the
    colour. The pipeline output the live loop would log is computed with the nearest
    depth and the latest arm state, logged ``output_delay_ns`` after the colour frame.
    """
    clock = VirtualClock()
    calib = calibration()
    pipeline = Pipeline(config)
    colors = [color_frame(i, (i + 1) * FRAME_NS) for i in range(plan.frames)]
    n_depth = plan.frames if plan.depth_frames is None else plan.depth_frames
    depths = [depth_frame(i, (i + 1) * FRAME_NS + plan.depth_stamp_offset_ns) for i in range(n_depth)]
    end_ns = (plan.frames + 1) * FRAME_NS
    joints = [
        ArmState(stamp_ns=t, joint_names=("j1", "j2"), position_rad=(t * 1e-9, -t * 1e-9))
        for t in range(FRAME_NS // 2, end_ns, plan.joint_period_ns)
    ]
    events: list[tuple[int, str, Any]] = []
    for i, c in enumerate(colors):
        events.append((c.stamp_ns, topics.COLOR_IMAGE, c))
        if i < n_depth:
            events.append((c.stamp_ns + plan.depth_log_delay_ns, topics.DEPTH_IMAGE, depths[i]))
    events.extend((j.stamp_ns, topics.JOINT_STATES, j) for j in joints)
    events.sort(key=lambda e: e[0])
    info = SessionInfo(start_time_ns=0, scenario="replay-test")
    with SessionWriter(path, clock=clock, session_info=info, color_encoding=plan.color_encoding) as writer:
        outputs = []
        for i, c in enumerate(colors):
            if plan.outputs_on is not None and i not in plan.outputs_on:
                continue
            depth = min(depths, key=lambda d: (abs(d.stamp_ns - c.stamp_ns), d.stamp_ns))
            arm = max((j for j in joints if j.stamp_ns <= c.stamp_ns), key=lambda j: j.stamp_ns, default=None)
            seen = writer.encode_decode_color(c)  # what a live loop feeds the pipeline (DESIGN.md §6)
            out = pipeline.run(Observation(color=seen, depth=depth, calibration=calib, arm_state=arm))
            outputs.append((c.stamp_ns + plan.output_delay_ns, out))
        writer.set_calibration(calib)
        writer.set_pipeline(config.canonical_json(), config.sha256(), pipeline.model_info())
        pending = list(outputs)
        for log_ns, topic, value in events:
            while pending and pending[0][0] <= log_ns:
                t, out = pending.pop(0)
                writer.write_output(out, log_time_ns=t)
            writer.write(topic, value, log_time_ns=log_ns)
        for t, out in pending:
            writer.write_output(out, log_time_ns=t)
    return path


def message_tuples(path: Path, topics_wanted: Sequence[str] | None = None) -> list[tuple[str, int, bytes]]:
    from grasplog.replay.reader import SessionReader

    with SessionReader(path) as reader:
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages(topics_wanted, decode=False)]
