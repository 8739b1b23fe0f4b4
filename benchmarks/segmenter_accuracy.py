"""Segmenter accuracy on bench-v1 scenes with unseen seeds and unseen table finishes.

Scenes: ``bench-v1`` seeds from ``EVAL_SEED_BASE`` upwards (training never draws them)
whose table finish is one of ``HELD_OUT_BACKGROUNDS`` (cloth, clutter: never rendered in
training), until ``--scenes`` are found. Each scene's scenario (isolated, touching,
stacked bottles, same-colour tools) is the one bench-v1 drew for it.

Metrics (grasplog.replay.metrics, COCO definition): mask AP50 and AP50:95, class-aware
(mean over the seven subcategories present) and class-agnostic; recall at IoU 0.5; per
kind and per bottle colour (seed 002 Tables 2 and 4 layout) the recognition rate — the
share of ground-truth objects matched at mask IoU ≥ 0.5 by a detection of the right
subcategory — with the mean score of those detections beside it.

Real captures: the two RealSense tabletop frames of ``tests/data/6dof_graspnet_demo``
(real sensor noise, an oblique camera, a real table) are segmented by every segmenter
too; the figure per capture is the best mask IoU against the object's silhouette (its
point cloud projected into the image and closed), "found" is IoU >= 0.5, and "pieces"
counts the detections a pipeline keeps that lie mostly within the object's box (its
silhouette's bounding box grown by ``PIECE_MARGIN_PX``; 1 = whole: a sliver cut off the
cereal box or a mug's handle cut off the mug makes it 2, and a plan then sees two
objects; the box, not the silhouette, because the point cloud's silhouette leaves out
part of the real mug's handle). A
segmenter that wins on the synthetic scenes but misses these is not ready to be the
default.

Segmenters: the learned one with its own classes (shipped weights, or ``--weights``),
and the classical one followed by the shape classifier (``--segmenter classical``'s
segment + classify) as the baseline, in the same run. The headline ``learned`` figure
is the default pipeline's chain: the model's masks with the fused classifier (its
classes weighed against the shape classifier's; ``--classes`` picks another);
``--also-classes segmenter shape`` adds the same masks with the model's own classes and
with the shape classifier's. ``--ablation W1 W2 W3`` evaluates extra weights files side by
side (seed 000 Table 1: no augmentation / augmentation / augmentation + background
replacement).

Usage::

    .venv/bin/python benchmarks/segmenter_accuracy.py --scenes 200
    .venv/bin/python benchmarks/segmenter_accuracy.py --scenes 200 --ablation a.pt b.pt c.pt
    .venv/bin/python benchmarks/segmenter_accuracy.py --validation --scenario tools --scenes 100 --no-baseline

``--validation`` evaluates on the validation scenes settings are chosen on (seeds from
``VALIDATION_SEED_BASE``) instead of the held-out ones; ``--scenario S`` keeps only the
scenes bench-v1 draws as S (``--scenes`` of them), as MODELS.md's validation tables do.
``--second-validation`` evaluates on the second validation range
(``SECOND_VALIDATION_SEED_BASE``), which settings are checked on as well.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from grasplog.datasets.presets import BOTTLE_COLORS, scene_spec
from grasplog.datasets.synthetic import Scene, render_scene
from grasplog.datasets.training import (
    EVAL_SEED_BASE,
    HELD_OUT_BACKGROUNDS,
    SECOND_VALIDATION_SEED_BASE,
    VALIDATION_SEED_BASE,
    held_out_seeds,
)
from grasplog.errors import ConfigError
from grasplog.pipeline.config import apply_overrides, layer_assignments, load_config_file
from grasplog.pipeline.registry import get_stage
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig
from grasplog.progress import progress
from grasplog.replay.metrics import COCO_THRESHOLDS, average_precision, mask_iou_matrix, match_frame
from grasplog.types import SUBCATEGORIES, DetectionArray

SCENARIOS = ("isolated", "touching", "stacked", "tools")
#: Classifiers the learned masks can be scored with (classify stage implementations).
CLASSIFIERS = ("fused", "shape", "segmenter")
TARGETS_AP50 = {"isolated": 0.90, "stacked": 0.80, "tools": 0.75}
COLOR_NAMES = ("green", "red", "blue", "orange", "light blue", "yellow", "purple", "white")

Segment = Callable[[Scene], DetectionArray]


def bench_scenario(seed: int) -> str:
    """The scenario bench-v1 draws for ``seed`` (the preset's first draw; see presets.scene_spec)."""
    from grasplog.datasets.presets import _PRESET_STREAM

    rng = np.random.default_rng([seed, _PRESET_STREAM["bench-v1"]])
    return str(rng.choice(list(SCENARIOS), p=[0.30, 0.25, 0.25, 0.20]))


def eval_seeds(n: int, *, first: int = EVAL_SEED_BASE) -> list[int]:
    """The first ``n`` bench-v1 seeds from ``first`` (EVAL_SEED_BASE) with a held-out table finish."""
    return held_out_seeds(n, first=first)


def scene_seeds(n: int, *, first: int = EVAL_SEED_BASE, scenario: str | None = None) -> list[int]:
    """The first ``n`` seeds of :func:`eval_seeds` from ``first``, or with ``scenario`` the
    first ``n`` of them that bench-v1 draws as that scenario."""
    if scenario is None:
        return eval_seeds(n, first=first)
    if scenario not in SCENARIOS:
        msg = f"scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}"
        raise ValueError(msg)
    found: list[int] = []
    batch = 4 * n
    while len(found) < n:
        found = [s for s in eval_seeds(batch, first=first) if bench_scenario(s) == scenario][:n]
        batch *= 2
    return found


@dataclass
class Tally:
    """Per-frame IoU matrices and scores, class-aware and agnostic, plus recognition counts."""

    frames: list[tuple[np.ndarray, list[float]]] = field(default_factory=list)
    per_class: dict[str, list[tuple[np.ndarray, list[float]]]] = field(
        default_factory=lambda: defaultdict(list)
    )
    recognised: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))  # score or NaN
    latency_ms: list[float] = field(default_factory=list)

    def add(self, scene: Scene, dets: DetectionArray, *, scenario: str | None) -> None:
        truth_masks = [t.mask for t in scene.truth]
        pred_masks = [d.mask for d in dets]
        scores = [float(d.score) for d in dets]
        iou = mask_iou_matrix(pred_masks, truth_masks)
        self.frames.append((iou, scores))
        for sub in SUBCATEGORIES:
            pi = [i for i, d in enumerate(dets) if d.subcategory == sub]
            ti = [j for j, t in enumerate(scene.truth) if t.subcategory == sub]
            if pi or ti:
                self.per_class[sub].append((iou[np.ix_(pi, ti)], [scores[i] for i in pi]))
        # recognition: matched at IoU >= 0.5 by a detection of the right subcategory
        match = match_frame(iou, scores, threshold=0.5)
        truth_to_pred = {j: i for i, j in enumerate(match.pred_to_truth) if j >= 0}
        for j, t in enumerate(scene.truth):
            i = truth_to_pred.get(j)
            ok = i is not None and dets.detections[i].subcategory == t.subcategory
            value = scores[i] if ok and i is not None else math.nan
            self.recognised[f"kind:{t.kind}"].append(value)
            if scenario is not None:
                self.recognised[f"scenario:{scenario}"].append(value)
                if scenario == "stacked" and t.kind == "bottle":
                    self.recognised[f"stacked bottle:{_color_name(t)}"].append(value)

    def summary(self) -> dict[str, Any]:
        ap50 = average_precision(self.frames, threshold=0.5)
        ap = float(np.mean([average_precision(self.frames, threshold=t) for t in COCO_THRESHOLDS]))
        class_ap50 = [average_precision(f, threshold=0.5) for f in self.per_class.values()]
        class_ap = [
            float(np.mean([average_precision(f, threshold=t) for t in COCO_THRESHOLDS]))
            for f in self.per_class.values()
        ]
        n_truth = sum(f[0].shape[1] for f in self.frames)
        found = sum(
            sum(1 for v in match_frame(i, s, threshold=0.5).truth_iou if v > 0) for i, s in self.frames
        )
        return {
            "ap50": _nanmean(class_ap50),
            "ap50_95": _nanmean(class_ap),
            "ap50_agnostic": ap50,
            "ap50_95_agnostic": ap,
            "recall50": found / n_truth if n_truth else math.nan,
            "ap50_by_class": {
                sub: round(ap, 4)
                for sub, ap in zip(self.per_class, class_ap50, strict=True)
                if not math.isnan(ap)
            },
            "objects": n_truth,
            "latency_ms_median": float(np.median(self.latency_ms)) if self.latency_ms else math.nan,
        }


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def _color_name(truth: Any) -> str:
    spec = getattr(truth, "spec", None)
    color = getattr(spec, "color_rgb", None)
    if color is None:
        return "other"
    for name, ref in zip(COLOR_NAMES, BOTTLE_COLORS, strict=True):
        if tuple(color) == tuple(ref):
            return name
    return "other"


