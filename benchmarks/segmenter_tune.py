"""Choose the learned segmenter's decoding parameters on validation scenes (run on demand).

Decoding (core threshold, seed merging, minimum seed size) turns one network's output
into instances, and the best values differ from one set of weights to the next. This
script tries a grid of them on **validation** scenes, bench-v1 seeds from
``EVAL_SEED_BASE + 1 000 000`` with a held-out table finish: never a training seed, and
never one of ``segmenter_accuracy.py``'s (which start at ``EVAL_SEED_BASE`` and take a few
hundred), so a choice made here does not leak into the benchmark's figures. Check the
choice afterwards with ``segmenter_accuracy.py --set ...``.

The criterion is the mean over the four bench-v1 scenarios of class-aware mask AP50 (each
scenario counts alike, as the targets do); the two real captures' mask IoUs and pieces
are printed beside it, and a setting that loses one of them (IoU < 0.5) or cuts it into
more than one kept detection is never chosen.

Usage::

    .venv/bin/python benchmarks/segmenter_tune.py --weights segmenter-v10 --scenes 100 \\
        --grid segment.core_threshold=0.3,0.4,0.5 --grid segment.seam_core=0,0.3

The last line printed is one JSON object: the best setting, its score, and the score of
the current defaults (the baseline) from the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from segmenter_accuracy import (
    CLASSIFIERS,
    SCENARIOS,
    Segment,
    build_segmenter,
    eval_seeds,
    evaluate,
    evaluate_real,
    print_tables,
)

from grasplog.datasets.training import VALIDATION_SEED_BASE
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig


def validation_seeds(n: int) -> list[int]:
    """The first ``n`` bench-v1 seeds from VALIDATION_SEED_BASE with a held-out table finish."""
    return eval_seeds(n, first=VALIDATION_SEED_BASE)


def parse_grid(items: Sequence[str]) -> list[tuple[str, ...]]:
    """``["segment.a=1,2", "segment.b=x"]`` → every combination as ``--set`` assignments."""
    axes: list[list[str]] = []
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.startswith(("segment.", "classify.")) or not values:
            msg = f"--grid expects segment.PARAM=V1,V2,... or classify.PARAM=V1,V2,..., got {item!r}; for example segment.core_threshold=0.3,0.5"
            raise SystemExit(msg)
        axes.append([f"{key}={v}" for v in values.split(",")])
    return [tuple(combo) for combo in itertools.product(*axes)] if axes else [()]


def score(groups: dict[str, dict[str, float]]) -> float:
    """Mean class-aware AP50 over the scenarios present."""
    values = [groups[s]["ap50"] for s in SCENARIOS if s in groups and not math.isnan(groups[s]["ap50"])]
    return sum(values) / len(values) if values else math.nan


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--weights",
        default=LearnedSegmentConfig().weights,
        help="shipped weights name or a .pt file (default: the learned stage's)",
    )
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--grid", action="append", default=[], metavar="segment.K=V1,V2", help="one axis of the grid"
    )
    parser.add_argument(
        "--classes",
        choices=CLASSIFIERS,
        default="segmenter",
        help="classifier on the masks (default segmenter: the model's own classes; fused: with the shipped table fitted on the weights)",
    )
    args = parser.parse_args(argv)
    combos = parse_grid(args.grid)
    names = ["defaults"] + [",".join(c) for c in combos if c]
    segmenters: dict[str, Segment] = {}
    for name, combo in zip(names, [(), *[c for c in combos if c]], strict=True):
        segmenters[name] = build_segmenter(
            args.weights, threads=args.threads, sets=combo, classes=args.classes
        )[0]
    seeds = validation_seeds(args.scenes)
    print(
        f"{args.weights}: {len(names)} settings on {len(seeds)} validation scenes, seeds {seeds[0]}..{seeds[-1]}"
    )
    tallies = evaluate(segmenters, seeds, show_progress=sys.stderr.isatty())
    with contextlib.redirect_stdout(io.StringIO()):
        summary = print_tables(tallies)
    real = evaluate_real(segmenters)
    print(
        f"\n{'setting':<60} {'score':>6} "
        + " ".join(f"{s:>9}" for s in SCENARIOS)
        + "  real captures (IoU/pieces)"
    )
    scores: dict[str, float] = {}
    for name in names:
        groups = summary[name]
        scores[name] = score(groups)
        cells = " ".join(f"{groups[s]['ap50']:9.3f}" if s in groups else f"{'n/a':>9}" for s in SCENARIOS)
        captures = " ".join(f"{r.iou:.2f}/{r.pieces}" for r in real[name].values())
        print(f"{name:<60} {scores[name]:6.3f} {cells}  {captures}")
    # a setting that misses a real object, or cuts it into pieces, is never chosen
    eligible = [n for n in names if all(r.whole for r in real[n].values()) and not math.isnan(scores[n])]
    best = max(eligible, key=lambda n: scores[n]) if eligible else "defaults"
    print(f"\nbest: {best} (score {scores[best]:.3f}; the defaults {scores['defaults']:.3f})")
    baseline = scores["defaults"]
    print(
        json.dumps(
            {
                "benchmark": "segmenter_tune",
                "weights": args.weights,
                "value": round(scores[best], 4),
                "unit": "mean_scenario_mask_ap50",
                "baseline": round(baseline, 4),
                "ratio": round(scores[best] / baseline, 3) if baseline else None,
                "best": best,
                "scenes": len(seeds),
                "real_captures_iou": {c: r.iou for c, r in real[best].items()},
                "real_captures_pieces": {c: r.pieces for c, r in real[best].items()},
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
