"""Fitting the heap pass's mask-quality model (``grasplog train quality``) and its class
model (``grasplog train classes``).

Both models (:mod:`grasplog.pipeline.learned.quality`, :mod:`grasplog.pipeline.learned.classes`)
learn from the heap pass's own output, run without either model, on scenes nobody else
uses: bench-v1 seeds from :data:`~grasplog.datasets.training.QUALITY_SEED_BASE` whose
table finish was never trained on (never a training scene, never a validation scene
settings are chosen on, never one the benchmarks evaluate on). Each instance that
replaces the first pass's is a row. The quality model's target is 1 when its mask
overlaps a ground-truth object at IoU >= 0.5; the class model learns from those whole
instances only, the object's subcategory its target. Scenes are rendered
deterministically from their seeds, the stages run at the given thread count and the
fits draw from their own seeded generators, so the same options give the same file.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from grasplog.errors import InputError
from grasplog.pipeline.learned.mlp import FitSettings

if TYPE_CHECKING:
    from grasplog.pipeline.learned.inference import RawInstance

__all__ = ["ClassesFitReport", "QualityFitReport", "fit_class_model", "fit_quality_model", "rank_auc"]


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


@dataclass(frozen=True, slots=True)
class _HeapRows:
    """The heap pass's instances on the fitting scenes: each one's features, network
    score and subcategory probabilities, and the ground-truth object its mask overlaps
    most (its IoU and subcategory index, -1 for none)."""

    features: list[npt.NDArray[np.float64]]
    instances: list[RawInstance]
    best_iou: npt.NDArray[np.float64]
    truth_subcategory: npt.NDArray[np.int64]
    models: tuple[tuple[str, str], ...]
    kinds: tuple[str, ...]
    subcategories: tuple[str, ...]
    looks: dict[str, object]
    heap_pass: dict[str, object]


@dataclass(frozen=True, slots=True)
class _FitRun:
    """One ``grasplog train quality|classes`` run: what it fits, on what, into which file."""

    what: str
    output: Path
    weights: str
    scenes: int
    threads: int
    assignments: tuple[str, ...]
    settings: FitSettings
    command: str | None
    agreement: bool = False

    @classmethod
    def of(
        cls,
        what: str,
        output: Path,
        *,
        weights: str | None,
        scenes: int,
        threads: int,
        assignments: Sequence[str],
        settings: FitSettings | None,
        command: str | None,
        agreement: bool = False,
    ) -> _FitRun:
        """The run, its weights defaulting to the learned stage's; ``--scenes`` checked."""
        if scenes < 1:
            msg = f"--scenes must be >= 1, got {scenes}; the shipped model used 3000"
            raise InputError(msg)
        if weights is None:
            from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig

            weights = LearnedSegmentConfig().weights
        return cls(
            what,
            output,
            weights,
            scenes,
            threads,
            tuple(assignments),
            FitSettings() if settings is None else settings,
            command,
            agreement,
        )


def _heap_rows(run: _FitRun, *, show_progress: bool) -> _HeapRows:
    """The rows of the heap pass that the run's assignments configure on its scenes
    (bench-v1 from QUALITY_SEED_BASE), run without its fitted models: they learn from the
    network's own output."""
    from grasplog.datasets.presets import scene_spec
    from grasplog.datasets.synthetic import render_scene
    from grasplog.datasets.training import QUALITY_SEED_BASE, held_out_seeds
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.learned.quality import heap_looks
    from grasplog.pipeline.registry import get_stage
    from grasplog.pipeline.stages.segment_learned import LearnedSegmenter
    from grasplog.progress import progress
    from grasplog.replay.metrics import mask_iou_matrix
    from grasplog.types import SUBCATEGORIES

    config = apply_overrides(
        segmenter="learned",
        assignments=[
            f"pipeline.threads={run.threads}",
            f'segment.weights="{run.weights}"',
            *run.assignments,
            'segment.heap_quality=""',
            'segment.heap_classes=""',
        ],
    )
    seg_cfg = config.stage("segment")
    if seg_cfg.impl != "learned" or not getattr(seg_cfg.params, "heap_weights", ""):
        msg = "the heap pass's models learn from its instances; name its weights with --set segment.heap_weights='\"heap-v4\"'"
        raise InputError(msg)
    segmenter = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, config.context)
    assert isinstance(segmenter, LearnedSegmenter)
    features: list[npt.NDArray[np.float64]] = []
    instances: list[RawInstance] = []
    best_iou: list[float] = []
    truth_sub: list[int] = []
    seeds = held_out_seeds(run.scenes, first=QUALITY_SEED_BASE)
    desc = f"fit {run.what}"
    for seed in progress(seeds, total=len(seeds), desc=desc, unit="scene", enabled=show_progress):
        scene = render_scene(scene_spec("bench-v1", seed=seed))
        found = segmenter.heap_instances(scene.observation, agreement=run.agreement)
        if not found:
            continue
        iou = mask_iou_matrix([inst.mask for inst, _ in found], [t.mask for t in scene.truth])
        for row, (inst, f) in enumerate(found):
            j = int(np.argmax(iou[row])) if iou.shape[1] else -1
            features.append(f)
            instances.append(inst)
            best_iou.append(float(iou[row, j]) if j >= 0 else 0.0)
            truth_sub.append(SUBCATEGORIES.index(scene.truth[j].subcategory) if j >= 0 else -1)
    return _HeapRows(
        features=features,
        instances=instances,
        best_iou=np.asarray(best_iou, np.float64),
        truth_subcategory=np.asarray(truth_sub, np.int64),
        models=tuple(segmenter.model_info()),
        kinds=segmenter.spec.kinds,
        subcategories=segmenter.spec.subcategories,
        looks=heap_looks(
            segmenter.config.heap_scale,
            segmenter.config.heap_second_scale,
            segmenter.config.heap_decodings,
            segmenter.config.heap_orientations,
        ),
        heap_pass={
            f.name: _plain(getattr(segmenter.config, f.name))
            for f in dataclasses.fields(segmenter.config)
            if f.name.startswith("heap_") and f.name not in ("heap_quality", "heap_classes")
        },
    )