def build_segmenter(
    flag: str, *, threads: int, sets: Sequence[str] = (), classes: str = "segmenter"
) -> tuple[Segment, tuple[tuple[str, str], ...]]:
    """A callable scene → detections for ``classical`` (+ shape classifier) or a weights
    file/name with the ``classes`` classifier on its masks (``segmenter``: its own;
    ``shape``; ``fused``: both weighed, as the default pipeline runs the shipped model):
    the config's segment + classify stages."""
    assignments = [f"pipeline.threads={threads}"]
    # classify.* settings go to the classifiers that have them (--also-classes segmenter
    # beside --set classify.confusion=...)
    known = {f.name for f in dataclasses.fields(get_stage("classify", classes).config_cls)}
    sets = [
        a for a in sets if not a.startswith("classify.") or a.split("=", 1)[0][len("classify.") :] in known
    ]
    if flag != "classical":
        assignments += [
            f'segment.weights="{flag}"',
            # AP integrates over scores: keep the low-scoring detections a pipeline would drop
            "segment.score_threshold=0.05",
            *sets,
            f'classify.impl="{classes}"',
        ]
    config = apply_overrides(
        segmenter="classical" if flag == "classical" else "learned", assignments=assignments
    )
    seg_cfg = config.stage("segment")
    cls_cfg = config.stage("classify")
    seg = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, config.context)
    classify = get_stage("classify", cls_cfg.impl).factory(cls_cfg.params, config.context)

    def run(scene: Scene) -> DetectionArray:
        return classify(scene.observation, seg.segment(scene.observation))  # type: ignore[no-any-return]

    check = getattr(classify, "bind_segmenter", None)
    if callable(check):
        try:
            check(tuple(seg.model_info()))
        except ConfigError as err:  # one line, as the CLI says it
            raise SystemExit(str(err)) from err
    tables = getattr(classify, "model_info", None)
    return run, tuple(seg.model_info()) + (tuple(tables()) if callable(tables) else ())


