"""The learned segmenter's decoding ceiling: the decoder run on the ground-truth targets.

For each bench-v1 held-out scene (the scenes of ``segmenter_accuracy.py``), the training
targets of the scene (``encode_targets``: foreground, centre heatmap, offsets, core,
classes) are turned into the network output that decodes to them
(``targets.ideal_output``) and decoded with the learned stage's decoding (the config's,
``--set segment.K=V`` to change it). The class-agnostic mask AP50 of those instances is
the most any network trained on those targets can score with that decoding: the gap
between it and 1 is the representation's and the decoder's, the gap between the network
and it is the network's.

Representations, each with its ceiling per scenario:

- ``core``: the default weights' targets (distance-to-edge seeds at the output
  resolution, half the network input);
- ``core+contact``: the same with the core cut on the contact band
  (``grasplog train segmenter --contact-core``);
- ``fine core+contact``: the core at the input resolution (``--fine-channels 8
  --fine-core --contact-core``);
- ``centers``: the centre heatmap and offsets (``segment.grouping = "centers"``);
- ``core+embed``: the core seeds, then the pixel embedding (``--embed-channels 8``)
  splits and merges them (``segment.embed_split = embed_merge = 1.5``, the distance
  between the discriminative loss's pull and push margins).

Baseline, in the same run on the same scenes: the default weights' network, its own
classes ignored (class-agnostic AP50), next to its ``core`` ceiling.

Usage::

    .venv/bin/python benchmarks/segmenter_ceiling.py --scenes 200

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))

from segmenter_accuracy import SCENARIOS, Tally, bench_scenario, eval_seeds

from grasplog.datasets.presets import scene_spec
from grasplog.datasets.synthetic import Scene, render_scene
from grasplog.datasets.training import TrainingSample, sample_from_scene
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.learned.inference import DecodeParams, RawInstance, decode_outputs
from grasplog.pipeline.learned.model import ModelSpec
from grasplog.pipeline.learned.targets import encode_targets, ideal_output
from grasplog.pipeline.registry import get_stage
from grasplog.progress import progress
from grasplog.types import Detection, DetectionArray

#: name → (spec change, contact band, grouping, decoding change)
REPRESENTATIONS: dict[str, tuple[dict[str, object], bool, str, dict[str, object]]] = {
    "core": ({}, False, "core", {}),
    "core+contact": ({}, True, "core", {}),
    "fine core+contact": ({"fine_channels": 8, "fine_core": True}, True, "core", {}),
    "centers": ({}, False, "centers", {}),
    "core+embed": ({"embed_channels": 8}, False, "core", {"embed_split": 1.5, "embed_merge": 1.5}),
}

Decode = Callable[[Scene, TrainingSample], list[RawInstance]]


def ceiling_decoder(spec: ModelSpec, params: DecodeParams, *, contact: bool) -> Decode:
    """(scene, its training sample at the network input size) → the instances decoded
    from its own targets (no network)."""

    def run(scene: Scene, sample: TrainingSample) -> list[RawInstance]:
        in_h, in_w = sample.ids.shape
        out_size = (in_w // 2, in_h // 2)
        ids = cv2.resize(sample.ids, out_size, interpolation=cv2.INTER_NEAREST)
        depth = cv2.resize(sample.depth_mm, out_size, interpolation=cv2.INTER_NEAREST)
        targets = encode_targets(
            spec,
            ids,
            sample.classes,
            fine_ids=sample.ids if spec.has_fine else None,
            contact_core=contact,
            depth_mm=depth,
            fine_depth_mm=sample.depth_mm if spec.has_fine else None,
        )
        color = scene.observation.color
        return decode_outputs(
            spec,
            ideal_output(spec, targets),
            frame_width=color.width,
            frame_height=color.height,
            params=params,
        )

    return run


def as_detections(instances: Sequence[RawInstance], width: int, height: int) -> DetectionArray:
    """Instances as a class-agnostic DetectionArray (for the AP tally)."""
    dets = tuple(
        Detection(
            instance_id=i + 1,
            bbox_px=inst.bbox_px,
            category="columnar",
            subcategory="plain",
            score=float(inst.score),
            mask=inst.mask,
        )
        for i, inst in enumerate(instances)
    )
    return DetectionArray(stamp_ns=0, width=width, height=height, detections=dets)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--set", action="append", default=[], metavar="segment.K=V", help="learned stage parameter"
    )
    args = parser.parse_args(argv)
    config = apply_overrides(segmenter="learned", assignments=[f"pipeline.threads={args.threads}", *args.set])
    seg_cfg = config.stage("segment")
    segmenter = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, config.context)
    spec: ModelSpec = segmenter.spec
    base: DecodeParams = segmenter.decode_params
    decoders: dict[str, Decode] = {}
    for name, (change, contact, grouping, decoding) in REPRESENTATIONS.items():
        # centres: the heatmap alone finds them (the stage's vote density is for noisy offsets)
        params = dataclasses.replace(base, grouping=grouping, **decoding)  # type: ignore[arg-type]
        if grouping == "centers":
            params = dataclasses.replace(params, vote_weight=0.0, center_threshold=0.3)
        decoders[name] = ceiling_decoder(dataclasses.replace(spec, **change), params, contact=contact)  # type: ignore[arg-type]
    seeds = eval_seeds(args.scenes)
    print(f"{len(seeds)} bench-v1 held-out scenes; decoding {seg_cfg.params.weights}'s: {base}")
    tallies: dict[str, dict[str, Tally]] = defaultdict(lambda: defaultdict(Tally))
    for seed in progress(seeds, total=len(seeds), desc="scenes", unit="scene", enabled=sys.stderr.isatty()):
        scenario = bench_scenario(seed)
        scene = render_scene(scene_spec("bench-v1", seed=seed))
        color = scene.observation.color
        runs = {"network": segmenter.segment(scene.observation)}
        # one sample for every representation: they share the network's input size
        sample = sample_from_scene(scene, spec)
        for name, decode in decoders.items():
            runs[name] = as_detections(decode(scene, sample), color.width, color.height)
        for name, dets in runs.items():
            for group in ("all", scenario):
                tallies[name][group].add(scene, dets, scenario=None)
    names = ["network", *REPRESENTATIONS]
    figures = {n: {g: tallies[n][g].summary()["ap50_agnostic"] for g in ("all", *SCENARIOS)} for n in names}
    recall = {n: {g: tallies[n][g].summary()["recall50"] for g in ("all", *SCENARIOS)} for n in names}
    print(
        "\nClass-agnostic mask AP50 (recall at IoU 0.5): the network, and the ceiling of each representation"
    )
    print(f"{'scenes':<10} " + " ".join(f"{n:>19}" for n in names))
    for group in ("all", *SCENARIOS):
        cells = " ".join(f"{figures[n][group]:>10.3f} ({recall[n][group]:.3f})" for n in names)
        print(f"{group:<10} {cells}")
    value = figures["core"]["all"]
    baseline = figures["network"]["all"]
    result = {
        "benchmark": "segmenter_ceiling",
        "value": round(value, 4),
        "unit": "ap50_agnostic_ceiling",
        "baseline": round(baseline, 4),
        "baseline_is": f"the {seg_cfg.params.weights} network on the same scenes",
        "ratio": round(baseline / value, 4) if value else None,
        "scenes": len(seeds),
        "ceiling": {n: {g: round(v, 4) for g, v in figures[n].items()} for n in REPRESENTATIONS},
        "network": {g: round(v, 4) for g, v in figures["network"].items()},
        "recall": {n: {g: round(v, 4) for g, v in recall[n].items()} for n in names},
    }
    print(json.dumps(result, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
