"""The seed papers' experiment tables computed from recorded sessions.

Each ``*_table`` function takes :class:`SessionData` (decoded once per session) and
returns a :class:`Table`: a title, column names, rows of plain values and a note saying
what data was missing when the table is empty — a section without its data says so
instead of disappearing.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from grasplog import topics
from grasplog.replay.metrics import average_precision, mask_iou_matrix, match_frame
from grasplog.types import (
    ArmState,
    CameraCalibration,
    DetectionArray,
    Event,
    GraspArray,
    ObjectDepthArray,
    TopicHealth,
)

__all__ = [
    "SessionData",
    "Table",
    "depth_imputation_table",
    "grasp_table",
    "health_table",
    "imputation_method_summary",
    "load_session",
    "positioning_summary",
    "positioning_table",
    "recognition_table",
    "timing_table",
]


@dataclass(frozen=True, slots=True)
class Table:
    """A report table: ``rows`` hold str/int/float; ``bold`` marks (row, column) cells."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]
    note: str = ""
    bold: frozenset[tuple[int, int]] = frozenset()


@dataclass(slots=True)
class SessionData:
    """Everything the tables need from one session, decoded once."""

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

    @property
    def name(self) -> str:
        return self.path.stem


_BY_STAMP = {
    topics.DETECTIONS: "detections",
    topics.ground_truth(topics.DETECTIONS): "truth_detections",
    topics.OBJECT_DEPTHS: "depths",
    topics.ground_truth(topics.OBJECT_DEPTHS): "truth_depths",
    topics.GRASP_CANDIDATES: "grasps",
    topics.ground_truth(topics.GRASP_CANDIDATES): "truth_grasps",
}


def load_session(path: str | Path) -> SessionData:
    """Decode the topics the tables use (images are not decoded)."""
    from grasplog.replay.reader import SessionReader

    with SessionReader(path) as reader:
        config = reader.pipeline_config() or {}
        data = SessionData(
            path=Path(path),
            calibration=reader.calibration(),
            robot=str(config.get("pipeline", {}).get("robot", "tm5_900")),
            timing=dict(reader.metadata().get("grasplog.timing", {})),
            health=dict(reader.health()),
        )
        present = set(reader.topics())
        wanted = [t for t in (*_BY_STAMP, topics.EVENTS, topics.JOINT_STATES) if t in present]
        for msg in reader.messages(wanted):
            if msg.topic == topics.EVENTS:
                data.events.append((msg.log_time_ns, msg.value))
            elif msg.topic == topics.JOINT_STATES:
                data.joint_states.append((msg.log_time_ns, msg.value))
            else:
                getattr(data, _BY_STAMP[msg.topic])[msg.value.stamp_ns] = msg.value
    return data


# --------------------------------------------------------------------------- geometry


def _ray_base(
    data: SessionData, u: float, v: float, at_ns: int
) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]] | None:
    """Camera centre and ray direction through pixel (u, v) in base_link, or None."""
    calib = data.calibration
    if calib is None:
        return None
    if calib.mount == "fixed":
        T = calib.T_base_from_camera()
    else:
        if calib.T_tool0_from_camera is None or not data.joint_states:
            return None
        from grasplog.pipeline.kinematics import load_robot

        state = data.joint_states[0][1]
        for t, s in data.joint_states:
            if t > at_ns:
                break
            state = s
        T = (
            load_robot(data.robot).fk(np.asarray(state.position_rad), frame="tool0")
            @ calib.T_tool0_from_camera
        )
    if T is None:
        return None
    k = calib.color
    d_cam = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
    return T[:3, 3], T[:3, :3] @ d_cam


def _table_point_base(data: SessionData, u: float, v: float, at_ns: int) -> np.ndarray[Any, Any] | None:
    """Where the ray through (u, v) meets the table plane (world z = 0), in base_link."""
    calib = data.calibration
    ray = _ray_base(data, u, v, at_ns)
    if ray is None or calib is None or calib.T_base_from_world is None:
        return None
    origin, direction = ray
    T_bw = calib.T_base_from_world
    normal, plane_point = T_bw[:3, 2], T_bw[:3, 3]
    denom = float(normal @ direction)
    if abs(denom) < 1e-9:
        return None
    s = float(normal @ (plane_point - origin)) / denom
    return np.asarray(origin + s * direction)


