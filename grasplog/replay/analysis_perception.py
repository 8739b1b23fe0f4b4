"""Report tables of perception and of the run: depth imputation, recognition, timing, health.

Depth (seed 002 Table 5) and recognition (seed 002 Tables 2 and 4) need the synthetic
cell's ground truth (``/ground_truth/...``) next to the pipeline's outputs; predicted
objects are paired with the true ones by COCO greedy matching at mask IoU ≥ 0.5.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grasplog.replay.analysis import SessionData, Table, match_truth, placements
from grasplog.replay.metrics import COCO_THRESHOLDS, average_precision, mask_iou_matrix, match_frame

__all__ = [
    "depth_imputation_table",
    "health_table",
    "imputation_method_summary",
    "recognition_table",
    "timing_table",
]

_SEED_METHODS = ("skip", "delete", "mean", "median", "mode")


@dataclass(frozen=True, slots=True)
class _DepthRecord:
    """One matched object on one frame: true depth (m), every method's estimate (m), grasp centre (px)."""

    placement_id: int
    truth_id: int
    label: str
    true_m: float
    estimates: dict[str, float]
    center_px: tuple[float, float]


def _depth_records(data: SessionData) -> list[_DepthRecord]:
    spans = [(p.placement_id, p.start_ns, p.end_ns) for p in placements(data)]
    out = []
    for stamp, depths in sorted(data.depths.items()):
        truth = data.truth_depths.get(stamp)
        pred_d, truth_d = data.detections.get(stamp), data.truth_detections.get(stamp)
        if truth is None or pred_d is None or truth_d is None:
            continue
        pid = next((p for p, s, e in spans if s <= stamp <= e), -1)
        matches = match_truth(pred_d, truth_d)
        true_by_id = {o.instance_id: o.true_depth_m for o in truth.objects if math.isfinite(o.true_depth_m)}
        named = data.truth_colors.get(stamp, {})
        labels = {
            d.instance_id: f"{named.get(d.instance_id, '')} {d.class_name or d.subcategory}".strip()
            for d in truth_d.detections
        }
        grasps = data.grasps.get(stamp)
        for obj in depths.objects:
            gt = matches.get(obj.instance_id)
            if gt is None or gt not in true_by_id:
                continue
            grasp = (
                next((g for g in grasps.grasps if g.instance_id == obj.instance_id), None) if grasps else None
            )
            center = grasp.center_px if grasp is not None else (math.nan, math.nan)
            out.append(
                _DepthRecord(pid, gt, labels.get(gt, str(gt)), true_by_id[gt], dict(obj.methods), center)
            )
    return out


def _methods(records: Sequence[_DepthRecord]) -> list[str]:
    seen: dict[str, None] = {}
    for r in records:
        seen.update(dict.fromkeys(r.estimates))
    return sorted(
        seen, key=lambda m: (_SEED_METHODS.index(m) if m in _SEED_METHODS else len(_SEED_METHODS), m)
    )


def _error_pct(estimate_m: float, true_m: float) -> float:
    return abs(estimate_m - true_m) / true_m * 100.0 if math.isfinite(estimate_m) and true_m > 0 else math.nan


def depth_imputation_table(data: SessionData) -> Table:
    """Seed 002 Table 5: per object the real distance, each seed method's mean and error % (best in bold).

    One row per object and placement (frames of a placement averaged), then the average
    error per method. Distances in mm along the optical axis.
    """
    title = "Depth imputation (seed 002 Table 5, mm)"
    records = _depth_records(data)
    methods = [m for m in _methods(records) if m in _SEED_METHODS]
    if not records or not methods:
        note = "needs /perception/object_depths with the seed's methods, /ground_truth/perception/object_depths and detections to match them"
        return Table(title, ("object",), (), note)
    per: dict[tuple[int, int, str], list[_DepthRecord]] = defaultdict(list)
    for r in records:
        per[(r.placement_id, r.truth_id, r.label)].append(r)
    cols = ["object", "real"]
    for m in methods:
        cols += [f"{m} mean", f"{m} error %"]
    rows: list[tuple[Any, ...]] = []
    bold: set[tuple[int, int]] = set()
    all_errs: dict[str, list[float]] = defaultdict(list)
    for (pid, gt, label), items in sorted(per.items()):
        true_m = float(np.mean([r.true_m for r in items]))
        row: list[Any] = [f"P{pid} {label} #{gt}", round(true_m * 1000, 1)]
        errs = []
        for m in methods:
            vals = [r.estimates[m] for r in items if math.isfinite(r.estimates.get(m, math.nan))]
            est = float(np.mean(vals)) if vals else math.nan
            err = _error_pct(est, true_m)
            errs.append(err)
            if math.isfinite(err):
                all_errs[m].append(err)
            row += [
                round(est * 1000, 1) if vals else math.nan,
                round(err, 2) if math.isfinite(err) else math.nan,
            ]
        _bold_best(bold, len(rows), errs)
        rows.append(tuple(row))
    avg = [float(np.mean(all_errs[m])) if all_errs[m] else math.nan for m in methods]
    avg_row: list[Any] = ["Avg. error %", ""]
    for a in avg:
        avg_row += ["", round(a, 2) if math.isfinite(a) else math.nan]
    _bold_best(bold, len(rows), avg)
    rows.append(tuple(avg_row))
    return Table(title, tuple(cols), tuple(rows), bold=frozenset(bold))


