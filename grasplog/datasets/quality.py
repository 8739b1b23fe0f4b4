"""Fitting the heap pass's mask-quality model (``grasplog train quality``).

The model (:mod:`grasplog.pipeline.learned.quality`) learns which of the heap pass's
instances are whole objects from the heap pass's own output on scenes nobody else uses:
bench-v1 seeds from :data:`~grasplog.datasets.training.QUALITY_SEED_BASE` whose table
finish was never trained on (never a training scene, never a validation scene settings
are chosen on, never one the benchmarks evaluate on). Each instance that replaces the
first pass's is a row; its target is 1 when its mask overlaps a ground-truth object at
IoU >= 0.5. Scenes are rendered deterministically from their seeds, the stages run at
the given thread count and the fit has no randomness, so the same options give the
same file.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from grasplog.errors import InputError
from grasplog.pipeline.learned.quality import FitSettings

__all__ = ["QualityFitReport", "fit_quality_model", "rank_auc"]


@dataclass(frozen=True, slots=True)
class QualityFitReport:
    """What a fit wrote, and how well its scores rank the instances it was fitted on."""

    path: Path
    sha256: str
    scenes: int
    instances: int
    whole: int
    auc_network: float
    auc_model: float
    elapsed_s: float

    def summary(self) -> str:
        """One line for the terminal."""
        return (
            f"wrote {self.path} (sha256 {self.sha256[:12]}…): {self.instances} heap-pass instances on "
            f"{self.scenes} scenes, {self.whole} of them whole objects (mask IoU >= 0.5); how well the "
            f"scores rank them (AUC, in-sample): the network's {self.auc_network:.3f}, the model's "
            f"{self.auc_model:.3f}, in {self.elapsed_s:.0f} s"
        )


def rank_auc(scores: npt.NDArray[np.float64], positive: npt.NDArray[np.bool_]) -> float:
    """The probability that a positive row outscores a negative one (ties count half)."""
    pos, neg = scores[positive], scores[~positive]
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    order = np.sort(neg)
    below = np.searchsorted(order, pos, side="left")
    ties = np.searchsorted(order, pos, side="right") - below
    return float((below + 0.5 * ties).sum() / (pos.size * neg.size))


def fit_quality_model(
    output: Path,
    *,
    weights: str | None = None,
    scenes: int = 3000,
    threads: int = 1,
    assignments: Sequence[str] = (),
    settings: FitSettings | None = None,
    show_progress: bool = False,
    command: str | None = None,
) -> QualityFitReport:
    """Fit the mask-quality model of the heap pass that ``assignments`` configure (they
    must name ``segment.heap_weights``) on ``weights``' first pass; write it to ``output``."""
    from grasplog.datasets.confusion import fit_command
    from grasplog.datasets.presets import scene_spec
    from grasplog.datasets.synthetic import render_scene
    from grasplog.datasets.training import QUALITY_SEED_BASE, held_out_seeds
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.learned.quality import fit_mlp, mlp_forward, save_mask_quality
    from grasplog.pipeline.registry import get_stage
    from grasplog.pipeline.stages.segment_learned import LearnedSegmenter, heap_model
    from grasplog.progress import progress
    from grasplog.replay.metrics import mask_iou_matrix

    if weights is None:
        from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig

        weights = LearnedSegmentConfig().weights
    if scenes < 1:
        msg = f"--scenes must be >= 1, got {scenes}; the shipped model used 3000"
        raise InputError(msg)
    start = time.perf_counter()
    config = apply_overrides(
        segmenter="learned",
        assignments=[
            f"pipeline.threads={threads}",
            f'segment.weights="{weights}"',
            *assignments,
            # the model learns from the network's own scores
            'segment.heap_quality=""',
        ],
    )
    seg_cfg = config.stage("segment")
    if seg_cfg.impl != "learned" or not getattr(seg_cfg.params, "heap_weights", ""):
        msg = "the mask-quality model scores the heap pass's instances; name its weights with --set segment.heap_weights='\"heap-v4\"'"
        raise InputError(msg)
    segmenter = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, config.context)
    assert isinstance(segmenter, LearnedSegmenter)
    rows: list[npt.NDArray[np.float64]] = []
    whole: list[bool] = []
    network_scores: list[float] = []
    seeds = held_out_seeds(scenes, first=QUALITY_SEED_BASE)
    for seed in progress(seeds, total=len(seeds), desc="fit quality", unit="scene", enabled=show_progress):
        scene = render_scene(scene_spec("bench-v1", seed=seed))
        found = segmenter.heap_instances(scene.observation)
        if not found:
            continue
        iou = mask_iou_matrix([inst.mask for inst, _ in found], [t.mask for t in scene.truth])
        best = iou.max(axis=1) if iou.shape[1] else np.zeros(len(found))
        for (inst, features), value in zip(found, best.tolist(), strict=True):
            rows.append(features)
            whole.append(value >= 0.5)
            network_scores.append(inst.score)
    positive = np.asarray(whole, bool)
    if positive.size == 0 or positive.all() or not positive.any():
        msg = f"the heap pass found {positive.size} instances on {scenes} scenes, {int(positive.sum())} of them whole objects; a fit needs both kinds: use more --scenes"
        raise InputError(msg)
    features = np.stack(rows)
    settings = FitSettings() if settings is None else settings
    mean, scale, w1, b1, w2, b2 = fit_mlp(features, positive.astype(np.float64), settings)
    models = tuple(segmenter.model_info())
    (model_name, model_sha256) = models[0]
    heap = heap_model(models)
    assert heap is not None
    kinds = segmenter.spec.kinds
    sha256 = save_mask_quality(
        output,
        kinds=kinds,
        mean=mean,
        scale=scale,
        hidden_weights=w1,
        hidden_bias=b1,
        output_weights=w2,
        output_bias=b2,
        provenance={
            "segmenter": model_name,
            "segmenter_sha256": model_sha256,
            "heap": heap[0],
            "heap_sha256": heap[1],
            "scenes": scenes,
            "seeds": f"bench-v1, the first {scenes} from {QUALITY_SEED_BASE} with a held-out table finish",
            "target": "the instance's mask overlaps a ground-truth object at IoU >= 0.5",
            "threads": threads,
            "assignments": list(assignments),
            "fit": dataclasses.asdict(settings),
            "instances": int(positive.size),
            "whole": int(positive.sum()),
            "command": command
            or fit_command(
                "quality", weights, scenes=scenes, threads=threads, assignments=assignments, output=output
            ),
        },
    )
    model_logits = mlp_forward((features - mean) / scale, w1, b1, w2, b2)[1]
    return QualityFitReport(
        path=output,
        sha256=sha256,
        scenes=scenes,
        instances=int(positive.size),
        whole=int(positive.sum()),
        auc_network=rank_auc(np.asarray(network_scores, np.float64), positive),
        auc_model=rank_auc(model_logits, positive),
        elapsed_s=time.perf_counter() - start,
    )