# --------------------------------------------------------------------------- positioning


def _positioning_rows(data: SessionData) -> list[tuple[int, int, np.ndarray[Any, Any], np.ndarray[Any, Any]]]:
    rows = []
    for t, e in data.events:
        if e.kind != "touch_point" or not all(math.isfinite(c) for c in (*e.pixel_uv, *e.position_base_m)):
            continue
        computed = _table_point_base(data, e.pixel_uv[0], e.pixel_uv[1], t)
        if computed is None:
            continue
        rows.append((e.placement_id, e.point_id, computed, np.asarray(e.position_base_m)))
    return rows


def positioning_table(data: SessionData) -> Table:
    """Seed 000 Tables 2-4: computed vs measured touch points per placement (mm)."""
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
                *(round(float(e), 2) for e in err),
                round(float(np.linalg.norm(err)), 2),
            )
        )
    note = (
        ""
        if rows
        else "no touch_point events with pixel and measured position, or no camera → base calibration in this session"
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
            round(float(np.mean(v)), 2),
            round(float(np.max(v)), 2),
            round(float(np.sqrt(np.mean(np.square(v)))), 2),
        )
        for p, v in sorted(per.items())
    )
    return Table(
        "Positioning error per placement (mm)",
        ("placement", "points", "mean", "max", "RMS"),
        rows,
        "" if rows else "no touch points",
    )


# --------------------------------------------------------------------------- matching


def _match_truth(pred: DetectionArray, truth: DetectionArray, *, threshold: float = 0.5) -> dict[int, int]:
    """Predicted instance id → ground-truth instance id at mask IoU ≥ threshold."""
    iou = mask_iou_matrix([d.mask for d in pred.detections], [d.mask for d in truth.detections])
    match = match_frame(iou, [d.score for d in pred.detections], threshold=threshold)
    return {
        pred.detections[i].instance_id: truth.detections[j].instance_id
        for i, j in enumerate(match.pred_to_truth)
        if j >= 0
    }


def _placements(data: SessionData) -> list[tuple[int, int, int, str]]:
    """(placement id, start ns, end ns, text) from placement_start/placement_end events."""
    starts: dict[int, tuple[int, str]] = {}
    out = []
    for t, e in data.events:
        if e.kind == "placement_start":
            starts[e.placement_id] = (e.stamp_ns or t, e.text)
        elif e.kind == "placement_end" and e.placement_id in starts:
            start, text = starts.pop(e.placement_id)
            out.append((e.placement_id, start, e.stamp_ns or t, text))
    out.extend((p, s, 2**62, text) for p, (s, text) in starts.items())
    return sorted(out)


def grasp_table(data: SessionData) -> Table:
    """Seed 000 Tables 5-15: the target grasp per object placement, Cornell success vs truth."""
    from grasplog.pipeline.cornell import cornell_match

    cols = (
        "placement",
        "objects",
        "frames",
        "target",
        "category",
        "x mm",
        "y mm",
        "z mm",
        "angle deg",
        "width mm",
        "feasible",
        "Cornell success",
    )
    rows: list[tuple[Any, ...]] = []
    for placement, start, end, text in _placements(data):
        stamps = [s for s in sorted(data.grasps) if start <= s <= end]
        if not stamps:
            continue
        successes, graded = 0, 0
        last = data.grasps[stamps[-1]]
        for s in stamps:
            grasps = data.grasps[s]
            target = grasps.target()
            truth_g, truth_d, pred_d = (
                data.truth_grasps.get(s),
                data.truth_detections.get(s),
                data.detections.get(s),
            )
            if target is None or truth_g is None or truth_d is None or pred_d is None:
                continue
            gt_id = _match_truth(pred_d, truth_d).get(target.instance_id)
            graded += 1
            candidates = [g for g in truth_g.grasps if g.instance_id == gt_id]
            successes += any(cornell_match(target, g) for g in candidates)
        target = last.target()
        if target is None:
            rows.append((placement, text, len(stamps), "-", "-", "", "", "", "", "", "", ""))
            continue
        pos = target.pose_base.position_m if target.pose_base is not None else (math.nan,) * 3
        rate = f"{successes}/{graded}" if graded else "no truth"
        rows.append(
            (
                placement,
                text,
                len(stamps),
                target.instance_id,
                f"{target.category}/{target.subcategory}",
                *(round(c * 1000, 1) for c in pos),
                round(math.degrees(target.angle_rad), 1),
                round(target.width_m * 1000, 1),
                target.feasible,
                rate,
            )
        )
    note = "" if rows else "no placement events with grasp candidates in this session"
    return Table("Grasps per object placement (base_link)", cols, tuple(rows), note)