def evaluate(
    segmenters: dict[str, Segment], seeds: Sequence[int], *, show_progress: bool
) -> dict[str, dict[str, Tally]]:
    """Tallies per segmenter and per scenario (plus ``all``)."""
    tallies: dict[str, dict[str, Tally]] = {name: defaultdict(Tally) for name in segmenters}
    for seed in progress(seeds, total=len(seeds), desc="scenes", unit="scene", enabled=show_progress):
        scenario = bench_scenario(seed)
        scene = render_scene(scene_spec("bench-v1", seed=seed))
        for name, segment in segmenters.items():
            start = time.perf_counter()
            dets = segment(scene)
            elapsed = (time.perf_counter() - start) * 1000
            for group in ("all", scenario):
                tallies[name][group].add(scene, dets, scenario=scenario if group == "all" else None)
                tallies[name][group].latency_ms.append(elapsed)
    return tallies


REAL_DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "6dof_graspnet_demo"
REAL_CAPTURES = ("blue_mug", "cheezit")
#: How far (px) around the silhouette's bounding box a detection still counts as a piece.
PIECE_MARGIN_PX = 10


def real_silhouette(name: str) -> npt.NDArray[np.bool_]:
    """The object's silhouette in a real capture: its point cloud projected and closed."""
    import cv2

    data = np.load(REAL_DATA / f"{name}.DERIVED_plain.npz", allow_pickle=False)
    k, pc = data["intrinsics_matrix"], data["smoothed_object_pc"]
    u = np.round(pc[:, 0] / pc[:, 2] * k[0, 0] + k[0, 2]).astype(int)
    v = np.round(pc[:, 1] / pc[:, 2] * k[1, 1] + k[1, 2]).astype(int)
    ok = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    cloud = np.zeros((480, 640), dtype=np.uint8)
    cloud[v[ok], u[ok]] = 1
    return np.asarray(cv2.morphologyEx(cloud, cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8)) > 0)


@dataclass(frozen=True)
class RealCapture:
    """A segmenter on one real capture: the best mask IoU with the object's silhouette, and
    how many detections the pipeline would keep (score >= the learned stage's default
    threshold) lie mostly (>= half their mask) within the object's box (the silhouette's
    bounding box grown by ``PIECE_MARGIN_PX``): more than one is the object cut into
    pieces, which a plan then counts as several objects."""

    iou: float
    pieces: int

    @property
    def whole(self) -> bool:
        return self.iou >= 0.5 and self.pieces == 1


