"""The seed papers' experiment tables computed from recorded sessions: data, positioning, grasps.

Each ``*_table`` function takes :class:`SessionData` (decoded once per session) and
returns a :class:`Table`: a title, column names, rows of plain values and a note saying
what data was missing when the table is empty — a section without its data says so
instead of disappearing. Depth, recognition, timing and health tables live in
:mod:`grasplog.replay.analysis_perception`.

Lengths in tables are millimetres in ``base_link`` unless a column says otherwise.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from grasplog import topics
from grasplog.replay.metrics import mask_iou_matrix, match_frame
from grasplog.types import (
    ArmState,
    CameraCalibration,
    DetectionArray,
    Event,
    Grasp,
    GraspArray,
    ObjectDepthArray,
    TopicHealth,
)

__all__ = [
    "Placement",
    "SessionData",
    "Table",
    "color_name",
    "grasp_summary",
    "grasp_table",
    "load_session",
    "match_truth",
    "placements",
    "positioning_summary",
    "positioning_table",
    "table_point_base",
]

#: Far end of a placement that never ended (ns).
_OPEN_END_NS = 2**62


@dataclass(frozen=True, slots=True)
class Table:
    """A report table: ``rows`` hold str/int/float/bool; ``bold`` marks (row, column) cells."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]
    note: str = ""
    bold: frozenset[tuple[int, int]] = frozenset()


