"""Learned segmenter latency per 640×480 frame on one CPU core (target ≤ 60 ms).

Runs ``segment.learned`` with ``pipeline.threads = 1`` (torch pinned to one intra-op
thread, deterministic algorithms on) on rendered bench-v1 frames, so decoding sees
real instance counts, and reports the median and the minimum over the frames, split
into network input, forward pass and decoding. The classical segmenter runs on the same
frames in the same process as the baseline. Latencies are the calling thread's CPU time
(``time.thread_time``; torch runs its one intra-op thread in the caller), which is the
latency of an idle core: wall time on this shared machine also counts the time other
processes hold the core. The load average is printed beside them.

Usage::

    .venv/bin/python benchmarks/segmenter_speed.py [--frames 30] [--weights segmenter-v10] [--set segment.K=V] [--preset tools]

``--preset`` renders the frames of another scene preset (``tools``: every frame a heap of
small tools, the frames the heap pass, ``segment.heap_weights``, runs on).

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence

import numpy as np

from grasplog.datasets.presets import scene_spec
from grasplog.datasets.synthetic import render_scene
from grasplog.pipeline.config import apply_overrides, layer_assignments, load_config_file
from grasplog.pipeline.registry import get_stage
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig

TARGET_MS = 60.0


def _ms(values: Sequence[float]) -> tuple[float, float]:
    return float(np.median(values)) * 1000, float(np.min(values)) * 1000


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument(
        "--weights", default=LearnedSegmentConfig().weights, help="shipped name or .pt (default: the stage's)"
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="segment.K=V", help="learned stage parameter"
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="partial TOML config or a shipped one by name (heap-pass, heap-pass-turns); --set wins",
    )
    parser.add_argument("--preset", default="bench-v1", help="scene preset of the frames (default bench-v1)")
    args = parser.parse_args(argv)
    if args.config:
        args.set = [*layer_assignments(load_config_file(args.config)), *args.set]

    import torch

    from grasplog.pipeline.depthmap import depth_in_color_frame
    from grasplog.pipeline.learned.inference import decode_outputs, prepare_input
    from grasplog.pipeline.table import table_heights_m

    config = apply_overrides(
        segmenter="learned",
        # the benchmarks' low score threshold: the most detections to decode (the worst case)
        assignments=[
            "pipeline.threads=1",
            f'segment.weights="{args.weights}"',
            "segment.score_threshold=0.05",
            *args.set,
        ],
    )
    stage = config.stage("segment")
    learned = get_stage("segment", "learned").factory(stage.params, config.context)
    classical_cfg = apply_overrides(segmenter="classical", assignments=["pipeline.threads=1"]).stage(
        "segment"
    )
    classical = get_stage("segment", "classical").factory(classical_cfg.params, config.context)
    scenes = [render_scene(scene_spec(args.preset, seed=(1 << 41) + i)) for i in range(args.frames)]
    params = sum(p.numel() for p in learned.network.parameters())
    print(
        f"model {learned.model_info()[0][0]}: {params} parameters, input width {learned.spec.input_width} px"
    )
    print(f"torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.2f}")

    for scene in scenes[:3]:  # warm-up
        learned.segment(scene.observation)
    total, prep, fwd, dec, base = [], [], [], [], []
    counts = []
    for scene in scenes:
        obs = scene.observation
        t0 = time.thread_time()
        dets = learned.segment(obs)
        t1 = time.thread_time()
        total.append(t1 - t0)
        counts.append(len(dets))
        # the same work split into its parts
        t0 = time.thread_time()
        # the stage's own input: with the plane feature, the heights above the table plane
        # (the plane itself is cached per frame by then, as in a pipeline where the grasp
        # stage asks for it too)
        height_m = table_heights_m(obs, seed=0) if learned.spec.depth_feature == "plane" else None
        x = torch.from_numpy(
            prepare_input(learned.spec, obs.color.rgb(), depth_in_color_frame(obs), height_m=height_m)
        )[None]
        t1 = time.thread_time()
        with torch.inference_mode():
            raw = learned.network(x.contiguous(memory_format=torch.channels_last))
        t2 = time.thread_time()
        decode_outputs(
            learned.spec,
            raw,
            frame_width=obs.color.width,
            frame_height=obs.color.height,
            params=learned.decode_params,
        )
        t3 = time.thread_time()
        prep.append(t1 - t0)
        fwd.append(t2 - t1)
        dec.append(t3 - t2)
        t0 = time.thread_time()
        classical.segment(obs)
        base.append(time.thread_time() - t0)
    print(f"{len(scenes)} frames of 640×480, {np.mean(counts):.1f} detections per frame")
    print(f"{'part':<22} {'median ms':>10} {'min ms':>8}")
    for name, values in (
        ("learned, whole stage", total),
        ("  input (resize, depth)", prep),
        ("  forward", fwd),
        ("  decode", dec),
        ("classical (baseline)", base),
    ):
        med, low = _ms(values)
        print(f"{name:<22} {med:>10.1f} {low:>8.1f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    med, low = _ms(total)
    base_med, _ = _ms(base)
    result = {
        "benchmark": "segmenter_speed",
        "value": round(med, 2),
        "min": round(low, 2),
        "unit": "ms_per_frame_1_thread",
        "baseline": round(base_med, 2),
        "ratio": round(med / base_med, 3),
        "target": TARGET_MS,
        "preset": args.preset,
    }
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