# --------------------------------------------------------------------------- depth


def _depth_records(
    data: SessionData,
) -> list[tuple[int, str, float, dict[str, float], tuple[float, float], int]]:
    """(gt id, label, true depth, method → estimate, grasp centre, stamp) per matched object and frame."""
    out = []
    for stamp, depths in sorted(data.depths.items()):
        truth = data.truth_depths.get(stamp)
        pred_d, truth_d = data.detections.get(stamp), data.truth_detections.get(stamp)
        if truth is None or pred_d is None or truth_d is None:
            continue
        matches = _match_truth(pred_d, truth_d)
        true_by_id = {o.instance_id: o.depth_m for o in truth.objects}
        labels = {d.instance_id: d.class_name or d.subcategory for d in truth_d.detections}
        grasps = data.grasps.get(stamp)
        for obj in depths.objects:
            gt = matches.get(obj.instance_id)
            if gt is None or gt not in true_by_id:
                continue
            grasp = (
                next((g for g in grasps.grasps if g.instance_id == obj.instance_id), None) if grasps else None
            )
            center = grasp.center_px if grasp is not None else (math.nan, math.nan)
            out.append((gt, labels.get(gt, str(gt)), true_by_id[gt], dict(obj.methods), center, stamp))
    return out


def depth_imputation_table(data: SessionData) -> Table:
    """Seed 002 Table 5: per object the real distance and each method's estimate and error %."""
    records = _depth_records(data)
    if not records:
        return Table(
            "Depth imputation (seed 002 Table 5)",
            ("object",),
            (),
            "needs /perception/object_depths with /ground_truth/perception/object_depths and detections to match them",
        )
    methods = list(records[0][3])
    per: dict[tuple[int, str], list[tuple[float, dict[str, float]]]] = defaultdict(list)
    for gt, label, true_m, est, _, _ in records:
        per[(gt, label)].append((true_m, est))
    cols = ["object", "real mm"]
    for m in methods:
        cols += [f"{m} mm", f"{m} err %"]
    rows: list[tuple[Any, ...]] = []
    bold: set[tuple[int, int]] = set()
    for r, ((gt, label), items) in enumerate(sorted(per.items())):
        true_mm = float(np.mean([t for t, _ in items])) * 1000
        row: list[Any] = [f"{label} #{gt}", round(true_mm, 1)]
        errs = []
        for m in methods:
            vals = [e[m] for _, e in items if math.isfinite(e.get(m, math.nan))]
            est_mm = float(np.mean(vals)) * 1000 if vals else math.nan
            err = abs(est_mm - true_mm) / true_mm * 100 if vals and true_mm else math.nan
            errs.append(err)
            row += [round(est_mm, 1), round(err, 3)]
        finite = [e for e in errs if math.isfinite(e)]
        if finite:
            best = min(finite)
            bold.update((r, 3 + 2 * i) for i, e in enumerate(errs) if e == best)
        rows.append(tuple(row))
    return Table("Depth imputation (seed 002 Table 5)", tuple(cols), tuple(rows), bold=frozenset(bold))


def imputation_method_summary(data: SessionData) -> Table:
    """Average error per method, and its downstream effect on the grasp position (mm)."""
    records = _depth_records(data)
    if not records:
        return Table(
            "Imputation methods: average error", ("method",), (), "no matched object depths with ground truth"
        )
    calib = data.calibration
    methods = list(records[0][3])
    rows = []
    for m in methods:
        errs, pos_errs = [], []
        for _, _, true_m, est, (u, v), _ in records:
            value = est.get(m, math.nan)
            if not math.isfinite(value):
                continue
            errs.append(abs(value - true_m) / true_m * 100)
            if calib is not None and math.isfinite(u):
                k = calib.color
                ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
                pos_errs.append(float(np.linalg.norm(ray * (value - true_m))) * 1000)
        rows.append(
            (
                m,
                len(errs),
                round(float(np.mean(errs)), 3) if errs else math.nan,
                round(float(np.mean(pos_errs)), 2) if pos_errs else math.nan,
            )
        )
    best = min((r[2] for r in rows if math.isfinite(r[2])), default=math.nan)
    bold = frozenset((i, 2) for i, r in enumerate(rows) if r[2] == best)
    return Table(
        "Imputation methods: average error",
        ("method", "objects", "mean err %", "grasp position err mm"),
        tuple(rows),
        bold=bold,
    )


