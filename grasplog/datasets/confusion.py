"""Fitting the fused classifier's shape-confusion table (``grasplog train fusion``).

The table counts, per true subcategory, what the shape classifier calls the masks one
learned segmenter finds on validation scenes: bench-v1 seeds from
:data:`~grasplog.datasets.training.VALIDATION_SEED_BASE` whose table finish was never
trained on (never a training scene, never one the benchmarks evaluate on). A detection
counts when it matches a ground-truth object at mask IoU ≥ 0.5 (COCO greedy matching by
score); the rest tell nothing about classes. Scenes are rendered deterministically from
their seeds and the stages run at the given thread count, so the same options give the
same table.
"""

from __future__ import annotations

import shlex
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from grasplog.errors import InputError
from grasplog.types import Subcategory

__all__ = ["FusionFitReport", "fit_command", "fit_fusion_table"]


@dataclass(frozen=True, slots=True)
class FusionFitReport:
    """What a fit wrote: the table's path and sha256, scenes and objects counted, accuracy."""

    path: Path
    sha256: str
    scenes: int
    objects: int
    shape_accuracy: float
    model_accuracy: float
    fused_accuracy: float
    elapsed_s: float

    def summary(self) -> str:
        """One line for the terminal."""
        return (
            f"wrote {self.path} (sha256 {self.sha256[:12]}…): {self.objects} objects on {self.scenes} validation scenes; "
            f"subcategory accuracy on them: shape {self.shape_accuracy:.3f}, segmenter {self.model_accuracy:.3f}, "
            f"fused {self.fused_accuracy:.3f} (in-sample) in {self.elapsed_s:.0f} s"
        )


def fit_command(
    what: str,
    weights: str,
    *,
    scenes: int,
    threads: int,
    assignments: Sequence[str],
    output: Path,
    flags: Sequence[str] = (),
) -> str:
    """The ``grasplog train <what>`` command line that makes a fitted file, as recorded in
    it (``flags``: what-specific ones, such as ``--agreement``)."""
    return shlex.join(
        [
            "grasplog",
            "train",
            what,
            "--weights",
            weights,
            "--scenes",
            str(scenes),
            "--threads",
            str(threads),
            *flags,
            *[f"--set={a}" for a in assignments],
            "-o",
            str(output),
        ]
    )


def fit_fusion_table(
    output: Path,
    *,
    weights: str | None = None,
    scenes: int = 1200,
    threads: int = 1,
    assignments: Sequence[str] = (),
    show_progress: bool = False,
    command: str | None = None,
) -> FusionFitReport:
    """Count the shape classifier's calls on ``weights``' masks (default: the learned
    stage's default weights); write the table to ``output``.

    ``assignments`` are ``--set`` overrides for the segment and classify stages (the
    table is only valid for the settings it was fitted with; they are recorded).
    """
    import numpy as np

    from grasplog.datasets.presets import scene_spec
    from grasplog.datasets.synthetic import render_scene
    from grasplog.datasets.training import VALIDATION_SEED_BASE, held_out_seeds
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.registry import get_stage
    from grasplog.pipeline.shape_confusion import (
        ShapeConfusion,
        count_pairs,
        detection_contexts,
        save_shape_confusion,
    )
    from grasplog.pipeline.stages.classify import FusedClassifier, FusedClassifyConfig, shape_params
    from grasplog.pipeline.stages.segment_learned import heap_model
    from grasplog.progress import progress
    from grasplog.replay.metrics import mask_iou_matrix, match_frame
    from grasplog.types import SUBCATEGORIES

    if weights is None:
        from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig

        weights = LearnedSegmentConfig().weights
    if scenes < 1:
        msg = f"--scenes must be >= 1, got {scenes}; the shipped table used 1200"
        raise InputError(msg)
    start = time.perf_counter()
    config = apply_overrides(
        segmenter="learned",
        assignments=[
            f"pipeline.threads={threads}",
            f'segment.weights="{weights}"',
            'classify.impl="shape"',
            *assignments,
        ],
    )
    if config.stage("classify").impl != "shape":
        msg = f"the table counts the shape classifier's calls; drop the --set classify.impl you gave (got {config.stage('classify').impl!r})"
        raise InputError(msg)
    seg_cfg, cls_cfg = config.stage("segment"), config.stage("classify")
    segmenter = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, config.context)
    shape = get_stage("classify", cls_cfg.impl).factory(cls_cfg.params, config.context)
    triples: list[tuple[str, Subcategory, Subcategory]] = []
    model_calls: list[tuple[float, ...]] = []
    seeds = held_out_seeds(scenes, first=VALIDATION_SEED_BASE)
    for seed in progress(seeds, total=len(seeds), desc="fit fusion", unit="scene", enabled=show_progress):
        scene = render_scene(scene_spec("bench-v1", seed=seed))
        dets = shape(scene.observation, segmenter.segment(scene.observation))
        iou = mask_iou_matrix([d.mask for d in dets], [t.mask for t in scene.truth])
        match = match_frame(iou, [d.score for d in dets], threshold=0.5)
        contexts = detection_contexts([d.mask for d in dets], [d.bbox_px for d in dets])
        for det, j, context in zip(dets.detections, match.pred_to_truth, contexts, strict=True):
            if j >= 0:
                triples.append((context, scene.truth[j].subcategory, det.subcategory))
                model_calls.append(det.subcategory_probs)
    if not triples:
        msg = f"no detection of {weights} matched an object on {scenes} validation scenes; check the weights with benchmarks/segmenter_accuracy.py"
        raise InputError(msg)
    counts = count_pairs(triples)
    models = tuple(segmenter.model_info())
    (model_name, model_sha256) = models[0]
    heap = heap_model(models)  # with a heap pass, its weights make masks and probabilities too
    sha256 = save_shape_confusion(
        output,
        counts,
        {
            "segmenter": model_name,
            "segmenter_sha256": model_sha256,
            **({"heap": heap[0], "heap_sha256": heap[1]} if heap is not None else {}),
            "scenes": scenes,
            "seeds": f"bench-v1, the first {scenes} from {VALIDATION_SEED_BASE} with a held-out table finish",
            "match": "COCO greedy matching by score at mask IoU >= 0.5",
            "threads": threads,
            "assignments": list(assignments),
            "shape_params": shape_params(cls_cfg.params),
            "objects": len(triples),
            "objects_by_context": {c: sum(t[0] == c for t in triples) for c in counts},
            "command": command
            or fit_command(
                "fusion", weights, scenes=scenes, threads=threads, assignments=assignments, output=output
            ),
        },
    )
    # in-sample accuracies, to see at once what the table buys
    fused_params = FusedClassifyConfig(**shape_params(cls_cfg.params))
    table = ShapeConfusion(name=output.stem, counts=counts, sha256=sha256, provenance={})
    fused = FusedClassifier(fused_params, config.context, table)
    shape_ok = np.mean([t == s for _, t, s in triples])
    model_ok = np.mean(
        [SUBCATEGORIES[int(np.argmax(p))] == t for p, (_, t, _) in zip(model_calls, triples, strict=True)]
    )
    fused_ok = np.mean(
        [fused.decide(p, s, c) == t for p, (c, t, s) in zip(model_calls, triples, strict=True)]
    )
    return FusionFitReport(
        path=output,
        sha256=sha256,
        scenes=scenes,
        objects=len(triples),
        shape_accuracy=float(shape_ok),
        model_accuracy=float(model_ok),
        fused_accuracy=float(fused_ok),
        elapsed_s=time.perf_counter() - start,
    )