def _plain(value: object) -> object:
    """A config value as JSON holds it (tuples as lists)."""
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def _provenance(run: _FitRun, rows: _HeapRows, *, target: str, counts: dict[str, int]) -> dict[str, object]:
    """What a fitted file records of where it came from: the weights, scenes, command,
    every resolved ``segment.heap_*`` key the rows were collected with (so that a change
    of a default shows), and the heap pass's looks and decodings when there is more than
    one (what ``auto`` matches on)."""
    from grasplog.datasets.confusion import fit_command
    from grasplog.datasets.training import QUALITY_SEED_BASE
    from grasplog.pipeline.stages.segment_learned import heap_model

    (model_name, model_sha256) = rows.models[0]
    heap = heap_model(rows.models)
    assert heap is not None
    return {
        "segmenter": model_name,
        "segmenter_sha256": model_sha256,
        "heap": heap[0],
        "heap_sha256": heap[1],
        "scenes": run.scenes,
        "seeds": f"bench-v1, the first {run.scenes} from {QUALITY_SEED_BASE} with a held-out table finish",
        "target": target,
        "threads": run.threads,
        "assignments": list(run.assignments),
        "fit": dataclasses.asdict(run.settings),
        **counts,
        **({"looks": rows.looks} if rows.looks else {}),
        **({"agreement": True} if run.agreement else {}),
        "heap_pass": rows.heap_pass,
        "command": run.command
        or fit_command(
            run.what,
            run.weights,
            scenes=run.scenes,
            threads=run.threads,
            assignments=run.assignments,
            output=run.output,
            flags=("--agreement",) if run.agreement else (),
        ),
    }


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
    agreement: bool = False,
) -> QualityFitReport:
    """Fit the mask-quality model of the heap pass that ``assignments`` configure (they
    must name ``segment.heap_weights``) on ``weights``' first pass; write it to ``output``.
    With ``agreement`` the model sees each instance's agreement with the heap's other
    looks and decodings too (:func:`~grasplog.pipeline.learned.quality.agreement_features`),
    which needs more than one of them."""
    from grasplog.pipeline.learned.quality import fit_mlp, mlp_forward, save_mask_quality

    start = time.perf_counter()
    run = _FitRun.of(
        "quality",
        output,
        weights=weights,
        scenes=scenes,
        threads=threads,
        assignments=assignments,
        settings=settings,
        command=command,
        agreement=agreement,
    )
    rows = _heap_rows(run, show_progress=show_progress)
    if agreement and not rows.looks:
        msg = "--agreement compares each instance with the heap's other looks and decodings, and this heap pass has one of each; add --set segment.heap_second_scale=2.5 or --set 'segment.heap_decodings=[[0.3,1.2,1.0]]'"
        raise InputError(msg)
    positive = rows.best_iou >= 0.5
    if positive.size == 0 or positive.all() or not positive.any():
        msg = f"the heap pass found {positive.size} instances on {scenes} scenes, {int(positive.sum())} of them whole objects; a fit needs both kinds: use more --scenes"
        raise InputError(msg)
    features = np.stack(rows.features)
    mean, scale, w1, b1, w2, b2 = fit_mlp(features, positive.astype(np.float64), run.settings)
    sha256 = save_mask_quality(
        output,
        kinds=rows.kinds,
        mean=mean,
        scale=scale,
        hidden_weights=w1,
        hidden_bias=b1,
        output_weights=w2,
        output_bias=b2,
        agreement=agreement,
        provenance=_provenance(
            run,
            rows,
            target="the instance's mask overlaps a ground-truth object at IoU >= 0.5",
            counts={"instances": int(positive.size), "whole": int(positive.sum())},
        ),
    )
    model_logits = mlp_forward((features - mean) / scale, w1, b1, w2, b2)[1]
    network_scores = np.asarray([inst.score for inst in rows.instances], np.float64)
    return QualityFitReport(
        path=output,
        sha256=sha256,
        scenes=scenes,
        instances=int(positive.size),
        whole=int(positive.sum()),
        auc_network=rank_auc(network_scores, positive),
        auc_model=rank_auc(model_logits, positive),
        elapsed_s=time.perf_counter() - start,
    )


