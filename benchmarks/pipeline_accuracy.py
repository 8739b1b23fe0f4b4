"""Accuracy of the perception-to-grasp pipeline on bench-v1 scenes (run on demand).

    .venv/bin/python benchmarks/pipeline_accuracy.py [--scenes 240] [--first-seed 10000] [--oracle-masks]

Scenes come from seeds the tests never use (10 000 and up). Per scene: the pipeline's
detections (or, with ``--oracle-masks``, the ground-truth ones, so that the depth and
grasp stages are measured alone) are matched to the ground truth by mask IoU ≥ 0.5;
then it reports

- detection recall and mean mask IoU of the matched objects;
- Cornell grasp success (IoU > 0.25 and closing axes within 30°, against any of an
  object's positive rectangles) on isolated-scenario and stacked-scenario scenes (and the
  two others of bench-v1), for the configured rules and for seed 002's rotation search
  everywhere (the baseline), by two truths side by side:

  - ``any-rect`` (the headline, Cornell's definition): the object's positive set
    ``ObjectTruth.positives()``: its grasps (the single-rect truth) and, along a part
    of constant section (a lying bottle's cylinder, a pen's shaft, a handle), the same
    grasp every 10 mm where its jaws close on the visible object (≥ 75 % of the object
    under the rectangle visible; a copy over a part another object hides is no grasp).
    The Cornell dataset marks several positive rectangles along each object's graspable
    parts and counts a prediction right when it matches any one of them (Jiang, Moseson
    & Saxena 2011; Lenz et al. 2015); one rectangle at a 15 cm bottle body's middle is
    stricter than that metric. The set contains the single-rect truth, so any-rect ≥
    single-rect object by object; a row ``visible positives only`` also drops the
    grasps of ``ObjectTruth.grasps`` that are hidden (stricter still);
  - ``single-rect`` (the figure reported before): the object's grasps only
    (``ObjectTruth.grasps``: one per graspable part, hidden or not).

  Subsets: ``all`` objects; ``visible``: a single-rect grasp's centre is on the
  object's visible mask; ``graspable``: the object has at least one visible positive;
  ``target``: the scene's nearest object;
- grasp centre error (mm at the object's true depth);
- per-object depth error of every imputation method in seed 002 Table 5's layout, by
  object kind, and the nearest-object (target) accuracy per method; the seed's ``skip``
  is the baseline.

Rotationally symmetric objects (tape roll, puck, washer, a standing bottle; a nut by
60°) have no preferred closing axis: their truth rectangle is turned about its centre
to the symmetry-equivalent axis nearest the prediction before the Cornell test.

The last line is one JSON object with the headline figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplog.datasets.synthetic import GraspRect, ObjectTruth, Scene, make_scene
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.core import Pipeline
from grasplog.pipeline.cornell import GraspRectangle, cornell_match
from grasplog.pipeline.imputation import METHODS, SEED_METHODS
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.types import DetectionArray, Grasp, PipelineOutput, normalize_angle_rad

SCENARIOS = ("isolated", "touching", "stacked", "tools")
#: Symmetry order of each kind's closing axis about the vertical (0 = any axis).
SYMMETRY = {"tape_roll": 0, "puck": 0, "washer": 0, "nut": 6}


def bench_scenario(seed: int) -> str:
    """The scenario bench-v1 draws for ``seed`` (its first draw, frozen by the preset)."""
    rng = np.random.default_rng([seed, 15])
    return str(rng.choice(list(SCENARIOS), p=[0.30, 0.25, 0.25, 0.20]))


def symmetry_of(truth: ObjectTruth) -> int | None:
    """0 = any closing axis is the same, n = n-fold, None = no symmetry."""
    if truth.kind == "bottle" and truth.spec is not None and not truth.spec.lying:
        return 0
    return SYMMETRY.get(truth.kind)


def truth_rectangles(
    truth: ObjectTruth, pred: Grasp, *, rects: tuple[GraspRect, ...] | None = None
) -> list[GraspRectangle]:
    """The object's truth rectangles (default its grasps), symmetric ones turned towards the prediction."""
    order = symmetry_of(truth)
    out = []
    for g in truth.grasps if rects is None else rects:
        angle = g.angle_rad
        if order == 0:
            angle = pred.angle_rad
        elif order:
            step = 2 * math.pi / order  # a hexagon's flats repeat every 60°
            k = round(normalize_angle_rad(pred.angle_rad - g.angle_rad) / step)
            angle = g.angle_rad + k * step
        out.append(GraspRectangle(g.center_px, angle, g.width_px, g.jaw_px))
    return out