# --------------------------------------------------------------------------- recognition


def _recognition(data: SessionData) -> tuple[dict[str, tuple[int, int, list[float]]], float]:
    per: dict[str, tuple[int, int, list[float]]] = {}
    frames = []
    for stamp, truth in sorted(data.truth_detections.items()):
        pred = data.detections.get(stamp)
        if pred is None:
            continue
        iou = mask_iou_matrix([d.mask for d in pred.detections], [d.mask for d in truth.detections])
        scores = [d.score for d in pred.detections]
        frames.append((iou, scores))
        match = match_frame(iou, scores, threshold=0.5)
        for j, t in enumerate(truth.detections):
            key = t.class_name or t.subcategory
            n, hit, sc = per.get(key, (0, 0, []))
            i = next((i for i, jj in enumerate(match.pred_to_truth) if jj == j), -1)
            ok = i >= 0 and pred.detections[i].subcategory == t.subcategory
            per[key] = (n + 1, hit + int(ok), [*sc, scores[i]] if ok else sc)
    return per, average_precision(frames, threshold=0.5) if frames else math.nan


def recognition_table(sessions: Sequence[SessionData]) -> Table:
    """Seed 002 Tables 2 and 4: per class recognition rate (mean score), one column per session."""
    results = [_recognition(s) for s in sessions]
    classes = sorted({c for per, _ in results for c in per})
    if not classes:
        return Table(
            "Recognition",
            ("class",),
            (),
            "needs /perception/detections and /ground_truth/perception/detections",
        )
    cols = ["class"]
    for s in sessions:
        cols += [f"{s.name} rate", f"{s.name} score"]
    rows = []
    for c in classes:
        row: list[Any] = [c]
        for per, _ in results:
            n, hit, sc = per.get(c, (0, 0, []))
            row += [
                f"{hit}/{n} ({100 * hit / n:.0f} %)" if n else "-",
                round(float(np.mean(sc)), 3) if sc else "-",
            ]
        rows.append(tuple(row))
    ap_row: list[Any] = ["mask AP50 (all)"]
    for _, ap in results:
        ap_row += [round(ap, 3) if math.isfinite(ap) else "-", ""]
    rows.append(tuple(ap_row))
    return Table("Recognition (mask IoU ≥ 0.5, class must match)", tuple(cols), tuple(rows))


# --------------------------------------------------------------------------- timing, health


def timing_table(data: SessionData) -> Table:
    """Per-stage latency (ms) from ``grasplog.timing``."""
    rows = []
    for stage, raw in sorted(data.timing.items()):
        try:
            value = json.loads(raw)
        except (TypeError, ValueError):
            continue
        series = (
            [float(v[1]) if isinstance(v, list) else float(v) for v in value]
            if isinstance(value, list)
            else []
        )
        if isinstance(value, dict) and "median_ns" in value:
            rows.append(
                (
                    stage,
                    value.get("count", ""),
                    round(float(value["median_ns"]) / 1e6, 3),
                    round(float(value.get("p95_ns", math.nan)) / 1e6, 3),
                )
            )
        elif series:
            arr = np.asarray(series) / 1e6
            rows.append(
                (stage, len(series), round(float(np.median(arr)), 3), round(float(np.percentile(arr, 95)), 3))
            )
    return Table(
        "Stage latency (ms)",
        ("stage", "frames", "median", "p95"),
        tuple(rows),
        "" if rows else "no grasplog.timing metadata in this session",
    )


def health_table(data: SessionData) -> Table:
    """Messages received, written, dropped and gaps per topic."""
    rows = tuple(
        (h.topic, h.received, h.written, h.dropped, h.gaps, round(h.max_gap_ns / 1e6, 1))
        for h in sorted(data.health.values(), key=lambda h: h.topic)
    )
    return Table(
        "Recorder health",
        ("topic", "received", "written", "dropped", "gaps", "max gap ms"),
        rows,
        "" if rows else "no recorder health in this session",
    )