def evaluate_real(segmenters: dict[str, Segment]) -> dict[str, dict[str, RealCapture]]:
    """:class:`RealCapture` per segmenter and real capture."""
    from types import SimpleNamespace

    from grasplog.pipeline.camera_file import load_frame

    keep_score = LearnedSegmentConfig().score_threshold
    out: dict[str, dict[str, RealCapture]] = {name: {} for name in segmenters}
    for capture in REAL_CAPTURES:
        observation = load_frame(
            rgb_path=REAL_DATA / f"{capture}_color.png",
            depth_path=REAL_DATA / f"{capture}_depth_mm.png",
            camera_path=REAL_DATA / "camera.json",
        )
        truth = real_silhouette(capture)
        rows, cols = np.nonzero(truth)
        box = np.zeros_like(truth)
        m = PIECE_MARGIN_PX
        box[max(0, rows.min() - m) : rows.max() + m + 1, max(0, cols.min() - m) : cols.max() + m + 1] = True
        for name, segment in segmenters.items():
            dets = segment(SimpleNamespace(observation=observation))  # type: ignore[arg-type]
            best = 0.0
            pieces = 0
            for det in dets:
                mask = np.asarray(det.mask, dtype=bool)
                union = int((mask | truth).sum())
                inter = int((mask & truth).sum())
                best = max(best, inter / union if union else 0.0)
                in_box = int((mask & box).sum())
                pieces += int(det.score >= keep_score and 2 * in_box >= int(mask.sum()) > 0)
            out[name][capture] = RealCapture(iou=round(best, 3), pieces=pieces)
    return out


def _fmt(x: float) -> str:
    return "  n/a" if math.isnan(x) else f"{x:5.3f}"


def print_tables(tallies: dict[str, dict[str, Tally]]) -> dict[str, dict[str, dict[str, Any]]]:
    names = list(tallies)
    summary = {n: {g: t.summary() for g, t in tallies[n].items()} for n in names}
    print("\nMask AP (class-aware over subcategories; agnostic in brackets), recall at IoU 0.5")
    print(
        f"{'scenes':<10} {'segmenter':<22} {'AP50':>6} {'AP50:95':>8} {'[AP50]':>7} {'[AP]':>6} {'recall':>7} {'objects':>8} {'ms':>6}"
    )
    for group in ("all", *SCENARIOS):
        for n in names:
            s = summary[n].get(group)
            if s is None:
                continue
            print(
                f"{group:<10} {n:<22} {_fmt(s['ap50']):>6} {_fmt(s['ap50_95']):>8} {_fmt(s['ap50_agnostic']):>7} "
                f"{_fmt(s['ap50_95_agnostic']):>6} {_fmt(s['recall50']):>7} {s['objects']:>8} {s['latency_ms_median']:6.1f}"
            )
    print("\nClass-aware mask AP50 per subcategory (the class-aware figure is their mean)")
    for group in ("all", *SCENARIOS):
        for n in names:
            s = summary[n].get(group)
            if s is None:
                continue
            cells = "  ".join(f"{sub} {ap:5.3f}" for sub, ap in sorted(s["ap50_by_class"].items()))
            print(f"{group:<10} {n:<22} {cells}")
    print("\nRecognition rate (share matched at IoU >= 0.5 with the right subcategory) and mean score")
    keys = sorted({k for n in names for k in tallies[n]["all"].recognised})
    print(f"{'class':<22} {'n':>5} " + " ".join(f"{n[:18]:>20}" for n in names))
    for key in keys:
        row = []
        count = 0
        for n in names:
            values = tallies[n]["all"].recognised.get(key, [])
            count = len(values)
            hits = [v for v in values if not math.isnan(v)]
            rate = len(hits) / len(values) if values else math.nan
            mean = float(np.mean(hits)) if hits else math.nan
            row.append(f"{_fmt(rate)} ({_fmt(mean)})".rjust(20))
        print(f"{key:<22} {count:>5} " + " ".join(row))
    return summary


