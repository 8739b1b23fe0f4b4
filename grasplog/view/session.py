"""A session (or a replay) as a Rerun recording with grasplog's blueprint.

Colour with instance segmentation (a ``SegmentationImage`` of class ids with an
``AnnotationContext`` of class names), boxes with class ids, grasp rectangles as closed
line strips with the target highlighted; depth as ``DepthImage`` with its scale; a 3-D
view in ``base_link`` with the pinhole camera, the point cloud from depth, the arm from
its URDF driven by the joint states and grasp poses as transforms; time series of joint
angles, stage latency and depth errors; events as text logs.
"""

from __future__ import annotations

import json
import math
import signal
import tempfile
import threading
import uuid
from pathlib import Path
from typing import Any, Literal

import numpy as np

from grasplog import topics
from grasplog.errors import InputError
from grasplog.types import (
    SUBCATEGORIES,
    ArmState,
    CameraCalibration,
    ColorImage,
    DepthImage,
    DetectionArray,
    Event,
    Grasp,
    GraspArray,
    ObjectDepthArray,
)
from grasplog.view import blueprint as bp

__all__ = ["CLASS_IDS", "SessionLogger", "grasp_corners_px", "view_session"]

#: Class id of each subcategory in segmentation images and boxes (0 = background).
CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(SUBCATEGORIES)}

_TARGET_RGBA = (255, 40, 40, 255)
_GRASP_RGBA = (40, 200, 255, 255)
_INFEASIBLE_RGBA = (160, 160, 160, 255)
_CLOUD_STRIDE = 4


def grasp_corners_px(grasp: Grasp, *, fx: float) -> np.ndarray[Any, np.dtype[np.float64]]:
    """The grasp rectangle's 4 corners (+ the first again) in pixels, for a closed strip.

    Length = opening width along the closing axis; height = the jaw width.
    """
    u, v = grasp.center_px
    depth = grasp.depth_m if math.isfinite(grasp.depth_m) and grasp.depth_m > 0 else 0.0
    width_px = grasp.width_px if grasp.width_px > 0 else (grasp.width_m * fx / depth if depth else 0.0)
    jaw_px = grasp.jaw_m * fx / depth if depth else max(width_px * 0.25, 4.0)
    axis = np.array([math.cos(grasp.angle_rad), math.sin(grasp.angle_rad)])
    normal = np.array([-axis[1], axis[0]])
    c = np.array([u, v])
    a, b = axis * width_px / 2, normal * jaw_px / 2
    return np.array([c - a - b, c + a - b, c + a + b, c - a + b, c - a - b])