@dataclass(slots=True)
class SessionData:
    """Everything the tables need from one session, decoded once (images are not decoded).

    Per-frame values are keyed by the colour frame's header stamp (ns); events and joint
    states are (log time ns, value) in log-time order. ``truth_colors`` names the colour
    of each true object (``red``, ``light blue``) per frame, as seed 002 labels its rows.
    """

    path: Path
    calibration: CameraCalibration | None
    robot: str
    events: list[tuple[int, Event]] = field(default_factory=list)
    joint_states: list[tuple[int, ArmState]] = field(default_factory=list)
    detections: dict[int, DetectionArray] = field(default_factory=dict)
    truth_detections: dict[int, DetectionArray] = field(default_factory=dict)
    depths: dict[int, ObjectDepthArray] = field(default_factory=dict)
    truth_depths: dict[int, ObjectDepthArray] = field(default_factory=dict)
    grasps: dict[int, GraspArray] = field(default_factory=dict)
    truth_grasps: dict[int, GraspArray] = field(default_factory=dict)
    timing: dict[str, str] = field(default_factory=dict)
    health: dict[str, TopicHealth] = field(default_factory=dict)
    truth_colors: dict[int, dict[int, str]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The session's file name without its suffix."""
        return self.path.name.removesuffix(".mcap")


_BY_STAMP = {
    topics.DETECTIONS: "detections",
    topics.ground_truth(topics.DETECTIONS): "truth_detections",
    topics.OBJECT_DEPTHS: "depths",
    topics.ground_truth(topics.OBJECT_DEPTHS): "truth_depths",
    topics.GRASP_CANDIDATES: "grasps",
    topics.ground_truth(topics.GRASP_CANDIDATES): "truth_grasps",
}


def load_session(path: str | Path) -> SessionData:
    """Decode the topics the tables use from the session at ``path``.

    Joint states are kept only for an eye-in-hand camera (the tables need them to place
    the camera); colour images only to name the colour of each true object.
    """
    from grasplog.replay.reader import SessionReader

    with SessionReader(path) as reader:
        config = reader.pipeline_config() or {}
        calibration = reader.calibration()
        data = SessionData(
            path=Path(path),
            calibration=calibration,
            robot=str(config.get("pipeline", {}).get("robot", "tm5_900")),
            timing=dict(reader.metadata().get("grasplog.timing", {})),
            health=dict(reader.health()),
        )
        present = set(reader.topics())
        want_joints = calibration is not None and calibration.mount == "hand"
        extra = [topics.EVENTS, *([topics.JOINT_STATES] if want_joints else [])]
        if topics.ground_truth(topics.DETECTIONS) in present:
            extra += [topics.COLOR_IMAGE, topics.COLOR_COMPRESSED]
        wanted = [t for t in (*_BY_STAMP, *extra) if t in present]
        colors: dict[int, Any] = {}
        for msg in reader.messages(wanted):
            if msg.topic in (topics.COLOR_IMAGE, topics.COLOR_COMPRESSED):
                colors[msg.value.stamp_ns] = msg.value
            elif msg.topic == topics.EVENTS:
                data.events.append((msg.log_time_ns, msg.value))
            elif msg.topic == topics.JOINT_STATES:
                data.joint_states.append((msg.log_time_ns, msg.value))
            else:
                getattr(data, _BY_STAMP[msg.topic])[msg.value.stamp_ns] = msg.value
    for stamp, truth in data.truth_detections.items():
        image = colors.get(stamp)
        if image is not None and image.pixels.shape[:2] == (truth.height, truth.width):
            rgb = image.rgb()
            data.truth_colors[stamp] = {d.instance_id: color_name(rgb[d.mask]) for d in truth.detections}
    return data


def color_name(rgb: np.ndarray[Any, Any]) -> str:
    """A plain name (``red``, ``light blue``, ``white``) of the median colour of N×3 uint8 RGB pixels."""
    import colorsys

    if len(rgb) == 0:
        return ""
    r, g, b = (float(c) / 255.0 for c in np.median(rgb.reshape(-1, 3), axis=0))
    hue, sat, val = colorsys.rgb_to_hsv(r, g, b)
    if sat < 0.25 or val < 0.15:
        return "black" if val < 0.25 else "white" if val > 0.75 else "grey"
    deg = hue * 360.0
    for upper, name in (
        (15, "red"),
        (40, "orange"),
        (70, "yellow"),
        (165, "green"),
        (200, "light blue"),
        (260, "blue"),
        (340, "purple"),
    ):
        if deg < upper:
            return name
    return "red"


# --------------------------------------------------------------------------- placements


@dataclass(frozen=True, slots=True)
class Placement:
    """One placement from its ``placement_start`` / ``placement_end`` events.

    Attributes:
        placement_id: The events' placement id.
        start_ns, end_ns: Event stamps (ns); an open placement ends far in the future.
        info: The start event's JSON text, parsed (``{}`` when it is not JSON).
        grasp_result: The ``grasp_result`` event's JSON, parsed (None without one).
    """

    placement_id: int
    start_ns: int
    end_ns: int
    info: dict[str, Any]
    grasp_result: dict[str, Any] | None = None

    @property
    def part(self) -> str:
        return str(self.info.get("part", ""))

    @property
    def objects(self) -> tuple[str, ...]:
        return tuple(str(o) for o in self.info.get("objects", ()))

    @property
    def surface_height_m(self) -> float:
        """Height of the touched surface above the table (m): the calibration square's top."""
        value = self.info.get("height_m", 0.0)
        return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else 0.0


def _json(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text) if text else {}
    except ValueError:
        return {"text": text}
    return value if isinstance(value, dict) else {"text": text}


def placements(data: SessionData) -> list[Placement]:
    """Every placement of the session, by id."""
    starts: dict[int, tuple[int, dict[str, Any]]] = {}
    results: dict[int, dict[str, Any]] = {}
    spans: dict[int, tuple[int, int, dict[str, Any]]] = {}
    for t, e in data.events:
        stamp = e.stamp_ns or t
        if e.kind == "placement_start":
            starts[e.placement_id] = (stamp, _json(e.text))
        elif e.kind == "placement_end" and e.placement_id in starts:
            start, info = starts.pop(e.placement_id)
            spans[e.placement_id] = (start, stamp, info)
        elif e.kind == "grasp_result":
            results[e.placement_id] = _json(e.text)
    for pid, (start, info) in starts.items():
        spans[pid] = (start, _OPEN_END_NS, info)
    return [
        Placement(pid, start, end, info, results.get(pid))
        for pid, (start, end, info) in sorted(spans.items())
    ]


# --------------------------------------------------------------------------- geometry


def _state_at(data: SessionData, at_ns: int) -> ArmState | None:
    state = data.joint_states[0][1] if data.joint_states else None
    for t, s in data.joint_states:
        if t > at_ns:
            break
        state = s
    return state


def _T_base_from_camera(data: SessionData, at_ns: int) -> np.ndarray[Any, Any] | None:  # noqa: N802
    """The colour camera's pose in base_link at ``at_ns`` (FK of the joint states for a hand camera)."""
    calib = data.calibration
    if calib is None:
        return None
    if calib.mount != "hand":
        return calib.T_base_from_camera()
    state = _state_at(data, at_ns)
    if calib.T_tool0_from_camera is None or state is None:
        return None
    from grasplog.pipeline.kinematics import load_robot

    robot = load_robot(data.robot)
    by_name = dict(zip(state.joint_names, state.position_rad, strict=False))
    if not all(n in by_name for n in robot.joint_names):
        return None
    q = np.array([by_name[n] for n in robot.joint_names])
    T: np.ndarray[Any, Any] = robot.fk(q, frame="tool0") @ calib.T_tool0_from_camera
    return T


def table_point_base(
    data: SessionData, u: float, v: float, *, at_ns: int, height_m: float = 0.0
) -> np.ndarray[Any, Any] | None:
    """Where the ray through colour pixel (u, v) meets the plane ``world z = height_m``, in base_link (m).

    The pixel is undistorted first; the camera pose is the fixed extrinsics or, for a
    hand camera, FK of the latest joint state at ``at_ns``. None without the extrinsics
    or when the ray is parallel to (or points away from) the plane.
    """
    from grasplog.pipeline.geometry import undistort_pixels

    calib = data.calibration
    T_bc = _T_base_from_camera(data, at_ns)
    if calib is None or T_bc is None or calib.T_base_from_world is None:
        return None
    k = calib.color
    uu, vv = undistort_pixels(np.array([[u, v]]), k)[0]
    direction = T_bc[:3, :3] @ np.array([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, 1.0])
    origin = T_bc[:3, 3]
    T_bw = calib.T_base_from_world
    normal = T_bw[:3, 2]
    plane_point = T_bw[:3, 3] + height_m * normal
    denom = float(normal @ direction)
    if abs(denom) < 1e-12:
        return None
    s = float(normal @ (plane_point - origin)) / denom
    return np.asarray(origin + s * direction) if s > 0 else None


# --------------------------------------------------------------------------- positioning


def _positioning_rows(data: SessionData) -> list[tuple[int, int, np.ndarray[Any, Any], np.ndarray[Any, Any]]]:
    height = {p.placement_id: p.surface_height_m for p in placements(data)}
    rows = []
    for t, e in data.events:
        if e.kind != "touch_point" or not all(math.isfinite(c) for c in (*e.pixel_uv, *e.position_base_m)):
            continue
        computed = table_point_base(
            data, e.pixel_uv[0], e.pixel_uv[1], at_ns=t, height_m=height.get(e.placement_id, 0.0)
        )
        if computed is not None:
            rows.append((e.placement_id, e.point_id, computed, np.asarray(e.position_base_m)))
    return rows


def positioning_table(data: SessionData) -> Table:
    """Seed 000 Tables 2-4: per touched point, computed vs measured position and error (mm, base_link).

    Computed = the touched pixel's ray meeting the touched surface (the calibration
    square's top, ``height_m`` of its placement); error = measured − computed.
    """
    cols = (
        "placement",
        "point",
        "computed x",
        "computed y",
        "computed z",
        "measured x",
        "measured y",
        "measured z",
        "err x",
        "err y",
        "err z",
        "err",
    )
    rows = []
    for placement, point, computed, measured in _positioning_rows(data):
        err = (measured - computed) * 1000.0
        rows.append(
            (
                placement,
                point,
                *(round(float(c) * 1000, 2) for c in computed),
                *(round(float(m) * 1000, 2) for m in measured),
                *(round(float(e), 3) for e in err),
                round(float(np.linalg.norm(err)), 3),
            )
        )
    note = (
        ""
        if rows
        else "no touch_point events with both a pixel and a measured position, or no camera → base extrinsics"
    )
    return Table("Positioning per placement (mm, base_link)", cols, tuple(rows), note)


def positioning_summary(data: SessionData) -> Table:
    """Per-placement mean, max and RMS of the Euclidean touch-point error (mm)."""
    per: dict[int, list[float]] = defaultdict(list)
    for placement, _, computed, measured in _positioning_rows(data):
        per[placement].append(float(np.linalg.norm(measured - computed)) * 1000.0)
    rows = tuple(
        (
            p,
            len(v),
            round(float(np.mean(v)), 3),
            round(float(np.max(v)), 3),
            round(float(np.sqrt(np.mean(np.square(v)))), 3),
        )
        for p, v in sorted(per.items())
    )
    return Table(
        "Positioning error per placement (mm)",
        ("placement", "points", "mean", "max", "RMS"),
        rows,
        "" if rows else "no touch points with a measured position",
    )


# --------------------------------------------------------------------------- matching


def match_truth(pred: DetectionArray, truth: DetectionArray, *, threshold: float = 0.5) -> dict[int, int]:
    """Predicted instance id → ground-truth instance id, COCO greedy matching at mask IoU ≥ threshold."""
    iou = mask_iou_matrix([d.mask for d in pred.detections], [d.mask for d in truth.detections])
    match = match_frame(iou, [d.score for d in pred.detections], threshold=threshold)
    return {
        pred.detections[i].instance_id: truth.detections[j].instance_id
        for i, j in enumerate(match.pred_to_truth)
        if j >= 0
    }


# --------------------------------------------------------------------------- grasps


@dataclass(frozen=True, slots=True)
class _GraspRecord:
    placement: Placement
    frames: int
    target: Grasp | None
    truth: Grasp | None
    label: str
    cornell_hits: int
    cornell_graded: int

    @property
    def error_mm(self) -> np.ndarray[Any, Any] | None:
        t, g = self.target, self.truth
        if t is None or g is None or t.pose_base is None or g.pose_base is None:
            return None
        err: np.ndarray[Any, Any] = (
            np.asarray(t.pose_base.position_m) - np.asarray(g.pose_base.position_m)
        ) * 1000.0
        return err

    @property
    def grip(self) -> str:
        result = self.placement.grasp_result
        if result is None or "success" not in result:
            return ""
        return "yes" if result["success"] else f"no ({result.get('reason', '')})"


def _grasp_records(data: SessionData) -> list[_GraspRecord]:
    from grasplog.pipeline.cornell import cornell_match_any

    out = []
    for p in placements(data):
        if p.part == "calibration":
            continue
        stamps = [s for s in sorted(data.grasps) if p.start_ns <= s <= p.end_ns]
        if not stamps:
            continue
        hits = graded = 0
        for s in stamps:
            target = data.grasps[s].target()
            truth_g, truth_d, pred_d = (
                data.truth_grasps.get(s),
                data.truth_detections.get(s),
                data.detections.get(s),
            )
            if target is None or truth_g is None or truth_d is None or pred_d is None:
                continue
            gt_id = match_truth(pred_d, truth_d).get(target.instance_id)
            graded += 1
            hits += cornell_match_any(target, [g for g in truth_g.grasps if g.instance_id == gt_id])
        last = stamps[-1]
        target = data.grasps[last].target()
        truth, label = None, "/".join(sorted(set(p.objects))) or "?"
        truth_g, truth_d, pred_d = (
            data.truth_grasps.get(last),
            data.truth_detections.get(last),
            data.detections.get(last),
        )
        if target is not None and truth_g is not None and truth_d is not None and pred_d is not None:
            gt_id = match_truth(pred_d, truth_d).get(target.instance_id)
            # The truth's preferred grasp of the object comes first.
            truth = next((g for g in truth_g.grasps if g.instance_id == gt_id), None)
            det = next((d for d in truth_d.detections if d.instance_id == gt_id), None)
            if det is not None and det.class_name:
                label = det.class_name
        out.append(_GraspRecord(p, len(stamps), target, truth, label, hits, graded))
    return out


def _mm(value: float) -> float:
    return round(value * 1000, 1) if math.isfinite(value) else math.nan


def grasp_table(data: SessionData) -> Table:
    """Seed 000 Tables 5-12: per object placement, the target grasp vs the ground truth's (mm, base_link).

    ``err`` is the Euclidean distance between the target's grasp point and the truth's
    preferred grasp point of the matched object; ``Cornell`` counts the frames whose
    target matches any true grasp rectangle of that object; ``grip`` is the arm's result.
    """
    cols = (
        "placement",
        "object",
        "frames",
        "category",
        "x",
        "y",
        "z",
        "truth x",
        "truth y",
        "truth z",
        "err",
        "angle deg",
        "width",
        "feasible",
        "Cornell",
        "grip",
    )
    rows: list[tuple[Any, ...]] = []
    for r in _grasp_records(data):
        t = r.target
        if t is None:
            rows.append((r.placement.placement_id, r.label, r.frames, "no target", *([""] * 11), r.grip))
            continue
        pos = t.pose_base.position_m if t.pose_base is not None else (math.nan,) * 3
        truth = r.truth.pose_base.position_m if r.truth is not None and r.truth.pose_base else (math.nan,) * 3
        err = r.error_mm
        rows.append(
            (
                r.placement.placement_id,
                r.label,
                r.frames,
                t.subcategory,
                *(_mm(c) for c in pos),
                *(_mm(c) for c in truth),
                round(float(np.linalg.norm(err)), 1) if err is not None else math.nan,
                round(math.degrees(t.angle_rad), 1),
                round(t.width_m * 1000, 1),
                t.feasible,
                f"{r.cornell_hits}/{r.cornell_graded}" if r.cornell_graded else "no truth",
                r.grip,
            )
        )
    note = "" if rows else "no object placements with grasp candidates in this session"
    return Table("Grasps per object placement (mm, base_link)", cols, tuple(rows), note)


def grasp_summary(data: SessionData) -> Table:
    """Seed 000 Tables 13-15: per object, mean grasp-point error, Cornell success and grips."""
    per: dict[str, list[_GraspRecord]] = defaultdict(list)
    for r in _grasp_records(data):
        per[r.label].append(r)
    rows = []
    for label, records in sorted(per.items()):
        errs = [float(np.linalg.norm(e)) for e in (r.error_mm for r in records) if e is not None]
        graded = sum(r.cornell_graded for r in records)
        hits = sum(r.cornell_hits for r in records)
        grips = [r for r in records if r.grip]
        rows.append(
            (
                label,
                len(records),
                round(float(np.mean(errs)), 1) if errs else math.nan,
                round(float(np.max(errs)), 1) if errs else math.nan,
                f"{hits}/{graded} ({100 * hits / graded:.0f} %)" if graded else "no truth",
                f"{sum(r.grip == 'yes' for r in grips)}/{len(grips)}" if grips else "-",
            )
        )
    return Table(
        "Grasps per object (mm)",
        ("object", "placements", "mean err", "max err", "Cornell success", "grips"),
        tuple(rows),
        "" if rows else "no object placements with grasp candidates in this session",
    )
