"""Per-stage latency of the classical pipeline on one core (run on demand).

    .venv/bin/python benchmarks/pipeline_speed.py [--scenes 12] [--runs 5] [--segmenter classical]

Pinned to CPU 0 (``os.sched_setaffinity``), every thread count 1 (OpenCV, OpenMP,
BLAS). Stage latencies are the thread's CPU time (``time.thread_time_ns``): on a shared
machine, wall time also counts the time other processes hold the core (the wall-clock
total is printed beside it). bench-v1 scenes are rendered first (not timed) at 640×480 and 1280×720; each
run passes every scene through the pipeline (its default stages, with ``--segmenter``
classical unless told otherwise: the target is the classical chain's) and takes each stage's median and
p95 latency; the figures are the medians over ``--runs`` runs.

Baseline, measured in the same run on the same detections: the seed-faithful grasp
step, with LSD on the whole frame instead of the object's crop and seed 002's rotation
search as 90 full-frame ``warpAffine`` turns instead of turning hull points. The
baseline pipeline is the measured pipeline with its grasp stage replaced by that one.
Target: the whole classical pipeline at ≥ 30 frames/s at 640×480. The last line is
one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasplog.datasets.synthetic import make_scene  # noqa: E402
from grasplog.pipeline.config import apply_overrides  # noqa: E402
from grasplog.pipeline.core import Pipeline  # noqa: E402
from grasplog.pipeline.rotation_search import rotation_search_warp  # noqa: E402
from grasplog.pipeline.stages.grasp import RulesGraspStage  # noqa: E402
from grasplog.types import DetectionArray, Observation  # noqa: E402

SLOT_ORDER = ("segment", "classify", "refine", "depth", "grasp", "locate", "plan")


def seed_faithful_grasp(observation: Observation, detections: DetectionArray, lsd: Any) -> None:
    """The grasp step as the seeds run it: LSD on the full frame, 90 full-frame warps per object."""
    for det in detections.detections:
        frame = det.mask.astype(np.uint8) * np.uint8(255)
        lsd.detect(frame)
        rotation_search_warp(det.mask)


def p95(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]


def measure(
    width: int, height: int, *, scenes: int, runs: int, first_seed: int, segmenter: str = "classical"
) -> dict[str, Any]:
    config = apply_overrides(segmenter=segmenter, assignments=["pipeline.threads=1"])
    pipeline = Pipeline(config)
    cv2.setNumThreads(1)
    observations = [
        make_scene(seed=first_seed + i, preset="bench-v1", width=width, height=height).observation
        for i in range(scenes)
    ]
    grasp_stage = RulesGraspStage(config.stage("grasp").params, config.context)
    lsd = cv2.createLineSegmentDetector()
    for obs in observations[:2]:  # warm-up: first calls allocate
        pipeline.run(obs)
    per_run: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for _ in range(runs):
        samples: dict[str, list[float]] = defaultdict(list)
        for obs in observations:
            wall_start = time.perf_counter_ns()
            out = pipeline.run(obs, timer=time.thread_time_ns)
            samples["total_wall"].append((time.perf_counter_ns() - wall_start) / 1e6)
            total = 0.0
            for slot, ns in out.latency_ns:
                samples[slot].append(ns / 1e6)
                total += ns / 1e6
            samples["total"].append(total)
            # Same-run comparison of both grasp steps on the same (classified) detections.
            detections = out.detections
            if detections is not None and out.object_depths is not None:
                start = time.thread_time_ns()
                grasp_stage(obs, detections, out.object_depths)
                mine = (time.thread_time_ns() - start) / 1e6
                start = time.thread_time_ns()
                seed_faithful_grasp(obs, detections, lsd)
                seed = (time.thread_time_ns() - start) / 1e6
            else:
                mine = seed = 0.0
            samples["grasp_only"].append(mine)
            samples["grasp_seed_faithful"].append(seed)
            samples["total_seed_faithful"].append(total - mine + seed)
            samples["objects"].append(float(len(detections.detections)) if detections is not None else 0.0)
        for key, values in samples.items():
            per_run[key].append((statistics.median(values), p95(values)))
    return {
        key: (statistics.median(m for m, _ in vals), statistics.median(p for _, p in vals))
        for key, vals in per_run.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=20_000)
    parser.add_argument(
        "--segmenter", default="classical", help="classical (the target's chain), learned or torchscript:PATH"
    )
    args = parser.parse_args()
    os.sched_setaffinity(0, {0})
    results = {}
    for width, height in ((640, 480), (1280, 720)):
        stats = measure(
            width,
            height,
            scenes=args.scenes,
            runs=args.runs,
            first_seed=args.first_seed,
            segmenter=args.segmenter,
        )
        results[f"{width}x{height}"] = stats
        print(f"{width}×{height}: {args.scenes} bench-v1 scenes, median of {args.runs} runs, CPU 0, 1 thread")
        print(f"  {'stage':<24}{'median ms':>10}{'p95 ms':>10}")
        for key in (*SLOT_ORDER, "total", "total_wall"):
            if key in stats:
                med, high = stats[key]
                print(f"  {key:<24}{med:10.2f}{high:10.2f}")
        for key, label in (
            ("grasp_only", "grasp (crop + hull), again"),
            ("grasp_seed_faithful", "grasp, seed-faithful"),
            ("total_seed_faithful", "total, seed-faithful"),
        ):
            med, high = stats[key]
            print(f"  {label:<24}{med:10.2f}{high:10.2f}")
        total = stats["total"][0]
        base = stats["total_seed_faithful"][0]
        print(
            f"  → {1000 / total:.1f} frames/s (p95 {1000 / stats['total'][1]:.1f}); seed-faithful grasp step: "
            f"{1000 / base:.1f} frames/s; wall clock {1000 / stats['total_wall'][0]:.1f} frames/s; "
            f"objects per frame (median) {stats['objects'][0]:.0f}"
        )
    vga = results["640x480"]
    fps = 1000.0 / vga["total"][0]
    fps_base = 1000.0 / vga["total_seed_faithful"][0]
    summary: dict[str, Any] = {
        "benchmark": "pipeline_speed",
        "value": round(fps, 1),
        "unit": "frames_per_s_640x480_one_core",
        "baseline": round(fps_base, 1),
        "ratio": round(fps / fps_base, 2),
        "target": 30,
    }
    for res, stats in results.items():
        for key in (*SLOT_ORDER, "total", "total_wall", "grasp_seed_faithful"):
            if key in stats:
                summary[f"{key}_ms_{res}"] = [round(stats[key][0], 3), round(stats[key][1], 3)]
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