def grasp_visible(truth: ObjectTruth) -> bool:
    """True when a truth grasp's centre lies on the object's visible mask (within 1 px)."""
    h, w = truth.mask.shape
    for g in truth.grasps:
        u, v = round(g.center_px[0]), round(g.center_px[1])
        if truth.mask[max(0, v - 1) : min(h, v + 2), max(0, u - 1) : min(w, u + 2)].any():
            return True
    return False


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def match_detections(
    scene: Scene, detections: DetectionArray, *, min_iou: float = 0.5
) -> dict[int, tuple[int, float]]:
    """truth id → (detection id, mask IoU), greedy by IoU."""
    pairs = []
    for t in scene.truth:
        if not t.mask.any():
            continue
        for d in detections.detections:
            x0, y0, x1, y1 = d.bbox_px
            if not t.mask[y0:y1, x0:x1].any():
                continue
            iou = mask_iou(t.mask, d.mask)
            if iou >= min_iou:
                pairs.append((iou, t.instance_id, d.instance_id))
    pairs.sort(reverse=True)
    used_t: set[int] = set()
    used_d: set[int] = set()
    out: dict[int, tuple[int, float]] = {}
    for iou, tid, did in pairs:
        if tid in used_t or did in used_d:
            continue
        used_t.add(tid)
        used_d.add(did)
        out[tid] = (did, iou)
    return out


def refined_detections(out: PipelineOutput, width: int, height: int) -> DetectionArray:
    """The detections the depth and grasp stages saw: classes of classify, masks of refine."""
    if out.detections is None:
        return DetectionArray(out.stamp_ns, width, height)
    if out.refined is None:
        return out.detections
    ids = out.refined.ids
    dets = []
    for d in out.detections.detections:
        mask = ids == d.instance_id
        if not mask.any():
            continue
        rows, cols = np.nonzero(mask)
        box = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
        dets.append(replace(d, mask=mask, bbox_px=box))
    return DetectionArray(out.stamp_ns, width, height, tuple(dets))


@dataclass
class Tally:
    visible: int = 0
    matched: int = 0
    mask_ious: list[float] = field(default_factory=list)
    # (variant, subset) → scenario → successes; subsets: all, visible (the truth grasp's
    # centre is on the object's visible mask), target (the scene's nearest object), with
    # the single-rect truth; any:all, any:graspable (a visible positive), any:target with
    # the any-rect truth (the module doc).
    cornell: dict[tuple[str, str], dict[str, list[bool]]] = field(
        default_factory=lambda: defaultdict(lambda: defaultdict(list))
    )
    cornell_raw: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    by_kind_cornell: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    center_mm: list[float] = field(default_factory=list)
    depth_true: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    depth_est: dict[str, dict[str, list[float]]] = field(
        default_factory=lambda: defaultdict(lambda: defaultdict(list))
    )
    target_hits: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    # variant → |predicted opening - truth opening| (mm) and feasibility agreement.
    width_err_mm: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    feasible_agree: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    centre_mm_by: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    standing_cornell: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    by_kind_any: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    # Pipeline runs: the pipeline's own grasps equal to the rules variant's here (same masks).
    pipeline_same: list[bool] = field(default_factory=list)


def _grasp_variants() -> dict[str, Any]:
    info = get_stage("grasp", "rules")
    context = StageContext(threads=1)
    return {
        "rules": info.factory(info.config_cls(), context),
        "rotation_search": info.factory(info.config_cls(angle_method="rotation_search"), context),
        "rules_pinhole": info.factory(info.config_cls(opening="pinhole"), context),
        "rules_lsd08": info.factory(info.config_cls(lsd_scale=0.8), context),
        "rules_silhouette_centre": info.factory(info.config_cls(columnar_center="rule"), context),
        "rules_no_visible_body": info.factory(info.config_cls(visible_body=False), context),
    }


