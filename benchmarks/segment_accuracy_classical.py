"""Accuracy of the classical segmenter (+ shape classifier) per scene preset (run on demand).

    .venv/bin/python benchmarks/segment_accuracy_classical.py [--scenes 30] [--first-seed 10000]

Scenes: ``--scenes`` per preset (isolated, touching, stacked, tools) from seeds
``--first-seed`` upwards (the tests use seeds below 10 000). Each scene is rendered once
and segmented twice: by the current classical segmenter (``crowd_split=True``) and by the
baseline, the same code with the additions switched off: ``crowd_split=False`` (no
height-slope split) and the shape classifier without its open-top test
(``handle_max_fill=1``, ``open_max_fill=-1``), which is the version they started from. Truth objects are matched
one to one to detections, greedily by mask IoU; an object is *found* at IoU ≥ 0.5 and
*class right* when its matched detection also has the truth's subcategory.

Per preset and segmenter it prints the found rate, the class accuracy (share of found
objects with the right subcategory), the mean mask IoU of the best match of every object
(0 when none), and the mean segment time (ms, one thread). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplog.datasets.synthetic import Scene, make_scene
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.classify import ClassifyConfig, ShapeClassifier
from grasplog.pipeline.stages.segment_classical import ClassicalSegmentConfig, ClassicalSegmenter
from grasplog.types import DetectionArray

PRESETS = ("isolated", "touching", "stacked", "tools")


def match(scene: Scene, dets: DetectionArray) -> list[tuple[float, bool]]:
    """Per truth object: IoU of its one-to-one greedy match (0 if none) and class right."""
    truths = list(scene.truth)
    if not truths:
        return []
    iou = np.zeros((len(truths), len(dets.detections)))
    for i, t in enumerate(truths):
        ta = float(np.count_nonzero(t.mask))
        for j, d in enumerate(dets.detections):
            inter = float(np.count_nonzero(t.mask & d.mask))
            if inter:
                iou[i, j] = inter / (ta + float(np.count_nonzero(d.mask)) - inter)
    out: list[tuple[float, bool]] = [(0.0, False)] * len(truths)
    used_t: set[int] = set()
    used_d: set[int] = set()
    for flat in np.argsort(-iou, axis=None, kind="stable"):
        i, j = divmod(int(flat), iou.shape[1]) if iou.shape[1] else (0, 0)
        if iou[i, j] <= 0:
            break
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        out[i] = (float(iou[i, j]), dets.detections[j].subcategory == truths[i].subcategory)
    return out


def run(scenes: list[Scene], seg: ClassicalSegmenter, cls: ShapeClassifier) -> dict[str, float]:
    ious: list[float] = []
    right: list[bool] = []
    times: list[float] = []
    for scene in scenes:
        t0 = time.perf_counter()
        dets = seg.segment(scene.observation)
        times.append(time.perf_counter() - t0)
        dets = cls(scene.observation, dets)
        for iou, ok in match(scene, dets):
            ious.append(iou)
            right.append(ok)
    found = [i >= 0.5 for i in ious]
    n_found = sum(found)
    return {
        "objects": len(ious),
        "found": n_found / max(1, len(ious)),
        "class_right": sum(r for r, f in zip(right, found, strict=True) if f) / max(1, n_found),
        "mean_iou": float(np.mean(ious)) if ious else 0.0,
        "segment_ms": 1000.0 * float(np.median(times)) if times else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30, help="scenes per preset")
    parser.add_argument("--first-seed", type=int, default=10_000)
    parser.add_argument("--presets", nargs="*", default=list(PRESETS))
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    new_cfg = ClassicalSegmentConfig()
    base_cfg = replace(new_cfg, crowd_split=False)
    ctx = StageContext()
    segs = {"new": ClassicalSegmenter(new_cfg, ctx), "baseline": ClassicalSegmenter(base_cfg, ctx)}
    classifiers = {
        "new": ShapeClassifier(ClassifyConfig(), ctx),
        # The first version's rule: outline only (no open-top test).
        "baseline": ShapeClassifier(ClassifyConfig(handle_max_fill=1.0, open_max_fill=-1.0), ctx),
    }
    results: dict[str, dict[str, dict[str, float]]] = {"new": {}, "baseline": {}}
    for preset in args.presets:
        scenes = [make_scene(seed=args.first_seed + k, preset=preset) for k in range(args.scenes)]
        for name, seg in segs.items():
            results[name][preset] = run(scenes, seg, classifiers[name])
            r = results[name][preset]
            print(
                f"{preset:9s} {name:8s} objects {r['objects']:4.0f}  found {100 * r['found']:5.1f} %  "
                f"class {100 * r['class_right']:5.1f} %  IoU {r['mean_iou']:.3f}  "
                f"segment {r['segment_ms']:.1f} ms",
                flush=True,
            )
    crowd = [p for p in ("touching", "stacked", "tools") if p in results["new"]]
    value = float(np.mean([results["new"][p]["found"] for p in crowd])) if crowd else 0.0
    base = float(np.mean([results["baseline"][p]["found"] for p in crowd])) if crowd else 0.0
    summary: dict[str, Any] = {
        "benchmark": "segment_accuracy_classical",
        "value": round(value, 4),
        "unit": "found_rate_crowd_presets",
        "baseline": round(base, 4),
        "ratio": round(value / base, 3) if base else None,
        "per_preset": {
            name: {p: {k: round(v, 4) for k, v in r.items()} for p, r in per.items()}
            for name, per in results.items()
        },
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