def _bold_best(bold: set[tuple[int, int]], row: int, errs: Sequence[float]) -> None:
    """Bold the smallest error (column 3, 5, ...: each method's error %) of ``row``, ties included."""
    finite = [e for e in errs if math.isfinite(e)]
    if finite:
        best = round(min(finite), 2)
        bold.update((row, 3 + 2 * i) for i, e in enumerate(errs) if math.isfinite(e) and round(e, 2) == best)


def imputation_method_summary(data: SessionData) -> Table:
    """Every imputation method ranked by mean depth error, with its effect on the grasp point.

    ``grasp point err`` is how far the grasp point would move (mm) if that method's
    depth were used at the grasp centre instead of the true depth: the ray through the
    centre pixel scaled by the depth error.
    """
    title = "Imputation methods ranked by mean depth error"
    records = _depth_records(data)
    if not records:
        return Table(title, ("method",), (), "no matched object depths with ground truth")
    calib = data.calibration
    stats = []
    for m in _methods(records):
        errs, abs_mm, pos_mm = [], [], []
        for r in records:
            value = r.estimates.get(m, math.nan)
            if not math.isfinite(value):
                continue
            errs.append(_error_pct(value, r.true_m))
            abs_mm.append(abs(value - r.true_m) * 1000)
            u, v = r.center_px
            if calib is not None and math.isfinite(u) and math.isfinite(v):
                k = calib.color
                ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
                pos_mm.append(float(np.linalg.norm(ray)) * abs(value - r.true_m) * 1000)
        mean_err = float(np.mean(errs)) if errs else math.nan
        stats.append((m, len(errs), mean_err, abs_mm, pos_mm))
    stats.sort(key=lambda s: (not math.isfinite(s[2]), s[2], s[0]))
    rows = tuple(
        (
            rank + 1,
            m,
            n,
            round(mean_err, 3),
            round(float(np.mean(abs_mm)), 2) if abs_mm else math.nan,
            round(float(np.mean(pos_mm)), 2) if pos_mm else math.nan,
            round(float(np.max(pos_mm)), 2) if pos_mm else math.nan,
        )
        for rank, (m, n, mean_err, abs_mm, pos_mm) in enumerate(stats)
    )
    best = rows[0][3]
    bold = frozenset((i, 3) for i, r in enumerate(rows) if r[3] == best)
    cols = (
        "rank",
        "method",
        "objects",
        "mean err %",
        "mean abs err mm",
        "grasp point err mm",
        "max grasp point err mm",
    )
    return Table(title, cols, rows, bold=bold)


# --------------------------------------------------------------------------- recognition


@dataclass(slots=True)
class _ClassStats:
    truths: int = 0
    recognised: int = 0
    scores: list[float] | None = None
    ious: list[float] | None = None


def _recognition(data: SessionData) -> tuple[dict[str, _ClassStats], dict[str, float]]:
    per: dict[str, _ClassStats] = {}
    frames, by_sub = [], defaultdict(list)
    for stamp, truth in sorted(data.truth_detections.items()):
        pred = data.detections.get(stamp)
        if pred is None:
            continue
        iou = mask_iou_matrix([d.mask for d in pred.detections], [d.mask for d in truth.detections])
        scores = [d.score for d in pred.detections]
        frames.append((iou, scores))
        for sub in {d.subcategory for d in (*pred.detections, *truth.detections)}:
            pi = [i for i, d in enumerate(pred.detections) if d.subcategory == sub]
            ti = [j for j, d in enumerate(truth.detections) if d.subcategory == sub]
            by_sub[sub].append((iou[np.ix_(pi, ti)], [scores[i] for i in pi]))
        match = match_frame(iou, scores, threshold=0.5)
        owner = {j: i for i, j in enumerate(match.pred_to_truth) if j >= 0}
        for j, t in enumerate(truth.detections):
            s = per.setdefault(t.class_name or t.subcategory, _ClassStats(scores=[], ious=[]))
            s.truths += 1
            i = owner.get(j, -1)
            if i >= 0 and pred.detections[i].category == t.category:
                s.recognised += 1
                assert s.scores is not None
                assert s.ious is not None
                s.scores.append(scores[i])
                s.ious.append(float(iou[i, j]))
    aps: dict[str, float] = {}
    if frames:
        aps["mask AP50"] = average_precision(frames, threshold=0.5)
        aps["mask AP50:95"] = float(
            np.mean([average_precision(frames, threshold=t) for t in COCO_THRESHOLDS])
        )
        per_sub = [average_precision(f, threshold=0.5) for f in by_sub.values()]
        finite = [a for a in per_sub if math.isfinite(a)]
        aps["mask mAP50 (per subcategory)"] = float(np.mean(finite)) if finite else math.nan
    return per, aps