#: Variant labels in the report; rotation_search is seed 002's baseline, rules_pinhole the
#: opening measured as image width × z / f (before metric openings).
VARIANTS = {
    "rules": "rules",
    "rotation_search": "rotation_search (baseline)",
    "rules_pinhole": "rules, pinhole opening",
    "rules_lsd08": "rules, LSD at scale 0.8",
    "rules_silhouette_centre": "rules, silhouette centre",
    "rules_no_visible_body": "rules, no visible-body step",
}


def evaluate(args: argparse.Namespace) -> Tally:
    config = apply_overrides(segmenter=args.segmenter, assignments=["pipeline.threads=1", *args.set])
    pipeline = Pipeline(config)
    depth_info = get_stage("depth", "imputation")
    depth_stage = depth_info.factory(depth_info.config_cls(), StageContext(threads=1))
    grasp_stages = _grasp_variants()
    tally = Tally()
    fx = None
    for i in range(args.scenes):
        seed = args.first_seed + i
        scenario = bench_scenario(seed)
        scene = make_scene(seed=seed, preset="bench-v1", width=args.width, height=args.height)
        obs = scene.observation
        fx = obs.calibration.color.fx
        if args.oracle_masks:
            detections = scene.ground_truth_detections()
        else:
            out = pipeline.run(obs)
            detections = refined_detections(out, obs.color.width, obs.color.height)
        matches = match_detections(scene, detections)
        visible = [t for t in scene.truth if t.mask.any()]
        tally.visible += len(visible)
        tally.matched += len(matches)
        tally.mask_ious.extend(iou for _, iou in matches.values())
        depths = depth_stage(obs, detections)
        depth_by_id = {o.instance_id: o for o in depths.objects}
        grasps = {name: stage(obs, detections, depths) for name, stage in grasp_stages.items()}
        if not args.oracle_masks and out.candidates is not None:
            # The grasp stage in the pipeline saw refine's masks; here they come back from the
            # refined instance image: check that both give the same grasps.
            own = {(g.instance_id, g.center_px, g.angle_rad) for g in out.candidates.grasps}
            tally.pipeline_same.extend(
                (g.instance_id, g.center_px, g.angle_rad) in own for g in grasps["rules"].grasps
            )
        grasp_by_id = {name: {g.instance_id: g for g in ga.grasps} for name, ga in grasps.items()}
        truth_by_id = {t.instance_id: t for t in visible}
        # Nearest-object target per method, over the matched objects only.
        matched_truths = [truth_by_id[tid] for tid in matches]
        true_target = min(matched_truths, key=lambda t: t.true_depth_m).instance_id if matched_truths else 0
        if len(matched_truths) >= 2:
            for method in METHODS:
                best = None
                for tid, (did, _) in matches.items():
                    v = depth_by_id[did].value(method)
                    if math.isfinite(v) and v > 0 and (best is None or v < best[0]):
                        best = (v, tid)
                tally.target_hits[method].append(best is not None and best[1] == true_target)
        for tid, (did, _) in matches.items():
            truth = truth_by_id[tid]
            obj = depth_by_id[did]
            if math.isfinite(truth.true_depth_m):
                tally.depth_true[truth.kind].append(truth.true_depth_m)
                for method in METHODS:
                    tally.depth_est[truth.kind][method].append(obj.value(method))
            for name, by_id in grasp_by_id.items():
                pred = by_id.get(did)
                positives = truth.positives()
                visible_positives = truth.positives(visible_only=True)
                ok_any = ok_strict = False
                if pred is None or not truth.grasps:
                    ok = False
                else:
                    # The jaw's height in pixels at the grasp's depth (a metric opening's
                    # width_px / width_m is not the image scale, so as_rectangle is not used).
                    jaw_px = (
                        pred.jaw_m * fx / pred.depth_m
                        if math.isfinite(pred.depth_m) and pred.depth_m > 0
                        else truth.grasps[0].jaw_px
                    )
                    pred_rect = GraspRectangle(pred.center_px, pred.angle_rad, pred.width_px, jaw_px)
                    ok = any(cornell_match(pred_rect, r) for r in truth_rectangles(truth, pred))
                    ok_any = any(
                        cornell_match(pred_rect, r) for r in truth_rectangles(truth, pred, rects=positives)
                    )
                    ok_strict = any(
                        cornell_match(pred_rect, r)
                        for r in truth_rectangles(truth, pred, rects=visible_positives)
                    )
                    nearest = min(
                        truth.grasps,
                        key=lambda g: abs(normalize_angle_rad(g.angle_rad - pred.angle_rad)),
                    )
                    z_truth = nearest.depth_m if math.isfinite(nearest.depth_m) else truth.true_depth_m
                    tally.centre_mm_by[name].append(
                        min(math.dist(pred.center_px, g.center_px) for g in truth.grasps)
                        * z_truth
                        / fx
                        * 1000.0
                    )
                    if math.isfinite(pred.width_m) and math.isfinite(nearest.width_m):
                        tally.width_err_mm[name].append(abs(pred.width_m - nearest.width_m) * 1000.0)
                        truth_ok = any(g.width_m <= 0.08 for g in truth.grasps)
                        tally.feasible_agree[name].append(pred.feasible == truth_ok)
                    if name == "rules":
                        tally.cornell_raw[scenario].append(
                            any(cornell_match(pred_rect, g) for g in truth.grasps)
                        )
                        z = (
                            truth.grasps[0].depth_m
                            if math.isfinite(truth.grasps[0].depth_m)
                            else truth.true_depth_m
                        )
                        center_px = min(math.dist(pred.center_px, g.center_px) for g in truth.grasps)
                        tally.center_mm.append(center_px * z / fx * 1000.0)
                tally.cornell[name, "all"][scenario].append(ok)
                if grasp_visible(truth):
                    tally.cornell[name, "visible"][scenario].append(ok)
                if tid == true_target:
                    tally.cornell[name, "target"][scenario].append(ok)
                tally.cornell[name, "any:all"][scenario].append(ok_any)
                tally.cornell[name, "strict:all"][scenario].append(ok_strict)
                if visible_positives:
                    tally.cornell[name, "any:graspable"][scenario].append(ok_any)
                    tally.cornell[name, "strict:graspable"][scenario].append(ok_strict)
                if tid == true_target:
                    tally.cornell[name, "any:target"][scenario].append(ok_any)
                if name == "rules":
                    tally.by_kind_cornell[truth.kind].append(ok)
                    tally.by_kind_any[truth.kind].append(ok_any)
                standing = truth.kind == "bottle" and truth.spec is not None and not truth.spec.lying
                if standing:
                    tally.standing_cornell[name].append(ok)
        if args.verbose and (i + 1) % 20 == 0:
            print(f"  {i + 1}/{args.scenes} scenes", file=sys.stderr)
    return tally


