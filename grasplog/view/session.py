"""A session (or a replay) as a Rerun recording with grasplog's blueprint.

Colour with instance segmentation (a ``SegmentationImage`` of class ids with an
``AnnotationContext`` of class names), boxes with class ids (the ground truth's too, when
recorded), grasp rectangles as closed line strips with the target highlighted; depth as
``DepthImage`` with its scale; a 3-D view in ``base_link`` with the pinhole camera, the
point cloud from depth, the arm's URDF meshes driven by the joint states, grasp poses
as transforms and the touched points; time series of joint angles, stage latency and
depth errors; events as text logs. Every message sits on the ``log_time`` timeline.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import uuid
from pathlib import Path
from typing import Any, Literal

import numpy as np

from grasplog import topics
from grasplog.errors import GrasplogError, InputError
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

__all__ = [
    "CLASS_IDS",
    "SessionLogger",
    "grasp_corners_px",
    "log_session",
    "recording_stream",
    "view_session",
]

#: Class id of each subcategory in segmentation images and boxes (0 = background).
CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(SUBCATEGORIES)}

_TARGET_RGBA = (255, 40, 40, 255)
_GRASP_RGBA = (40, 200, 255, 255)
_INFEASIBLE_RGBA = (160, 160, 160, 255)
_TRUTH_RGBA = (60, 230, 60, 255)
#: Every n-th depth pixel (both axes) goes into the point cloud.
_CLOUD_STRIDE = 4
_VIEWED = (
    topics.COLOR_IMAGE,
    topics.COLOR_COMPRESSED,
    topics.DEPTH_IMAGE,
    topics.DETECTIONS,
    topics.ground_truth(topics.DETECTIONS),
    topics.GRASP_CANDIDATES,
    topics.OBJECT_DEPTHS,
    topics.ground_truth(topics.OBJECT_DEPTHS),
    topics.JOINT_STATES,
    topics.EVENTS,
)
#: Frames whose depth-error inputs are awaited at once (inputs of a frame arrive together).
_PENDING_FRAMES = 4
#: What the depth-error series pairs per frame: predicted and true objects and depths.
_DEPTH_ERROR_INPUTS = (
    topics.DETECTIONS,
    topics.ground_truth(topics.DETECTIONS),
    topics.OBJECT_DEPTHS,
    topics.ground_truth(topics.OBJECT_DEPTHS),
)


def grasp_corners_px(grasp: Grasp, *, fx: float) -> np.ndarray[Any, np.dtype[np.float64]]:
    """The grasp rectangle's 4 corners (+ the first again) in pixels, for a closed strip.

    Length = opening width along the closing axis; height = the jaw width; both from
    metres at the grasp depth when the pixel sizes are not recorded.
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
    """Logs decoded session messages to a rerun RecordingStream under ``prefix``.

    Args:
        rec: The RecordingStream.
        prefix: Entity path prefix ('' for one session; ``golden`` / ``candidate`` in a diff).
        calibration: The session's calibration (camera pinholes and pose), or None.
    """

    def __init__(self, rec: Any, *, prefix: str = "", calibration: CameraCalibration | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self.rec = rec
        self.prefix = prefix
        self.calibration = calibration
        self.arm: Any = None
        self._joint_t: list[int] = []
        self._joint_q: dict[str, list[float]] = {}
        self._pending: dict[int, dict[str, Any]] = {}
        self._camera_t: list[int] = []
        self._camera_T: list[np.ndarray[Any, Any]] = []
        labels = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
        labels += [rr.AnnotationInfo(id=i, label=name) for name, i in CLASS_IDS.items()]
        rec.log(self.p(bp.ENTITY_COLOR), rr.AnnotationContext(labels), static=True)
        rec.log(self.p(bp.ENTITY_3D), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if calibration is not None:
            self._log_camera(calibration)

    def p(self, path: str) -> str:
        """``path`` under this logger's prefix."""
        return bp.prefixed(self.prefix, path)

    # ------------------------------------------------------------------ static parts

    def _log_camera(self, calib: CameraCalibration) -> None:
        rr = self._rr
        for entity, k in ((bp.ENTITY_COLOR, calib.color), (bp.ENTITY_DEPTH, calib.depth)):
            self.rec.log(
                self.p(entity),
                rr.Pinhole(
                    image_from_camera=k.K(), resolution=[k.width, k.height], camera_xyz=rr.ViewCoordinates.RDF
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

    def log_robot(self, urdf_text: str, *, robot_name: str, log_time_ns: int) -> None:
        """The arm from its URDF: packaged meshes under ``world/arm/<link>``, posed by FK.

        A warning goes to the events (at ``log_time_ns``) when the arm cannot be drawn
        or the recorded URDF is not the packaged one.
        """
        from grasplog.pipeline.kinematics import load_robot
        from grasplog.view.arm import ArmLogger

        rr = self._rr
        self.rec.set_time(bp.TIMELINE, timestamp=np.datetime64(log_time_ns, "ns"))
        try:
            robot = load_robot(robot_name)
        except GrasplogError as err:
            text = f"arm not drawn: {err}"
            self.rec.log(self.p(bp.ENTITY_EVENTS), rr.TextLog(text, level="WARN"))
            return
        self.arm = ArmLogger(self.rec, robot=robot, urdf_text=urdf_text, entity=self.p(bp.ENTITY_ARM))
        if urdf_text.strip() != robot.urdf_text.strip() or self.arm.missing:
            text = (
                f"/robot_description differs from the packaged {robot_name} model (or names meshes it lacks: "
                f"{', '.join(self.arm.missing) or 'none'}); the arm is posed by the packaged model"
            )
            self.rec.log(self.p(bp.ENTITY_EVENTS), rr.TextLog(text, level="WARN"))

    # ------------------------------------------------------------------ messages

    def log(self, topic: str, log_time_ns: int, value: Any) -> None:
        """Log one decoded message at its log time."""
        if topic == topics.JOINT_STATES and isinstance(value, ArmState):
            self._log_joints(log_time_ns, value)
            return
        self.rec.set_time(bp.TIMELINE, timestamp=np.datetime64(log_time_ns, "ns"))
        if topic in (topics.COLOR_IMAGE, topics.COLOR_COMPRESSED) and isinstance(value, ColorImage):
            self.rec.log(self.p(bp.ENTITY_COLOR), self._rr.Image(value.rgb()))
        elif topic == topics.DEPTH_IMAGE and isinstance(value, DepthImage):
            self._log_depth(value)
        elif topic == topics.DETECTIONS and isinstance(value, DetectionArray):
            self._log_detections(value)
        elif topic == topics.ground_truth(topics.DETECTIONS) and isinstance(value, DetectionArray):
            self._log_boxes(bp.ENTITY_TRUTH_BOXES, value, truth=True)
        elif topic == topics.GRASP_CANDIDATES and isinstance(value, GraspArray):
            self._log_grasps(value)
        elif topic == topics.EVENTS and isinstance(value, Event):
            self._log_event(value)
        if topic in _DEPTH_ERROR_INPUTS and isinstance(value, (DetectionArray, ObjectDepthArray)):
            self._pending.setdefault(value.stamp_ns, {})[topic] = value
            self._log_depth_error(value.stamp_ns)

    def _log_depth_error(self, stamp_ns: int) -> None:
        """Chosen depth − true depth (mm) per true object, once a frame's four inputs are in."""
        from grasplog.replay.analysis import match_truth

        frame = self._pending.get(stamp_ns, {})
        if len(frame) < len(_DEPTH_ERROR_INPUTS):
            # Frames that never complete (a session without ground truth) are not kept for long.
            while len(self._pending) > _PENDING_FRAMES:
                del self._pending[min(self._pending)]
            return
        del self._pending[stamp_ns]
        pred_d, truth_d, depths, truth = (frame[t] for t in _DEPTH_ERROR_INPUTS)
        true_m = {o.instance_id: o.true_depth_m for o in truth.objects}
        for pred_id, gt in sorted(match_truth(pred_d, truth_d).items()):
            obj = next((o for o in depths.objects if o.instance_id == pred_id), None)
            if obj is not None and math.isfinite(obj.depth_m) and math.isfinite(true_m.get(gt, math.nan)):
                self.rec.log(
                    self.p(f"{bp.ENTITY_DEPTH_ERROR}/object_{gt}"),
                    self._rr.Scalars((obj.depth_m - true_m[gt]) * 1000.0),
                )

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
        vs, us = np.nonzero(np.isfinite(z) & (z > 0))
        zz = z[vs, us].astype(np.float64)
        x = (us * _CLOUD_STRIDE - k.cx) / k.fx * zz
        y = (vs * _CLOUD_STRIDE - k.cy) / k.fy * zz
        self.rec.log(self.p(bp.ENTITY_CLOUD), rr.Points3D(np.column_stack([x, y, zz]), radii=0.002))

    def _log_detections(self, dets: DetectionArray) -> None:
        classes = np.zeros((dets.height, dets.width), dtype=np.uint16)
        for det in dets.detections:
            classes[det.mask] = CLASS_IDS.get(det.subcategory, 0)
        self.rec.log(self.p(bp.ENTITY_SEGMENTATION), self._rr.SegmentationImage(classes, opacity=0.5))
        self._log_boxes(bp.ENTITY_BOXES, dets, truth=False)

    def _log_boxes(self, entity: str, dets: DetectionArray, *, truth: bool) -> None:
        rr = self._rr
        if not dets.detections:
            self.rec.log(self.p(entity), rr.Clear(recursive=False))
            return
        boxes = np.array([d.bbox_px for d in dets.detections], dtype=np.float64)
        labels = [
            f"truth {d.instance_id}: {d.class_name or d.subcategory}"
            if truth
            else f"{d.instance_id}: {d.subcategory} {d.score:.2f}"
            for d in dets.detections
        ]
        self.rec.log(
            self.p(entity),
            rr.Boxes2D(
                mins=boxes[:, :2],
                sizes=boxes[:, 2:] - boxes[:, :2],
                class_ids=[CLASS_IDS.get(d.subcategory, 0) for d in dets.detections],
                labels=labels,
                colors=[_TRUTH_RGBA] * len(labels) if truth else None,
            ),
        )

    def _log_grasps(self, grasps: GraspArray) -> None:
        rr = self._rr
        fx = self.calibration.color.fx if self.calibration is not None else 600.0
        strips, colors, labels, radii = [], [], [], []
        self.rec.log(self.p(bp.ENTITY_GRASP_POSES), rr.Clear(recursive=True))
        for g in grasps.grasps:
            strips.append(grasp_corners_px(g, fx=fx))
            is_target = g.instance_id == grasps.target_id
            colors.append(_TARGET_RGBA if is_target else _GRASP_RGBA if g.feasible else _INFEASIBLE_RGBA)
            labels.append(f"{'TARGET ' if is_target else ''}{g.instance_id} {math.degrees(g.angle_rad):.0f}°")
            radii.append(2.5 if is_target else 1.0)
            if g.pose_base is not None:
                name = "target" if is_target else f"object_{g.instance_id}"
                self.rec.log(
                    self.p(f"{bp.ENTITY_GRASP_POSES}/{name}"),
                    rr.Transform3D(
                        translation=g.pose_base.position_m, quaternion=g.pose_base.orientation_xyzw
                    ),
                    rr.TransformAxes3D(0.08 if is_target else 0.04),
                )
        if strips:
            self.rec.log(
                self.p(bp.ENTITY_GRASPS), rr.LineStrips2D(strips, colors=colors, labels=labels, radii=radii)
            )
        else:
            self.rec.log(self.p(bp.ENTITY_GRASPS), rr.Clear(recursive=False))

    def _log_joints(self, log_time_ns: int, state: ArmState) -> None:
        self._joint_t.append(log_time_ns)
        for name, q in zip(state.joint_names, state.position_rad, strict=True):
            self._joint_q.setdefault(name, []).append(float(q))
        arm = self.arm
        if arm is None:
            return
        moved = arm.log_state(log_time_ns, state)
        calib = self.calibration
        if moved and calib is not None and calib.mount == "hand" and calib.T_tool0_from_camera is not None:
            q = arm.joint_vector(state)
            if q is not None:
                self._camera_t.append(log_time_ns)
                self._camera_T.append(arm.fk(q, "tool0") @ calib.T_tool0_from_camera)

    def finish(self) -> None:
        """Send the buffered series: arm link poses, a hand camera's pose, joint angles."""
        rr = self._rr
        if self.arm is not None:
            self.arm.flush()
        if self._camera_t:
            T = np.asarray(self._camera_T)
            self.rec.send_columns(
                self.p(bp.ENTITY_CAMERA),
                indexes=[
                    rr.TimeColumn(bp.TIMELINE, timestamp=np.asarray(self._camera_t, dtype="datetime64[ns]"))
                ],
                columns=rr.Transform3D.columns(translation=T[:, :3, 3], mat3x3=T[:, :3, :3]),
            )
        if not self._joint_t:
            return
        times = np.asarray(self._joint_t, dtype="datetime64[ns]")
        for name, values in sorted(self._joint_q.items()):
            if len(values) != len(times):
                continue
            self.rec.send_columns(
                self.p(f"{bp.ENTITY_JOINTS}/{name}"),
                indexes=[rr.TimeColumn(bp.TIMELINE, timestamp=times)],
                columns=rr.Scalars.columns(scalars=np.asarray(values)),
            )

    def _log_event(self, event: Event) -> None:
        parts: list[str] = [event.kind]
        if event.placement_id >= 0:
            parts.append(f"placement {event.placement_id}")
        if event.point_id >= 0:
            parts.append(f"point {event.point_id}")
        if all(math.isfinite(v) for v in event.pixel_uv):
            parts.append("pixel ({:.1f}, {:.1f})".format(*event.pixel_uv))
        if all(math.isfinite(v) for v in event.position_base_m):
            parts.append("at (" + ", ".join(f"{v * 1000:.1f}" for v in event.position_base_m) + ") mm")
            self.rec.log(
                self.p(f"{bp.ENTITY_TOUCH_POINTS}/p{event.placement_id}_{event.point_id}"),
                self._rr.Points3D([event.position_base_m], radii=0.003, colors=[(255, 200, 0)]),
            )
        if event.text:
            parts.append(event.text)
        failed = event.kind == "grasp_result" and '"success": false' in event.text
        level = "WARN" if failed or event.text.startswith("pipeline error") else "INFO"
        self.rec.log(self.p(bp.ENTITY_EVENTS), self._rr.TextLog(" · ".join(parts), level=level))

    def log_timing(self, timing: dict[str, str], *, at_ns: int) -> int:
        """Per-stage latency from ``grasplog.timing`` as one point per stage at ``at_ns``; returns how many.

        A replay stores each stage's mean (``{"mean_ns": ...}``), a live recording its
        median in ms; neither keeps per-frame values, so each stage gets one point.
        """
        self.rec.set_time(bp.TIMELINE, timestamp=np.datetime64(at_ns, "ns"))
        logged = 0
        for stage, raw in sorted(timing.items()):
            try:
                value = json.loads(raw)
            except (TypeError, ValueError):
                continue
            if isinstance(value, dict) and isinstance(value.get("mean_ns"), (int, float)):
                ms = float(value["mean_ns"]) / 1e6
            elif isinstance(value, (int, float)) and stage not in ("frames", "pipeline_total_ns"):
                ms = float(value)
            else:
                continue
            self.rec.log(self.p(f"{bp.ENTITY_LATENCY}/{stage}"), self._rr.Scalars(ms))
            logged += 1
        return logged


def log_session(
    rec: Any, path: str | Path, *, prefix: str = "", show_progress: bool = False
) -> SessionLogger:
    """Log every viewable message of the session at ``path`` to ``rec`` under ``prefix``."""
    from grasplog.progress import progress
    from grasplog.replay.reader import SessionReader

    with SessionReader(path) as reader:
        calib = reader.calibration()
        logger = SessionLogger(rec, prefix=prefix, calibration=calib)
        summaries = reader.topics()
        robot_name = str((reader.pipeline_config() or {}).get("pipeline", {}).get("robot", "tm5_900"))
        if topics.ROBOT_DESCRIPTION in summaries:
            for msg in reader.messages([topics.ROBOT_DESCRIPTION]):
                logger.log_robot(str(msg.value), robot_name=robot_name, log_time_ns=msg.log_time_ns)
                break
        wanted = [t for t in _VIEWED if t in summaries]
        total = sum(summaries[t].count for t in wanted)
        bar = progress(
            reader.messages(wanted),
            total=total,
            desc="rerun",
            unit="msg",
            enabled=None if show_progress else False,
        )
        for msg in bar:
            logger.log(msg.topic, msg.log_time_ns, msg.value)
        logger.finish()
        logger.log_timing(reader.metadata().get("grasplog.timing", {}), at_ns=reader.end_ns)
    return logger


def recording_stream(key: str) -> Any:
    """A RecordingStream whose id derives from ``key`` and whose only timeline is the session's.

    rerun's own wall-clock ``log_time`` and ``log_tick`` timelines are switched off (the
    session's log time takes the ``log_time`` name), and no wall-clock start time is sent,
    so repeated exports of a session carry the same ids and times.
    """
    import rerun as rr

    rid = uuid.uuid5(uuid.NAMESPACE_URL, f"grasplog:{key}")
    rec = rr.RecordingStream("grasplog", recording_id=rid, send_properties=False)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def _recording(path: str | Path) -> Any:
    return recording_stream(str(Path(path).resolve()))


def view_session(
    session: str | Path,
    *,
    mode: Literal["save", "spawn", "serve"] = "save",
    save_path: str | Path | None = None,
    port: int | None = None,
    show_progress: bool = False,
) -> str:
    """Open ``session`` in Rerun: save an .rrd, spawn a viewer, or serve it over gRPC until SIGINT/SIGTERM.

    ``port`` is the gRPC port of ``serve`` (None = rerun's 9876). Returns one line
    saying where the recording is (``serve`` prints its ``serving ...`` line first).
    """
    if not Path(session).is_file():
        msg = f"session {session} does not exist; record one with `grasplog record --demo -o {session}`"
        raise InputError(msg)
    rec = _recording(session)
    blueprint = bp.build_blueprint()
    try:
        if mode == "save":
            out = Path(save_path) if save_path else Path(session).with_suffix(".rrd")
            rec.save(out, default_blueprint=blueprint)
            log_session(rec, session, show_progress=show_progress)
            rec.flush()
            rec.disconnect()
            return f"wrote {out} (open it with `rerun {out}`)"
        if mode == "spawn":
            rec.spawn(default_blueprint=blueprint)
            log_session(rec, session, show_progress=show_progress)
            rec.flush()
            return "sent to a Rerun viewer"
    except GrasplogError:
        raise
    except (OSError, RuntimeError, ValueError) as err:
        msg = f"rerun could not {mode} the recording of {session}: {err}"
        raise InputError(msg) from err
    return _serve(rec, session, blueprint=blueprint, port=port, show_progress=show_progress)


def _serve(rec: Any, session: str | Path, *, blueprint: Any, port: int | None, show_progress: bool) -> str:
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            url = rec.serve_grpc(grpc_port=port, default_blueprint=blueprint)
        except (OSError, RuntimeError) as err:
            msg = f"cannot serve on port {port or 9876}: {err}; pass another port with --port"
            raise InputError(msg) from err
        log_session(rec, session, show_progress=show_progress)
        rec.flush()
        print(f"serving {session} at {url} (connect with `rerun {url}`; Ctrl-C stops)", flush=True)
        while not stop.wait(0.1):
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        rec.disconnect()
    return "server stopped"