def recognition_table(sessions: Sequence[SessionData]) -> Table:
    """Seed 002 Tables 2 and 4: per object class, recognition rate, mean score and mask IoU, one column group per session.

    An object is recognised when a prediction of its category matches it at mask IoU
    ≥ 0.5; the last rows give COCO mask AP (class-agnostic at 0.5 and 0.5:0.95, and
    the mean of per-subcategory AP50).
    """
    title = "Recognition (mask IoU ≥ 0.5, category must match)"
    results = [_recognition(s) for s in sessions]
    classes = sorted({c for per, _ in results for c in per})
    if not classes:
        return Table(
            title, ("class",), (), "needs /perception/detections and /ground_truth/perception/detections"
        )
    cols = ["class"]
    for s in sessions:
        cols += [f"{s.name} rate", f"{s.name} score", f"{s.name} IoU"]
    rows: list[tuple[Any, ...]] = []
    for c in classes:
        row: list[Any] = [c]
        for per, _ in results:
            st = per.get(c)
            if st is None or not st.truths:
                row += ["-", "-", "-"]
                continue
            row += [
                f"{st.recognised}/{st.truths} ({100 * st.recognised / st.truths:.0f} %)",
                round(float(np.mean(st.scores)), 3) if st.scores else "-",
                round(float(np.mean(st.ious)), 3) if st.ious else "-",
            ]
        rows.append(tuple(row))
    for key in ("mask AP50", "mask AP50:95", "mask mAP50 (per subcategory)"):
        row = [key]
        for _, aps in results:
            value = aps.get(key, math.nan)
            row += [round(value, 3) if math.isfinite(value) else "-", "", ""]
        rows.append(tuple(row))
    return Table(title, tuple(cols), tuple(rows))


# --------------------------------------------------------------------------- timing, health


def _timing_rows(data: SessionData) -> list[tuple[Any, ...]]:
    rows: list[tuple[Any, ...]] = []
    for stage, raw in sorted(data.timing.items()):
        if stage in ("source", "frames", "pipeline_total_ns"):
            continue
        try:
            value = json.loads(raw)
        except (TypeError, ValueError):
            continue
        if isinstance(value, dict) and "mean_ns" in value:
            # A replay: count, mean, max and total per stage (ns).
            rows.append(
                (
                    data.name,
                    stage,
                    int(value.get("count", 0)),
                    round(float(value["mean_ns"]) / 1e6, 3),
                    "",
                    round(float(value.get("max_ns", math.nan)) / 1e6, 3),
                )
            )
        elif isinstance(value, (int, float)) and math.isfinite(value):
            # A live recording: the median per stage (ms).
            rows.append((data.name, stage, "", "", round(float(value), 3), ""))
    return rows


def timing_table(sessions: Sequence[SessionData]) -> Table:
    """Per-stage latency (ms) from each session's ``grasplog.timing`` (replays measure it; demo recordings keep it out)."""
    rows = tuple(r for s in sessions for r in _timing_rows(s))
    note = (
        ""
        if rows
        else "no grasplog.timing metadata: demo recordings keep measured latency out of the file (it would break byte reproducibility); replay the session to measure it"
    )
    return Table("Stage latency (ms)", ("session", "stage", "frames", "mean", "median", "max"), rows, note)


def health_table(data: SessionData) -> Table:
    """Messages received, written, dropped, and time gaps per topic (recorder counters), then the totals."""
    health = sorted(data.health.values(), key=lambda h: h.topic)
    rows: list[tuple[Any, ...]] = [
        (h.topic, h.received, h.written, h.dropped, h.gaps, round(h.max_gap_ns / 1e6, 1)) for h in health
    ]
    if rows:
        rows.append(
            (
                "all topics",
                sum(h.received for h in health),
                sum(h.written for h in health),
                sum(h.dropped for h in health),
                sum(h.gaps for h in health),
                "",
            )
        )
    return Table(
        "Recorder health (drops and gaps per topic)",
        ("topic", "received", "written", "dropped", "gaps", "max gap ms"),
        tuple(rows),
        "" if rows else "no grasplog.health metadata and no /diagnostics in this session",
    )