class SessionLogger:
    """Logs decoded session messages to a rerun RecordingStream under ``prefix``."""

    def __init__(self, rec: Any, *, prefix: str = "", calibration: CameraCalibration | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self.rec = rec
        self.prefix = prefix
        self.calibration = calibration
        self._urdf_tree: Any = None
        self._robot: Any = None
        self._last_detections: DetectionArray | None = None
        self._latest_state: ArmState | None = None
        labels = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
        labels += [rr.AnnotationInfo(id=i, label=name) for name, i in CLASS_IDS.items()]
        rec.log(self.p(bp.ENTITY_COLOR), rr.AnnotationContext(labels), static=True)
        rec.log(self.p(bp.ENTITY_3D), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if calibration is not None:
            self._log_camera(calibration)

    def p(self, path: str) -> str:
        return bp.prefixed(self.prefix, path)

    # ------------------------------------------------------------------ static parts

    def _log_camera(self, calib: CameraCalibration) -> None:
        rr = self._rr
        color = calib.color
        self.rec.log(
            self.p(bp.ENTITY_COLOR),
            rr.Pinhole(
                image_from_camera=color.K(),
                resolution=[color.width, color.height],
                camera_xyz=rr.ViewCoordinates.RDF,
            ),
            static=True,
        )
        depth = calib.depth
        self.rec.log(
            self.p(bp.ENTITY_DEPTH),
            rr.Pinhole(
                image_from_camera=depth.K(),
                resolution=[depth.width, depth.height],
                camera_xyz=rr.ViewCoordinates.RDF,
            ),
            static=True,
        )
        T = calib.T_base_from_camera()
        if T is not None:
            self._log_camera_pose(T, static=True)

    def _log_camera_pose(self, T_base_from_camera: np.ndarray[Any, Any], *, static: bool = False) -> None:
        self.rec.log(
            self.p(bp.ENTITY_CAMERA),
            self._rr.Transform3D(translation=T_base_from_camera[:3, 3], mat3x3=T_base_from_camera[:3, :3]),
            static=static,
        )

    def log_urdf(self, urdf_text: str) -> None:
        """The arm from its URDF (links as frames; meshes when they resolve)."""
        from rerun.urdf import UrdfTree

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "robot.urdf"
            path.write_text(urdf_text, encoding="utf-8")
            try:
                self._urdf_tree = UrdfTree.from_file_path(path, entity_path_prefix=self.p(bp.ENTITY_ARM))
                self._urdf_tree.log_urdf_to_recording(self.rec)
            except Exception:  # noqa: BLE001 - a URDF the viewer cannot parse still leaves the rest viewable
                self._urdf_tree = None

    # ------------------------------------------------------------------ messages

    def log(self, topic: str, log_time_ns: int, value: Any) -> None:
        """Log one decoded message at its log time."""
        self.rec.set_time(bp.TIMELINE, timestamp=np.datetime64(log_time_ns, "ns"))
        if topic in (topics.COLOR_IMAGE, topics.COLOR_COMPRESSED) and isinstance(value, ColorImage):
            self.rec.log(self.p(bp.ENTITY_COLOR), self._rr.Image(value.rgb()))
        elif topic == topics.DEPTH_IMAGE and isinstance(value, DepthImage):
            self._log_depth(value)
        elif topic == topics.DETECTIONS and isinstance(value, DetectionArray):
            self._log_detections(value)
        elif topic == topics.GRASP_CANDIDATES and isinstance(value, GraspArray):
            self._log_grasps(value)
        elif topic == topics.OBJECT_DEPTHS and isinstance(value, ObjectDepthArray):
            for obj in value.objects:
                if math.isfinite(obj.true_depth_m) and math.isfinite(obj.depth_m):
                    err_mm = (obj.depth_m - obj.true_depth_m) * 1000.0
                    self.rec.log(
                        self.p(f"{bp.ENTITY_DEPTH_ERROR}/object_{obj.instance_id}"), self._rr.Scalars(err_mm)
                    )
        elif topic == topics.JOINT_STATES and isinstance(value, ArmState):
            self._log_joints(value)
        elif topic == topics.EVENTS and isinstance(value, Event):
            self._log_event(value)

    def _log_depth(self, depth: DepthImage) -> None:
        rr = self._rr
        if depth.raw.dtype == np.uint16:
            self.rec.log(self.p(bp.ENTITY_DEPTH), rr.DepthImage(depth.raw, meter=1.0 / depth.depth_scale_m))
        else:
            self.rec.log(self.p(bp.ENTITY_DEPTH), rr.DepthImage(depth.depth_m(), meter=1.0))
        calib = self.calibration
        if calib is None:
            return
        k = calib.depth
        z = depth.depth_m()[::_CLOUD_STRIDE, ::_CLOUD_STRIDE]
        vs, us = np.nonzero(z > 0)
        zz = z[vs, us].astype(np.float64)
        x = (us * _CLOUD_STRIDE - k.cx) / k.fx * zz
        y = (vs * _CLOUD_STRIDE - k.cy) / k.fy * zz
        self.rec.log(self.p(bp.ENTITY_CLOUD), rr.Points3D(np.column_stack([x, y, zz]), radii=0.002))

    def _log_detections(self, dets: DetectionArray) -> None:
        rr = self._rr
        self._last_detections = dets
        classes = np.zeros((dets.height, dets.width), dtype=np.uint16)
        for det in dets.detections:
            classes[det.mask] = CLASS_IDS.get(det.subcategory, 0)
        self.rec.log(self.p(bp.ENTITY_SEGMENTATION), rr.SegmentationImage(classes, opacity=0.5))
        if dets.detections:
            boxes = np.array([d.bbox_px for d in dets.detections], dtype=np.float64)
            self.rec.log(
                self.p(bp.ENTITY_BOXES),
                rr.Boxes2D(
                    mins=boxes[:, :2],
                    sizes=boxes[:, 2:] - boxes[:, :2],
                    class_ids=[CLASS_IDS.get(d.subcategory, 0) for d in dets.detections],
                    labels=[f"{d.instance_id}: {d.subcategory} {d.score:.2f}" for d in dets.detections],
                ),
            )
        else:
            self.rec.log(self.p(bp.ENTITY_BOXES), rr.Clear(recursive=False))

    def _log_grasps(self, grasps: GraspArray) -> None:
        rr = self._rr
        fx = self.calibration.color.fx if self.calibration is not None else 600.0
        strips, colors, labels, radii = [], [], [], []
        for g in grasps.grasps:
            strips.append(grasp_corners_px(g, fx=fx))
            is_target = g.instance_id == grasps.target_id
            colors.append(_TARGET_RGBA if is_target else _GRASP_RGBA if g.feasible else _INFEASIBLE_RGBA)
            labels.append(f"{'TARGET ' if is_target else ''}{g.instance_id} {math.degrees(g.angle_rad):.0f}°")
            radii.append(2.5 if is_target else 1.0)
            if g.pose_base is not None:
                x, y, z = g.pose_base.position_m
                self.rec.log(
                    self.p(f"{bp.ENTITY_GRASP_POSES}/object_{g.instance_id}"),
                    rr.Transform3D(translation=[x, y, z], quaternion=g.pose_base.orientation_xyzw),
                    rr.TransformAxes3D(0.05),
                )
        if strips:
            self.rec.log(
                self.p(bp.ENTITY_GRASPS), rr.LineStrips2D(strips, colors=colors, labels=labels, radii=radii)
            )
        else:
            self.rec.log(self.p(bp.ENTITY_GRASPS), rr.Clear(recursive=False))

    def _log_joints(self, state: ArmState) -> None:
        rr = self._rr
        self._latest_state = state
        for name, q in zip(state.joint_names, state.position_rad, strict=True):
            self.rec.log(self.p(f"{bp.ENTITY_JOINTS}/{name}"), rr.Scalars(q))
        if self._urdf_tree is not None:
            values = dict(zip(state.joint_names, state.position_rad, strict=True))
            for joint in self._urdf_tree.joints():
                if joint.name in values and joint.joint_type in ("revolute", "continuous", "prismatic"):
                    self.rec.log(
                        self.p(f"{bp.ENTITY_ARM}/transforms"),
                        joint.compute_transform(values[joint.name], clamp=False),
                    )
        calib = self.calibration
        if (
            calib is not None
            and calib.mount == "hand"
            and calib.T_tool0_from_camera is not None
            and self._robot
        ):
            T = self._robot.fk(np.asarray(state.position_rad), frame="tool0") @ calib.T_tool0_from_camera
            self._log_camera_pose(T)

    def set_robot(self, robot: Any) -> None:
        """A kinematics model for eye-in-hand camera poses (``fk(q, frame)``)."""
        self._robot = robot

    def _log_event(self, event: Event) -> None:
        parts: list[str] = [event.kind]
        if event.placement_id >= 0:
            parts.append(f"placement {event.placement_id}")
        if event.point_id >= 0:
            parts.append(f"point {event.point_id}")
        if all(math.isfinite(v) for v in event.position_base_m):
            parts.append("at (" + ", ".join(f"{v * 1000:.1f}" for v in event.position_base_m) + ") mm")
        if event.text:
            parts.append(event.text)
        level = "WARN" if event.kind == "grasp_result" and "fail" in event.text.lower() else "INFO"
        self.rec.log(self.p(bp.ENTITY_EVENTS), self._rr.TextLog(" · ".join(parts), level=level))

    def log_timing(self, timing: dict[str, str]) -> None:
        """Per-stage latency series from ``grasplog.timing`` (``[[stamp_ns, latency_ns], ...]`` values)."""
        for stage, raw in sorted(timing.items()):
            try:
                series = json.loads(raw)
            except (TypeError, ValueError):
                continue
            if not isinstance(series, list):
                continue
            for item in series:
                if isinstance(item, list) and len(item) == 2:
                    self.rec.set_time(bp.TIMELINE, timestamp=np.datetime64(int(item[0]), "ns"))
                    self.rec.log(
                        self.p(f"{bp.ENTITY_LATENCY}/{stage}"), self._rr.Scalars(float(item[1]) / 1e6)
                    )


def log_session(rec: Any, path: str | Path, *, prefix: str = "") -> SessionLogger:
    """Log every viewable message of the session at ``path`` to ``rec``."""
    from grasplog.progress import progress
    from grasplog.replay.reader import SessionReader

    with SessionReader(path) as reader:
        calib = reader.calibration()
        logger = SessionLogger(rec, prefix=prefix, calibration=calib)
        summaries = reader.topics()
        if topics.ROBOT_DESCRIPTION in summaries:
            for msg in reader.messages([topics.ROBOT_DESCRIPTION]):
                logger.log_urdf(str(msg.value))
                break
        if calib is not None and calib.mount == "hand":
            config = reader.pipeline_config() or {}
            robot_name = str(config.get("pipeline", {}).get("robot", "tm5_900"))
            from grasplog.pipeline.kinematics import load_robot

            logger.set_robot(load_robot(robot_name))
        wanted = [
            t
            for t in (
                topics.COLOR_IMAGE,
                topics.COLOR_COMPRESSED,
                topics.DEPTH_IMAGE,
                topics.DETECTIONS,
                topics.GRASP_CANDIDATES,
                topics.OBJECT_DEPTHS,
                topics.JOINT_STATES,
                topics.EVENTS,
            )
            if t in summaries
        ]
        total = sum(summaries[t].count for t in wanted)
        for msg in progress(reader.messages(wanted), total=total, desc="rerun", unit="msg"):
            logger.log(msg.topic, msg.log_time_ns, msg.value)
        logger.log_timing(reader.metadata().get("grasplog.timing", {}))
    return logger


def _recording(path: str | Path) -> Any:
    import rerun as rr

    # A recording id derived from the file name keeps repeated exports comparable.
    rid = uuid.uuid5(uuid.NAMESPACE_URL, f"grasplog:{Path(path).resolve()}")
    return rr.RecordingStream("grasplog", recording_id=rid)


def view_session(
    session: str | Path,
    *,
    mode: Literal["save", "spawn", "serve"] = "save",
    save_path: str | Path | None = None,
) -> str:
    """Open ``session`` in Rerun: save an .rrd, spawn a viewer, or serve it (Ctrl-C stops).

    Returns one line saying where the recording is.
    """
    if not Path(session).exists():
        msg = f"session {session} does not exist; record one with `grasplog record --demo -o {session}`"
        raise InputError(msg)
    rec = _recording(session)
    blueprint = bp.build_blueprint()
    if mode == "save":
        out = Path(save_path) if save_path else Path(session).with_suffix(".rrd")
        rec.save(out, default_blueprint=blueprint)
        log_session(rec, session)
        rec.flush()
        rec.disconnect()
        return f"wrote {out} (open it with `rerun {out}`)"
    if mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
        log_session(rec, session)
        rec.flush()
        return "sent to a Rerun viewer"
    url = rec.serve_grpc(default_blueprint=blueprint)
    log_session(rec, session)
    rec.flush()
    print(f"serving {session} at {url} (connect with `rerun --connect {url}`; Ctrl-C stops)", flush=True)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.2):
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        rec.disconnect()
    return "server stopped"