def _rounded(value: Any) -> Any:
    """A figure for the JSON line: 4 decimals, NaN as null, dicts of figures alike."""
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, float):
        return None if math.isnan(value) else round(value, 4)
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument(
        "--weights",
        default=LearnedSegmentConfig().weights,
        help="shipped weights name or a .pt file (default: the learned stage's)",
    )
    parser.add_argument("--ablation", nargs="*", default=[], metavar="W.pt", help="extra weights to compare")
    parser.add_argument("--no-baseline", action="store_true", help="skip the classical segmenter")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--classes",
        choices=CLASSIFIERS,
        default="fused",
        help="classifier on the learned masks of the headline figure (default fused: the default pipeline's chain)",
    )
    parser.add_argument(
        "--also-classes",
        nargs="*",
        choices=CLASSIFIERS,
        default=[],
        help="also score the learned masks with these classifiers (segmenter = the model's own classes)",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="segment.K=V", help="learned stage parameter"
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="partial TOML config or a shipped one by name (heap-pass, heap-pass-turns); --set wins",
    )
    parser.add_argument(
        "--validation",
        action="store_true",
        help="the validation scenes settings are chosen on (seeds from VALIDATION_SEED_BASE) instead of the held-out ones",
    )
    parser.add_argument(
        "--second-validation",
        action="store_true",
        help="the second validation range (seeds from SECOND_VALIDATION_SEED_BASE): settings are checked on both ranges; it holds heaps the first pass sees as one blob, which the first range hardly has",
    )
    parser.add_argument(
        "--scenario",
        choices=SCENARIOS,
        default=None,
        help="only scenes bench-v1 draws as this scenario (--scenes of them), as MODELS.md's validation figures",
    )
    args = parser.parse_args(argv)
    if args.config:
        args.set = [*layer_assignments(load_config_file(args.config)), *args.set]

    segmenters: dict[str, Segment] = {}
    models: dict[str, Any] = {}
    segmenters["learned"], models["learned"] = build_segmenter(
        args.weights, threads=args.threads, sets=args.set, classes=args.classes
    )
    for path in args.ablation:
        # their own classes: a fused table is fitted for one model's masks
        label = f"ablation:{path.rsplit('/', 1)[-1]}"
        segmenters[label], models[label] = build_segmenter(path, threads=args.threads, sets=args.set)
    for classes in args.also_classes:
        if classes != args.classes:
            label = f"learned+{'own' if classes == 'segmenter' else classes}"
            segmenters[label], models[label] = build_segmenter(
                args.weights, threads=args.threads, sets=args.set, classes=classes
            )
    if not args.no_baseline:
        segmenters["classical"], models["classical"] = build_segmenter("classical", threads=args.threads)
    if args.validation and args.second_validation:
        parser.error("--validation and --second-validation are two seed ranges; choose one")
    first = (
        SECOND_VALIDATION_SEED_BASE
        if args.second_validation
        else VALIDATION_SEED_BASE
        if args.validation
        else EVAL_SEED_BASE
    )
    seeds = scene_seeds(args.scenes, first=first, scenario=args.scenario)
    which = "second validation" if args.second_validation else "validation" if args.validation else "held-out"
    only = f" {args.scenario}" if args.scenario else ""
    print(
        f"{len(seeds)} {which}{only} bench-v1 scenes, seeds {seeds[0]}..{seeds[-1]}, tables {'/'.join(HELD_OUT_BACKGROUNDS)} (unseen in training)"
    )
    print(f"models: {json.dumps(models)}")
    tallies = evaluate(segmenters, seeds, show_progress=sys.stderr.isatty())
    summary = print_tables(tallies)
    real = evaluate_real(segmenters)
    print(
        "\nReal captures (tests/data/6dof_graspnet_demo): best mask IoU with the object, found = IoU >= 0.5;"
        " pieces = kept detections mostly within the object's box (1 = whole)"
    )
    for name, by_capture in real.items():
        cells = "  ".join(
            f"{c} {r.iou:.3f} ({'found' if r.iou >= 0.5 else 'missed'}, {r.pieces} piece{'s' * (r.pieces != 1)})"
            for c, r in by_capture.items()
        )
        print(f"{name:<22} {cells}")
    print("\nTargets (class-aware mask AP50): " + ", ".join(f"{k} >= {v}" for k, v in TARGETS_AP50.items()))
    learned = summary["learned"]
    baseline = summary.get("classical", {}).get("all", {}).get("ap50", math.nan)
    value = learned["all"]["ap50"]
    result = {
        "benchmark": "segmenter_accuracy",
        "value": round(value, 4),
        "unit": "mask_ap50",
        "baseline": None if math.isnan(baseline) else round(baseline, 4),
        "ratio": None if math.isnan(baseline) or baseline == 0 else round(value / baseline, 3),
        "target": TARGETS_AP50,
        "scenes": len(seeds),
        "real_captures_iou": {n: {c: r.iou for c, r in by.items()} for n, by in real.items()},
        "real_captures_pieces": {n: {c: r.pieces for c, r in by.items()} for n, by in real.items()},
        "by_scenario": {
            n: {g: {k: _rounded(v) for k, v in s.items()} for g, s in groups.items()}
            for n, groups in summary.items()
        },
    }
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