@dataclass(frozen=True, slots=True)
class ClassesFitReport:
    """What a class-model fit wrote, and how often its top class and the network's are
    right on the whole instances it was fitted on."""

    path: Path
    sha256: str
    scenes: int
    instances: int
    accuracy_network: float
    accuracy_model: float
    elapsed_s: float

    def summary(self) -> str:
        """One line for the terminal."""
        return (
            f"wrote {self.path} (sha256 {self.sha256[:12]}…): {self.instances} whole heap-pass instances "
            f"on {self.scenes} scenes; top subcategory right (in-sample): the network's "
            f"{self.accuracy_network:.3f}, the model's {self.accuracy_model:.3f}, in {self.elapsed_s:.0f} s"
        )


def fit_class_model(
    output: Path,
    *,
    weights: str | None = None,
    scenes: int = 3000,
    threads: int = 1,
    assignments: Sequence[str] = (),
    settings: FitSettings | None = None,
    show_progress: bool = False,
    command: str | None = None,
) -> ClassesFitReport:
    """Fit the class model of the heap pass that ``assignments`` configure (they must
    name ``segment.heap_weights``) on ``weights``' first pass, on its whole instances
    (mask IoU >= 0.5 with an object, that object's subcategory the target); write it to
    ``output``."""
    from grasplog.pipeline.learned.classes import class_features, save_heap_classes
    from grasplog.pipeline.learned.mlp import fit_softmax_mlp, softmax_forward

    start = time.perf_counter()
    run = _FitRun.of(
        "classes",
        output,
        weights=weights,
        scenes=scenes,
        threads=threads,
        assignments=assignments,
        settings=settings,
        command=command,
    )
    rows = _heap_rows(run, show_progress=show_progress)
    whole = np.flatnonzero(rows.best_iou >= 0.5)
    if whole.size < 2:
        msg = f"the heap pass found {whole.size} whole objects on {scenes} scenes; a fit needs more: use more --scenes"
        raise InputError(msg)
    instances = [rows.instances[i] for i in whole.tolist()]
    features = class_features(instances, [rows.features[i] for i in whole.tolist()])
    labels = rows.truth_subcategory[whole]
    mean, scale, w1, b1, w2, b2 = fit_softmax_mlp(features, labels, len(rows.subcategories), run.settings)
    sha256 = save_heap_classes(
        output,
        kinds=rows.kinds,
        subcategories=rows.subcategories,
        mean=mean,
        scale=scale,
        hidden_weights=w1,
        hidden_bias=b1,
        output_weights=w2,
        output_bias=b2,
        provenance=_provenance(
            run,
            rows,
            target="the subcategory of the ground-truth object the instance's mask overlaps at IoU >= 0.5",
            counts={
                "instances": int(whole.size),
                **{f"instances_{sub}": int((labels == k).sum()) for k, sub in enumerate(rows.subcategories)},
            },
        ),
    )
    model = softmax_forward((features - mean) / scale, w1, b1, w2, b2)[1].argmax(axis=1)
    network = np.asarray([inst.subcategory_index for inst in instances], np.int64)
    return ClassesFitReport(
        path=output,
        sha256=sha256,
        scenes=scenes,
        instances=int(whole.size),
        accuracy_network=float((network == labels).mean()),
        accuracy_model=float((model == labels).mean()),
        elapsed_s=time.perf_counter() - start,
    )