def _rate(values: list[bool]) -> float:
    return sum(values) / len(values) if values else math.nan


def _pct(x: float) -> str:
    return "  n/a" if math.isnan(x) else f"{100 * x:5.1f}"


def report(tally: Tally, args: argparse.Namespace) -> dict[str, Any]:
    mode = "oracle masks" if args.oracle_masks else f"{args.segmenter} segmenter"
    print(f"pipeline accuracy on {args.scenes} bench-v1 scenes (seeds {args.first_seed}..), {mode}")
    recall = tally.matched / tally.visible if tally.visible else math.nan
    miou = statistics.fmean(tally.mask_ious) if tally.mask_ious else math.nan
    print(
        f"detection recall (mask IoU >= 0.5): {_pct(recall)} %  ({tally.matched}/{tally.visible}); mean mask IoU {miou:.3f}"
    )
    print()
    print(
        "Cornell success (%), by scenario          " + "".join(f"{s:>10}" for s in SCENARIOS) + "       all"
    )
    print(
        "  any-rect truth (Cornell: any of the object's positives, its grasps and their visible sliding copies):"
    )
    for subset in ("any:all", "any:graspable", "any:target", "all", "visible", "target"):
        for name, variant_label in VARIANTS.items():
            per = tally.cornell[name, subset]
            cells = "".join(f"{_pct(_rate(per[s])):>10}" for s in SCENARIOS)
            everything = [v for s in SCENARIOS for v in per[s]]
            label = f"{subset}: {variant_label}"
            print(f"  {label:<42}{cells}{_pct(_rate(everything)):>10}")
        counts = "".join(f"{len(tally.cornell['rules', subset][s]):>10}" for s in SCENARIOS)
        print(f"  {subset + ': objects':<40}{counts}")
        if subset == "any:target":
            for strict in ("strict:all", "strict:graspable"):
                per = tally.cornell["rules", strict]
                cells = "".join(f"{_pct(_rate(per[s])):>10}" for s in SCENARIOS)
                everything = [v for s in SCENARIOS for v in per[s]]
                label = f"{strict.split(':')[1]}: rules, visible positives only"
                print(f"  {label:<42}{cells}{_pct(_rate(everything)):>10}")
            print("  single-rect truth (the object's grasps only, as reported before):")
    raw = "".join(f"{_pct(_rate(tally.cornell_raw[s])):>10}" for s in SCENARIOS)
    print(f"  {'all: rules, symmetric truth not turned':<40}{raw}")
    print()
    print("Cornell success (%) of the rules by kind:    any-rect  single-rect")
    for kind in sorted(tally.by_kind_cornell):
        vals = tally.by_kind_cornell[kind]
        print(
            f"  {kind:<14}{_pct(_rate(tally.by_kind_any[kind])):>28}{_pct(_rate(vals)):>13}  (n={len(vals)})"
        )
    if tally.pipeline_same:
        same = tally.pipeline_same
        print(
            f"pipeline's own grasps equal to the rules variant here: {sum(same)}/{len(same)} ({_pct(_rate(same))} %)"
        )
    centre = sorted(tally.center_mm)
    if centre:
        print(
            f"grasp centre error (mm): median {statistics.median(centre):.1f}, mean {statistics.fmean(centre):.1f}, "
            f"p90 {centre[int(0.9 * (len(centre) - 1))]:.1f}"
        )
    print("opening and centre per grasp variant (against the truth grasp of the nearest axis):")
    for name, variant_label in VARIANTS.items():
        errs = sorted(tally.width_err_mm[name])
        cents = sorted(tally.centre_mm_by[name])
        if errs:
            print(
                f"  {variant_label:<30} opening error median {statistics.median(errs):5.1f} mm, "
                f"mean {statistics.fmean(errs):5.1f} mm; feasible as the truth {_pct(_rate(tally.feasible_agree[name]))} %; "
                f"centre error median {statistics.median(cents):5.1f} mm, mean {statistics.fmean(cents):5.1f} mm; "
                f"standing bottles {_pct(_rate(tally.standing_cornell[name]))} % (n={len(tally.standing_cornell[name])})"
            )
    print()
    print(
        "Depth per object (cm) and error (%), seed 002 Table 5 layout (rows: object kinds; mean over objects)"
    )
    header = f"  {'object':<12}{'real':>7}" + "".join(f"{m:>15}" for m in METHODS)
    print(header)
    print(f"  {'':<12}{'':>7}" + "".join(f"{'mean  err%':>15}" for _ in METHODS))
    all_err: dict[str, list[float]] = defaultdict(list)
    nan_count: dict[str, int] = defaultdict(int)
    for kind in sorted(tally.depth_true):
        truths = np.array(tally.depth_true[kind])
        cells = []
        for m in METHODS:
            est = np.array(tally.depth_est[kind][m])
            ok = np.isfinite(est)
            nan_count[m] += int((~ok).sum())
            err = np.abs(est[ok] - truths[ok]) / truths[ok] * 100.0
            all_err[m].extend(err.tolist())
            cells.append(f"{100 * est[ok].mean():8.2f}{err.mean():7.2f}" if ok.any() else f"{'n/a':>15}")
        print(f"  {kind:<12}{100 * truths.mean():7.2f}" + "".join(cells))
    avg = {m: statistics.fmean(all_err[m]) if all_err[m] else math.nan for m in METHODS}
    med = {m: statistics.median(all_err[m]) if all_err[m] else math.nan for m in METHODS}
    print(f"  {'Avg. error %':<19}" + "".join(f"{avg[m]:15.3f}" for m in METHODS))
    print(f"  {'Median error %':<19}" + "".join(f"{med[m]:15.3f}" for m in METHODS))
    print(f"  {'no value (n)':<19}" + "".join(f"{nan_count[m]:15d}" for m in METHODS))
    print(f"  {'target right %':<19}" + "".join(f"{_pct(_rate(tally.target_hits[m])):>15}" for m in METHODS))
    best = min((m for m in METHODS if m not in SEED_METHODS), key=lambda m: avg[m])
    best_seed = min(SEED_METHODS, key=lambda m: avg[m])
    print(
        f"best method: {best} ({avg[best]:.3f} %); best seed method: {best_seed} ({avg[best_seed]:.3f} %); skip: {avg['skip']:.3f} %"
    )
    iso = _rate(tally.cornell["rules", "any:all"]["isolated"])
    iso_base = _rate(tally.cornell["rotation_search", "any:all"]["isolated"])
    return {
        "benchmark": "pipeline_accuracy" + ("_oracle" if args.oracle_masks else ""),
        "value": round(iso, 4),
        "unit": "cornell_success_isolated",
        "baseline": round(iso_base, 4),
        "ratio": round(iso / iso_base, 3) if iso_base else None,
        "target": 0.95,
        "truth": "any-rect (grasps + visible sliding copies); *_single_rect: grasps only",
        "cornell_isolated_single_rect": round(_rate(tally.cornell["rules", "all"]["isolated"]), 4),
        "cornell_stacked_all_any_rect": round(_rate(tally.cornell["rules", "any:all"]["stacked"]), 4),
        "cornell_stacked_graspable_any_rect": round(
            _rate(tally.cornell["rules", "any:graspable"]["stacked"]), 4
        ),
        "cornell_stacked_target_any_rect": round(_rate(tally.cornell["rules", "any:target"]["stacked"]), 4),
        "cornell_stacked_all_any_rect_baseline": round(
            _rate(tally.cornell["rotation_search", "any:all"]["stacked"]), 4
        ),
        "cornell_stacked_all": round(_rate(tally.cornell["rules", "all"]["stacked"]), 4),
        "cornell_stacked_visible": round(_rate(tally.cornell["rules", "visible"]["stacked"]), 4),
        "cornell_stacked_target": round(_rate(tally.cornell["rules", "target"]["stacked"]), 4),
        "cornell_stacked_visible_baseline": round(
            _rate(tally.cornell["rotation_search", "visible"]["stacked"]), 4
        ),
        "cornell_stacked_goal": 0.85,
        "detection_recall": round(recall, 4),
        "mask_iou": round(miou, 4),
        "grasp_center_error_mm_median": round(statistics.median(centre), 2) if centre else None,
        "best_imputation": best,
        "best_imputation_error_pct": round(avg[best], 4),
        "skip_imputation_error_pct": round(avg["skip"], 4),
        "imputation_error_target_pct": 0.3,
        "opening_error_mm_median": round(statistics.median(tally.width_err_mm["rules"]), 2)
        if tally.width_err_mm["rules"]
        else None,
        "opening_error_mm_median_pinhole": round(statistics.median(tally.width_err_mm["rules_pinhole"]), 2)
        if tally.width_err_mm["rules_pinhole"]
        else None,
        "feasible_agreement": round(_rate(tally.feasible_agree["rules"]), 4),
        "feasible_agreement_pinhole": round(_rate(tally.feasible_agree["rules_pinhole"]), 4),
        "scenes": args.scenes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=240)
    parser.add_argument("--first-seed", type=int, default=10_000)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--oracle-masks", action="store_true", help="use ground-truth detections")
    parser.add_argument(
        "--segmenter",
        default="learned",
        help="learned (the default pipeline's), classical or torchscript:PATH",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="STAGE.K=V",
        help="pipeline parameter, as for grasplog plan",
    )
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)
    tally = evaluate(args)
    print(json.dumps(report(tally, args)))


if __name__ == "__main__":
    main()
