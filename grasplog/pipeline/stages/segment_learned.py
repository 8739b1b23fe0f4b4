"""segment.learned: grasplog's own torch instance segmenter and type classifier.

The network (:mod:`grasplog.pipeline.learned.model`) is trained by
``grasplog train segmenter`` on the synthetic cell's scenes and shipped in
``grasplog/models/``. It predicts instance masks, seed 000's subcategory (hence the
category) and the object kind (``Detection.class_name``) from colour and depth.

Torch is imported only when the stage is built. Building pins torch's intra-op thread
count to the pipeline's ``threads`` and, when ``deterministic`` is set, asks torch for
deterministic algorithms: outputs are bit-identical only at a fixed thread count, so the
thread count is part of the recorded config.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.registry import ABSENT, StageContext, register
from grasplog.types import (
    SUBCATEGORIES,
    SUBCATEGORY_TO_CATEGORY,
    Detection,
    DetectionArray,
    Observation,
    Subcategory,
)

if TYPE_CHECKING:
    from grasplog.pipeline.learned.classes import HeapClasses
    from grasplog.pipeline.learned.inference import DecodeParams, RawInstance
    from grasplog.pipeline.learned.model import ModelSpec, SegmenterNet
    from grasplog.pipeline.learned.quality import MaskQuality

__all__ = [
    "CLASSES_MODEL_PREFIX",
    "DECODING_KEYS",
    "HEAP_MODEL_PREFIX",
    "QUALITY_MODEL_PREFIX",
    "LearnedSegmentConfig",
    "LearnedSegmenter",
    "configure_torch",
    "decoding_for",
    "heap_model",
]


#: The kinds the heap pass zooms into (``grasplog.pipeline.learned.heaps.HEAP_KINDS``, kept here so
#: that checking a config imports neither torch nor OpenCV).
HEAP_KIND_NAMES: tuple[str, ...] = ("screw", "nut", "washer", "hex_key", "wrench")
#: segment.heap_orientations' values (grasplog.pipeline.learned.heaps.ORIENTATIONS, which needs torch).
HEAP_ORIENTATIONS: tuple[str, ...] = ("lr", "ud", "rot90", "rot180", "rot270", "tr", "atr")


@dataclass(frozen=True, slots=True)
class LearnedSegmentConfig:
    """Parameters of the learned segmenter."""

    weights: str = "segmenter-v10"
    """Shipped weights name (grasplog/models/MODELS.md) or a path to a weights file; choosing shipped weights brings the decoding they were tuned with (models.json), a file the stage defaults."""
    score_threshold: float = 0.1
    """Detections scoring below this (seed strength × class confidence) are dropped; benchmarks use 0.05."""
    fg_threshold: float = 0.5
    """Foreground probability above which a pixel belongs to an object."""
    center_threshold: float = 0.1
    """With centers/components: smallest object-centre heatmap peak that starts an instance."""
    min_area_px: int = 80
    """Smallest instance kept (colour-frame pixels)."""
    max_instances: int = 48
    """At most this many instances per frame."""
    vote_weight: float = 1.0
    """With centers/components: weight of the offset-vote density beside the centre heatmap when finding instances (0 = heatmap only)."""
    grouping: Literal["auto", "centers", "components", "core"] = "auto"
    """auto: core when the network has a core head, else centers; centers: pixels join the centre they vote for; components: connected foreground regions, split by votes; core: seeds from the distance-to-edge channel."""
    merge_fraction: float = 0.2
    """With components: a piece below this share of its region rejoins the region's largest piece."""
    core_threshold: float = 0.4
    """With core: the distance-to-edge probability a seed pixel exceeds."""
    min_seed_px: int = 2
    """With core: seeds smaller than this (network output pixels) are ignored."""
    vote_merge_px: float = 20.0
    """With core: neighbouring instances merge when their pixels' mean votes for the object centre lie within this many colour-frame pixels (0 = never; the pieces of one object vote for one centre, two touching objects for two)."""
    vote_merge_seam: float = 0.0
    """With vote_merge_px: the mean core probability along two instances' seam needed for them to merge by votes (0 = any seam; inside one object cut by the threshold the seam crosses its body, two crossing objects whose centres coincide meet at an edge)."""
    grow_votes_px: float = field(default=50.0, metadata={ABSENT: 0.0})
    """With core (0 = off): a pixel grown into one seed moves to the seed whose centre (its pixels' mean vote) is this many colour-frame pixels nearer to the pixel's own vote (a piece of a covered object without a seed of its own votes for its object, not for the nearest seed; 50 for segmenter-v10 and v12, chosen on validation scenes for v10: stacked 0.801 -> 0.820; at 20 it cuts the real captures in two)."""
    vote_into: bool = True
    """With core: an instance whose pixels' mean vote for the object centre lands on another instance merges into it when apart from it or at most 1/vote_into_ratio of its size (a piece cut off a box still votes for the box's centre)."""
    vote_into_ratio: float = field(default=20.0, metadata={ABSENT: 4.0})
    """With vote_into: a touching instance merges into the one its votes land on only when that one is at least this many times its area (20: fragments of 5 % or less; at 4 it also merged half-hidden bottles into the one on top, stacked AP50 -0.015 with segmenter-v10)."""
    min_depth_support: float = field(default=0.05, metadata={ABSENT: 0.2})
    """Instances with valid depth on less than this share of their mask are dropped (0 = keep all): with no depth a region is colour alone, like the far background of a real camera beyond its range, and cannot be located or grasped. 0.05: the background "objects" of the real captures have 0-1 % valid depth, while a shiny nut or screw in a heap can have as little as 10 % (0.2 until 2026-12-24 dropped them: validation tools with the heap pass 0.568 -> 0.591 at 0.02, the other scenarios unchanged)."""
    min_height_mm: float = 2.0
    """Instances whose 90th-percentile height above the fitted table plane is below this are dropped (0 = keep all): a patch of table texture taken for an object stands nowhere above it. 2 mm keeps the thinnest synthetic objects (rulers, washers: 2.5 mm); validation scenes lose nothing up to 3 mm."""
    split_kinds: float = 0.0
    """With core (0 = off): a seed holds pixels of one predicted object kind only, pixels whose kind probability is below this forming a group of their own: touching tools one or two network pixels wide have one connected core, but the kind head tells a nut from a hex key."""
    seam_core: float = 0.0
    """With core: neighbouring instances merge when the mean core probability along their seam reaches this (0 = never; an object cut into several seeds has a high seam, two touching objects a seam near 0)."""
    embed_split: float = 0.0
    """With core and weights with an embedding branch (0 = off): the embedding distance within which pixels cluster; an instance whose pixels form two clusters of min_area_px or more becomes two (same-colour tools crossing in a heap share one core)."""
    embed_merge: float = 0.0
    """With core and weights with an embedding branch (0 = off): two instances of one foreground region whose mean embeddings lie within this distance merge (the pieces of a covered tool either side of the one on top)."""
    heap_weights: str = ""
    """The heap pass ("" = off): weights (shipped name or file) that segment again, zoomed, each foreground region whose instances are mostly small tools (screws, nuts, washers, hex keys, wrenches), in place of the first pass's instances there when it finds more of them (grasplog.pipeline.learned.heaps; heap-v5, the weights to use, with its fitted models: held-out tools 0.08 -> 0.61, isolated 0.95, 0.72 with heap_orientations; `--config heap-pass` and `--config heap-pass-turns` set them; off by default: a frame with a heap costs ~100 ms instead of ~46 on one core, over the 60 ms budget; grasplog/models/MODELS.md has every figure)."""
    heap_scale: float = 2.0
    """With heap_weights: network input pixels per colour-frame pixel in the heap pass (the first pass has 0.8 at 512 px wide)."""
    heap_max_px: int = 256
    """With heap_weights: regions larger than this (colour-frame pixels, either side) are left to the first pass (the heap pass costs the crop's area times heap_scale squared). `--config heap-pass-turns` sets 384 with heap_replace_score 0.3 (held-out tools 0.722 -> 0.754); with one look 384 scores lower on validation."""
    heap_min_px: int = 1500
    """With heap_weights: regions whose first-pass instances cover fewer colour-frame pixels than this are left to the first pass (a lone nut or washer is no heap; 1500, chosen on validation scenes: isolated 0.955 -> 0.957, tools unchanged, and fewer crops to run)."""
    heap_lone_min_px: int = 5000
    """With heap_weights: a region of one first-pass instance is left to the first pass when it covers fewer colour-frame pixels than this (a lone wrench, or a knife the first pass calls one, is 2600-4300 px and no heap; a heap the first pass sees as one blob is larger). 0 = only heap_min_px applies. 5000, chosen on validation scenes with heap-v1: isolated 0.937 -> 0.975 (3000: 0.933, 4000: 0.958, 6000: 0.975), tools unchanged at 0.332 (6000: 0.326)."""
    heap_lone_kinds: tuple[str, ...] = field(default=("wrench",), metadata={ABSENT: HEAP_KIND_NAMES})
    """With heap_weights: the predicted kinds whose lone first-pass instance needs heap_lone_min_px to be a heap. A lone wrench (or a knife the first pass calls one) is 2600-4300 px and no heap; no single screw, nut, washer or hex key covers heap_min_px, so a lone one that large is a heap the first pass saw as one blob (on 200 validation scenes of a second seed range, with the full heap setting: tools 0.715 -> 0.732, touching 0.629 -> 0.642, isolated unchanged; the first validation range unchanged throughout)."""
    heap_embed_split: float = 1.5
    """With heap_weights: segment.embed_split of the heap pass."""
    heap_embed_merge: float = 1.0
    """With heap_weights: segment.embed_merge of the heap pass."""
    heap_embed_merge_gap_px: float = 0.0
    """With heap_weights and heap_embed_merge: only instances whose pixels come within this many colour-frame pixels of each other merge (0 = anywhere in the heap's region)."""
    heap_core_threshold: float = -1.0
    """With heap_weights: segment.core_threshold of the heap pass (-1 = the first pass's; 0.5 with heap-v2 scored +0.05 on tools on 50 validation scenes, +0.006 on 100, and -0.055 on the held-out ones: not a default)."""
    heap_min_seed_px: int = -1
    """With heap_weights: segment.min_seed_px of the heap pass, in its network's output pixels (-1 = the first pass's)."""
    heap_vote_merge_px: float = -1.0
    """With heap_weights: segment.vote_merge_px of the heap pass, in colour-frame pixels (-1 = the first pass's; the crop is zoomed, so they are heap_scale/0.8 times as many network pixels there as in the first pass)."""
    heap_second_scale: float = 0.0
    """With heap_weights (0 = off): each heap is segmented a second time, its crop zoomed this many times, and the two looks' instances are pooled, the best-scoring first, an instance dropped when more than 0.3 of it (or of the one kept) lies in one kept before it. With the mask-quality model the better look of each tool wins (heap-v4 with its models, a second look at 2.5 and the extra decoding (0.3, 1.2, 1.0): validation tools 0.641 -> 0.713; heap_orientations gain more for the same cost). The heap pass then costs about twice as much."""
    heap_orientations: tuple[str, ...] = ()
    """With heap_weights: more looks at each heap at heap_scale, its crop mirrored (lr: left to right, ud: upside down, tr and atr: about either diagonal) or turned anticlockwise (rot90, rot180, rot270), their instances turned back and pooled with the other looks' (heap_second_scale): the network cuts a heap seen otherwise differently, and the mask-quality model keeps the better mask of each tool. Each costs one more network pass and decoding per heap. () = none."""
    heap_replace_score: float = 0.0
    """With heap_weights: the heap pass's instances of a heap replace the first pass's when more of them than the first pass has there score at least this (0 = count them all; all of them replace it then). A region of touching knives or scissors that the first pass calls wrenches is cut by the heap network into pieces it is unsure of; 0.3 keeps such regions to the first pass (`--config heap-pass-turns`, with heap_max_px 384)."""
    heap_classes: str = field(default="auto", metadata={ABSENT: ""})
    """With heap_weights: the class model that gives the heap pass's instances their subcategory probabilities from their masks' shape and the network's probabilities (grasplog.pipeline.learned.classes): auto = the shipped model fitted for these segment and heap weights, none if there is none; a shipped name or a file from `grasplog train classes`; "" = the network's own. It tells screws from hex keys, which the network confuses."""
    heap_decodings: tuple[tuple[float, float, float], ...] = ()
    """With heap_weights: extra decodings of each look's network output, each (core_threshold, embed_split, embed_merge) of the heap pass (embed 0 = off); their instances are pooled with the look's own as the looks are (heap_second_scale), the best-scoring first. Each decoding cuts the heap differently, and the mask-quality model keeps the better mask of each tool. () = the one decoding."""
    heap_quality: str = field(default="auto", metadata={ABSENT: ""})
    """With heap_weights: the mask-quality model that scores the heap pass's instances (grasplog.pipeline.learned.quality): auto = the shipped model fitted for these segment and heap weights, none if there is none; a shipped name or a file from `grasplog train quality`; "" = the network's own scores (seed strength x class confidence). auto prefers the model fitted with the same looks (heap_second_scale, heap_decodings, heap_orientations: mask-quality-heap-v5-turns for the five orientations), else the one-look model."""

    def validate(self) -> None:
        for name in (
            "score_threshold",
            "fg_threshold",
            "center_threshold",
            "core_threshold",
            "seam_core",
            "vote_merge_seam",
            "min_depth_support",
            "split_kinds",
        ):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                msg = f"segment.{name} must be in [0, 1), got {value}"
                raise ConfigError(msg)
        if not 0.0 <= self.min_height_mm < 100.0:
            msg = f"segment.min_height_mm must be in [0, 100) mm (0 = no height filter), got {self.min_height_mm}"
            raise ConfigError(msg)
        if self.vote_merge_px < 0:
            msg = f"segment.vote_merge_px must be >= 0 (0 = no merging by votes), got {self.vote_merge_px}"
            raise ConfigError(msg)
        if self.embed_split < 0 or self.embed_merge < 0:
            msg = f"segment.embed_split and segment.embed_merge must be >= 0 (0 = off), got {self.embed_split} and {self.embed_merge}"
            raise ConfigError(msg)
        if not 0.5 <= self.heap_scale <= 4.0:
            msg = f"segment.heap_scale must be in [0.5, 4] network pixels per frame pixel, got {self.heap_scale}; try 2"
            raise ConfigError(msg)
        if self.heap_max_px < 16:
            msg = f"segment.heap_max_px must be >= 16 frame pixels, got {self.heap_max_px}; try 256"
            raise ConfigError(msg)
        if self.heap_min_px < 0 or self.heap_lone_min_px < 0:
            msg = f"segment.heap_min_px and segment.heap_lone_min_px must be >= 0 frame pixels (0 = no minimum), got {self.heap_min_px} and {self.heap_lone_min_px}"
            raise ConfigError(msg)
        if self.heap_embed_split < 0 or self.heap_embed_merge < 0:
            msg = f"segment.heap_embed_split and segment.heap_embed_merge must be >= 0 (0 = off), got {self.heap_embed_split} and {self.heap_embed_merge}"
            raise ConfigError(msg)
        unknown = [k for k in self.heap_lone_kinds if k not in HEAP_KIND_NAMES]
        if unknown:
            msg = f'segment.heap_lone_kinds must name heap kinds ({", ".join(HEAP_KIND_NAMES)}), got {", ".join(unknown)}; try ["wrench"]'
            raise ConfigError(msg)
        if not (self.heap_core_threshold == -1.0 or 0.0 <= self.heap_core_threshold < 1.0):
            msg = f"segment.heap_core_threshold must be in [0, 1), or -1 for the first pass's, got {self.heap_core_threshold}; try 0.5"
            raise ConfigError(msg)
        if not (self.heap_min_seed_px == -1 or self.heap_min_seed_px >= 1):
            msg = f"segment.heap_min_seed_px must be >= 1 output pixels, or -1 for the first pass's, got {self.heap_min_seed_px}; try 4"
            raise ConfigError(msg)
        if not (self.heap_vote_merge_px == -1.0 or self.heap_vote_merge_px >= 0.0):
            msg = f"segment.heap_vote_merge_px must be >= 0 frame pixels (0 = never), or -1 for the first pass's, got {self.heap_vote_merge_px}; try 0"
            raise ConfigError(msg)
        orientations = self.heap_orientations
        if not set(orientations) <= set(HEAP_ORIENTATIONS) or len(set(orientations)) != len(orientations):
            msg = f'segment.heap_orientations must be distinct orientations of {", ".join(HEAP_ORIENTATIONS)}, got {list(orientations)}; try ["lr"]'
            raise ConfigError(msg)
        if not (self.heap_second_scale == 0.0 or 0.5 <= self.heap_second_scale <= 4.0):
            msg = f"segment.heap_second_scale must be 0 (one look) or in [0.5, 4] network pixels per frame pixel, got {self.heap_second_scale}; try 2.5"
            raise ConfigError(msg)
        for k, (core, split, merge) in enumerate(self.heap_decodings):
            if not (0.0 <= core < 1.0 and split >= 0.0 and merge >= 0.0):
                msg = f"segment.heap_decodings[{k}] must be (core_threshold in [0, 1), embed_split >= 0, embed_merge >= 0), got {(core, split, merge)}; try [[0.4, 1.2, 1.0]]"
                raise ConfigError(msg)
        if not 0.0 <= self.heap_replace_score < 1.0:
            msg = f"segment.heap_replace_score must be in [0, 1) (0 = count every instance), got {self.heap_replace_score}; try 0.3"
            raise ConfigError(msg)
        if self.heap_embed_merge_gap_px < 0:
            msg = f"segment.heap_embed_merge_gap_px must be >= 0 frame pixels (0 = anywhere in the region), got {self.heap_embed_merge_gap_px}; try 16"
            raise ConfigError(msg)
        if self.grow_votes_px < 0:
            msg = f"segment.grow_votes_px must be >= 0 (0 = pixels stay with their nearest seed), got {self.grow_votes_px}"
            raise ConfigError(msg)
        if self.vote_into_ratio < 1.0:
            msg = f"segment.vote_into_ratio must be >= 1 (the instance voted into is at least this many times larger), got {self.vote_into_ratio}"
            raise ConfigError(msg)
        if self.min_seed_px < 1:
            msg = f"segment.min_seed_px must be >= 1, got {self.min_seed_px}"
            raise ConfigError(msg)
        if self.min_area_px < 1 or self.max_instances < 1:
            msg = f"segment.min_area_px and segment.max_instances must be >= 1, got {self.min_area_px} and {self.max_instances}"
            raise ConfigError(msg)


#: ``model_info`` names the heap pass's weights ``segment.learned.heap/<name>``.
HEAP_MODEL_PREFIX = "segment.learned.heap/"
#: ... and its mask-quality model ``segment.learned.heap_quality/<name>``.
QUALITY_MODEL_PREFIX = "segment.learned.heap_quality/"
#: ... and its class model ``segment.learned.heap_classes/<name>``.
CLASSES_MODEL_PREFIX = "segment.learned.heap_classes/"


def heap_model(models: tuple[tuple[str, str], ...]) -> tuple[str, str] | None:
    """The (name, sha256) of the heap pass's weights in a segmenter's ``model_info``, or
    None (no heap pass)."""
    return next(((name, sha) for name, sha in models if name.startswith(HEAP_MODEL_PREFIX)), None)


@dataclass(frozen=True, slots=True, eq=False)
class _HeapPass:
    """The heap pass's network, its spec and decoding, and its weights' sha256 and name."""

    model: SegmenterNet
    spec: ModelSpec
    params: DecodeParams
    sha256: str
    name: str
    quality: MaskQuality | None = None
    extra_params: tuple[DecodeParams, ...] = ()
    classes: HeapClasses | None = None


def _heap_quality(
    config: LearnedSegmentConfig, segmenter_sha256: str, heap_sha256: str, heap_spec: ModelSpec
) -> MaskQuality | None:
    """The mask-quality model ``segment.heap_quality`` names for the heap pass, or None;
    ``auto`` prefers the shipped model fitted with the config's looks and decodings."""
    from grasplog.pipeline.learned.quality import (
        AUTO_QUALITY,
        heap_looks,
        load_mask_quality,
        shipped_quality_for,
    )

    looks = heap_looks(
        config.heap_scale, config.heap_second_scale, config.heap_decodings, config.heap_orientations
    )
    return _heap_fitted(
        config.heap_quality,
        "segment.heap_quality",
        "grasplog train quality",
        auto=AUTO_QUALITY,
        shipped_for=lambda first, heap: shipped_quality_for(first, heap, looks),
        load=load_mask_quality,
        shas=(segmenter_sha256, heap_sha256),
        heap_spec=heap_spec,
    )


def _heap_classes(
    value: str, segmenter_sha256: str, heap_sha256: str, heap_spec: ModelSpec
) -> HeapClasses | None:
    """The class model ``segment.heap_classes`` names for the heap pass, or None."""
    from grasplog.pipeline.learned.classes import AUTO_CLASSES, load_heap_classes, shipped_classes_for

    classes = _heap_fitted(
        value,
        "segment.heap_classes",
        "grasplog train classes",
        auto=AUTO_CLASSES,
        shipped_for=shipped_classes_for,
        load=load_heap_classes,
        shas=(segmenter_sha256, heap_sha256),
        heap_spec=heap_spec,
    )
    if classes is not None and classes.subcategories != heap_spec.subcategories:
        msg = f"segment.heap_classes {value!r} predicts other subcategories than the heap weights'; fit one for them with `grasplog train classes`"
        raise ConfigError(msg)
    return classes


_Fitted = TypeVar("_Fitted", "MaskQuality", "HeapClasses")


def _heap_fitted(
    value: str,
    key: str,
    command: str,
    *,
    auto: str,
    shipped_for: Callable[[str, str], str | None],
    load: Callable[[str], _Fitted],
    shas: tuple[str, str],
    heap_spec: ModelSpec,
) -> _Fitted | None:
    """The model fitted on the heap pass's instances that ``key`` names: none for "", the
    shipped one fitted for these segment and heap weights (``shas``) for ``auto``, if
    any, or the named one, refused when fitted for other weights or kinds."""
    if not value:
        return None
    if value == auto:
        name = shipped_for(*shas)
        return None if name is None else load(name)
    fitted = load(value)
    if (fitted.provenance.get("segmenter_sha256"), fitted.provenance.get("heap_sha256")) != shas:
        msg = f'{key} {value!r} was fitted for other segment and heap weights than these; fit one for them with `{command}`, or set {key} to "auto" or ""'
        raise ConfigError(msg)
    if fitted.kinds != heap_spec.kinds:
        msg = f"{key} {value!r} was fitted for a network with other kinds than the heap weights'; fit one for them with `{command}`"
        raise ConfigError(msg)
    return fitted


def configure_torch(context: StageContext) -> None:
    """Pin torch's threads and determinism to the pipeline's run settings."""
    import torch

    torch.set_num_threads(context.threads)
    torch.use_deterministic_algorithms(context.deterministic)


def _resolve_weights(weights: str) -> tuple[Path, str | None, str]:
    """(path, expected sha256 or None, model name) of a shipped name or a file path."""
    from grasplog.pipeline.learned.weights import SHIPPED_WEIGHTS, shipped_path

    for entry in SHIPPED_WEIGHTS:
        if entry.name == weights:
            return shipped_path(weights), entry.sha256, entry.name
    path = Path(weights).expanduser()
    if path.suffix in (".pt", ".pth") or path.exists():
        return path, None, path.stem
    known = ", ".join(e.name for e in SHIPPED_WEIGHTS) or "none yet"
    msg = f"segment.weights {weights!r} is neither shipped weights ({known}) nor a weights file; train one with `grasplog train segmenter -o seg.pt`"
    raise ModelError(msg)


#: The decoding parameters a shipped weights entry may carry (models.json ``decoding``).
DECODING_KEYS: tuple[str, ...] = (
    "core_threshold",
    "vote_merge_px",
    "vote_into",
    "vote_into_ratio",
    "seam_core",
    "grow_votes_px",
)


def decoding_for(weights: Any) -> dict[str, Any]:
    """The decoding that goes with ``segment.weights``: a shipped entry's ``decoding``
    (what its documented figures were measured with), the stage defaults for a weights
    file, so that choosing other weights never keeps the previous weights' tuning."""
    from grasplog.pipeline.learned.weights import SHIPPED_WEIGHTS

    defaults = LearnedSegmentConfig()
    values = {key: getattr(defaults, key) for key in DECODING_KEYS}
    entry = next((e for e in SHIPPED_WEIGHTS if e.name == weights), None)
    if entry is not None:
        unknown = sorted(set(entry.decoding) - set(DECODING_KEYS))
        if unknown:
            msg = f"models.json entry {entry.name} has decoding key(s) {', '.join(unknown)}; known: {', '.join(DECODING_KEYS)}; fix the registry"
            raise ModelError(msg)
        values.update(entry.decoding)
    return values


@register("segment", "learned", LearnedSegmentConfig, linked={"weights": decoding_for})
class LearnedSegmenter:
    """Learned instance segmenter + type classifier (grasplog's own torch model)."""

    name = "learned"

    def __init__(self, config: LearnedSegmentConfig, context: StageContext) -> None:

        from grasplog.pipeline.learned.inference import DecodeParams

        configure_torch(context)
        self.config = config
        self._seed = context.seed
        path, model, self.spec, self._sha256, self._model_name = _load_network(config.weights)
        grouping = config.grouping
        if grouping == "auto":
            grouping = "core" if self.spec.has_core else "centers"
        elif grouping == "core" and not self.spec.has_core:
            msg = f"segment.grouping = 'core' needs weights with a core head, and {path} has none; use grouping 'auto' or 'centers'"
            raise ConfigError(msg)
        self._model: SegmenterNet = model
        self._params: DecodeParams = DecodeParams(
            fg_threshold=config.fg_threshold,
            center_threshold=config.center_threshold,
            min_area_px=config.min_area_px,
            max_instances=config.max_instances,
            vote_weight=config.vote_weight,
            grouping=grouping,
            merge_fraction=config.merge_fraction,
            core_threshold=config.core_threshold,
            min_seed_px=config.min_seed_px,
            seam_core=config.seam_core,
            vote_merge_px=config.vote_merge_px,
            vote_merge_seam=config.vote_merge_seam,
            grow_votes_px=config.grow_votes_px,
            vote_into=config.vote_into,
            vote_into_ratio=config.vote_into_ratio,
            split_kinds=config.split_kinds,
            embed_split=config.embed_split,
            embed_merge=config.embed_merge,
        )
        for sub in self.spec.subcategories:
            if sub not in SUBCATEGORY_TO_CATEGORY:
                msg = f"the weights in {path} predict an unknown subcategory {sub!r}; expected names from grasplog.types.SUBCATEGORIES"
                raise ModelError(msg)
        missing = [sub for sub in SUBCATEGORIES if sub not in self.spec.subcategories]
        if missing:
            msg = f"the weights in {path} do not predict the subcategories {', '.join(missing)}; a segmenter must cover all of grasplog.types.SUBCATEGORIES"
            raise ModelError(msg)
        # head position of each of SUBCATEGORIES, to report the probabilities in that order
        self._sub_order = tuple(self.spec.subcategories.index(sub) for sub in SUBCATEGORIES)
        self._heap: _HeapPass | None = None
        if config.heap_weights:
            heap_path, heap_model, heap_spec, heap_sha, heap_name = _load_network(config.heap_weights)
            if (heap_spec.subcategories, heap_spec.kinds) != (self.spec.subcategories, self.spec.kinds):
                msg = f"segment.heap_weights {heap_path} predict other classes than segment.weights {path}; use heap weights fine-tuned from the same class lists"
                raise ConfigError(msg)
            if not heap_spec.has_core:
                msg = (
                    f"segment.heap_weights {heap_path} have no core head; the heap pass decodes by core seeds"
                )
                raise ConfigError(msg)
            if (config.heap_embed_split > 0 or config.heap_embed_merge > 0) and not heap_spec.has_embed:
                msg = f"segment.heap_weights {heap_path} have no embedding branch; set segment.heap_embed_split and heap_embed_merge to 0 or use weights trained with --embed-channels"
                raise ConfigError(msg)
            heap_params = replace(
                self._params,
                grouping="core",
                embed_split=config.heap_embed_split,
                embed_merge=config.heap_embed_merge,
                embed_merge_gap_px=config.heap_embed_merge_gap_px,
                # -1: as the first pass (sessions recorded before these keys existed)
                core_threshold=(
                    self._params.core_threshold
                    if config.heap_core_threshold == -1.0
                    else config.heap_core_threshold
                ),
                min_seed_px=self._params.min_seed_px
                if config.heap_min_seed_px == -1
                else config.heap_min_seed_px,
                vote_merge_px=(
                    self._params.vote_merge_px
                    if config.heap_vote_merge_px == -1.0
                    else config.heap_vote_merge_px
                ),
            )
            if (
                any(split > 0 or merge > 0 for _, split, merge in config.heap_decodings)
                and not heap_spec.has_embed
            ):
                msg = f"segment.heap_weights {heap_path} have no embedding branch; set the embed_split and embed_merge of segment.heap_decodings to 0 or use weights trained with --embed-channels"
                raise ConfigError(msg)
            extra = tuple(
                replace(heap_params, core_threshold=core, embed_split=split, embed_merge=merge)
                for core, split, merge in config.heap_decodings
            )
            quality = _heap_quality(config, self._sha256, heap_sha, heap_spec)
            classes = _heap_classes(config.heap_classes, self._sha256, heap_sha, heap_spec)
            self._heap = _HeapPass(
                heap_model, heap_spec, heap_params, heap_sha, heap_name, quality, extra, classes
            )

    @property
    def network(self) -> SegmenterNet:
        """The torch module (eval mode, channels-last)."""
        return self._model

    @property
    def decode_params(self) -> DecodeParams:
        """The decoding thresholds built from the config."""
        return self._params

    def model_info(self) -> tuple[tuple[str, str], ...]:
        """(model name, sha256) of the weights in use (the heap pass's second, when on)."""
        info: tuple[tuple[str, str], ...] = ((f"segment.learned/{self._model_name}", self._sha256),)
        if self._heap is not None:
            info += ((f"{HEAP_MODEL_PREFIX}{self._heap.name}", self._heap.sha256),)
            if self._heap.quality is not None:
                info += ((f"{QUALITY_MODEL_PREFIX}{self._heap.quality.name}", self._heap.quality.sha256),)
            if self._heap.classes is not None:
                info += ((f"{CLASSES_MODEL_PREFIX}{self._heap.classes.name}", self._heap.classes.sha256),)
        return info

    def forward_raw(self, observation: Observation) -> Any:
        """The network's raw output tensor for an observation (1×C×h×w)."""
        return self._forward(observation)[0]

    def _forward(self, observation: Observation) -> tuple[Any, npt.NDArray[np.float32] | None]:
        """(raw output, heights above the table plane or None when not computed)."""
        import torch

        from grasplog.pipeline.learned.inference import prepare_input

        depth_m = None
        height_m = None
        if observation.depth is not None:
            from grasplog.pipeline.frame_cache import color_depth_m

            # the per-frame cached mapping, which the plane fit and later stages reuse
            depth_m = color_depth_m(observation)
            if self.spec.depth_feature == "plane":
                from grasplog.pipeline.table import table_heights_m

                height_m = table_heights_m(observation, seed=self._seed)
        x = torch.from_numpy(prepare_input(self.spec, observation.color.rgb(), depth_m, height_m=height_m))[
            None
        ]
        with torch.inference_mode():
            return self._model(x.contiguous(memory_format=torch.channels_last)), height_m

    def _heap_pass(
        self,
        observation: Observation,
        instances: list[RawInstance],
        height_m: npt.NDArray[np.float32] | None,
        collect: list[tuple[RawInstance, npt.NDArray[np.float64]]] | None = None,
        collect_agreement: bool = False,
    ) -> list[RawInstance]:
        """``instances`` with each heap of small tools segmented again by the heap weights
        on its crop, zoomed ``heap_scale`` times (and ``heap_second_scale``, a second
        look), each look's output decoded once per decoding (``heap_decodings``), every
        instance given its classes by the class model and its score by the mask-quality
        model when the pass has them, and the looks pooled
        (:mod:`grasplog.pipeline.learned.heaps`). ``collect`` gets every look's and
        decoding's instances of the heaps replaced, with their features (and their
        agreement features after them with ``collect_agreement``)."""
        import torch

        from grasplog.pipeline.learned.heaps import (
            find_heaps,
            in_region,
            pool_looks,
            replace_heaps,
            shifted,
            unoriented,
        )
        from grasplog.pipeline.learned.inference import decode_outputs, prepare_input
        from grasplog.pipeline.learned.quality import agreement_features, instance_features

        candidates: list[list[tuple[RawInstance, npt.NDArray[np.float64] | None]]] = []

        heap_pass = self._heap
        assert heap_pass is not None
        color = observation.color
        scale = self.config.heap_scale
        quantum = max(1, round(32 / scale))  # crop sides that zoom to multiples of 32
        heaps = find_heaps(
            instances,
            self.spec.kinds,
            width=color.width,
            height=color.height,
            max_side_px=self.config.heap_max_px,
            quantum_px=quantum,
            min_area_px=self.config.heap_min_px,
            lone_min_area_px=self.config.heap_lone_min_px,
            lone_kinds=self.config.heap_lone_kinds,
        )
        if not heaps:
            return instances
        depth_m = None
        if observation.depth is not None:
            from grasplog.pipeline.frame_cache import color_depth_m

            depth_m = color_depth_m(observation)
            if height_m is None and heap_pass.spec.depth_feature == "plane":
                from grasplog.pipeline.table import table_heights_m

                height_m = table_heights_m(observation, seed=self._seed)
        rgb = color.rgb()
        zoomed = []
        # (zoom, orientation) of each look, "" = as it is
        views = [(scale, "")]
        if self.config.heap_second_scale != 0.0:
            views.append((self.config.heap_second_scale, ""))
        views.extend((scale, orientation) for orientation in self.config.heap_orientations)
        scored = heap_pass.quality is not None or heap_pass.classes is not None
        quality = heap_pass.quality
        agreement = (quality is not None and quality.agreement) or collect_agreement
        for heap in heaps:
            x0, y0, x1, y1 = heap.box
            sets: list[list[RawInstance]] = []  # one per look and decoding
            for look_scale, orientation in views:
                crop_rgb, crop_depth_m, crop_height_m = (
                    None if image is None else _crop(image, heap.box, orientation)
                    for image in (rgb, depth_m, height_m)
                )
                assert crop_rgb is not None
                crop_h, crop_w = crop_rgb.shape[:2]  # swapped by rot90, rot270, tr, atr
                x = prepare_input(
                    heap_pass.spec,
                    crop_rgb,
                    crop_depth_m,
                    height_m=crop_height_m,
                    # zoomed, both sides multiples of 32 (the network's stride)
                    size=(
                        max(32, round(crop_w * look_scale / 32) * 32),
                        max(32, round(crop_h * look_scale / 32) * 32),
                    ),
                )
                with torch.inference_mode():
                    raw = heap_pass.model(
                        torch.from_numpy(x)[None].contiguous(memory_format=torch.channels_last)
                    )
                for params in (heap_pass.params, *heap_pass.extra_params):
                    decoded = decode_outputs(
                        heap_pass.spec, raw, frame_width=crop_w, frame_height=crop_h, params=params
                    )
                    sets.append(
                        unoriented(decoded, orientation, x1 - x0, y1 - y0) if orientation else decoded
                    )
            looks: list[list[tuple[RawInstance, npt.NDArray[np.float64] | None]]] = []
            if not (scored or collect is not None):
                looks = [[(inst, None) for inst in found] for found in sets]
            else:
                agree = agreement_features(sets, (y1 - y0, x1 - x0)) if agreement else None
                for k, decoded in enumerate(sets):
                    found = decoded
                    rows = [instance_features(inst, heap_pass.spec.kinds) for inst in found]
                    if heap_pass.classes is not None:
                        found = heap_pass.classes.reclassify(found, rows)
                    # the rows of a model fitted with agreement features, and what its fit collects
                    rows_agree = (
                        rows
                        if agree is None
                        else [np.concatenate([r, a]) for r, a in zip(rows, agree[k], strict=True)]
                    )
                    if quality is not None:
                        found = quality.rescore(found, rows_agree if quality.agreement else rows)
                    looks.append(list(zip(found, rows_agree if collect_agreement else rows, strict=True)))
            pooled = looks[0] if len(looks) == 1 else pool_looks(looks)
            zoomed.append(shifted([inst for inst, _ in pooled], heap.box, color.width, color.height))
            if collect is not None:
                every = [pair for look in looks for pair in look]
                found = shifted([inst for inst, _ in every], heap.box, color.width, color.height)
                candidates.append(list(zip(found, [f for _, f in every], strict=True)))
        out = replace_heaps(instances, heaps, zoomed, min_score=self.config.heap_replace_score)
        if collect is not None:
            # every look's and decoding's instances of the heaps replaced, as the models
            # see them before the looks are pooled (one look: the instances kept)
            kept = {id(inst.mask) for inst in out}
            for heap, found, pairs in zip(heaps, zoomed, candidates, strict=True):
                if not any(id(inst.mask) in kept for inst in found):
                    continue
                inside = in_region(heap, [inst for inst, _ in pairs])
                collect.extend(
                    (inst, f) for (inst, f), ok in zip(pairs, inside, strict=True) if ok and f is not None
                )
        return out

    def heap_instances(
        self, observation: Observation, *, agreement: bool = False
    ) -> list[tuple[RawInstance, npt.NDArray[np.float64]]]:
        """The heap pass's instances of the heaps whose first-pass instances it replaces in
        this observation, every look's and decoding's before they are pooled (with one
        look and one decoding: the instances that replace the first pass's; frame
        coordinates, before the score threshold and the depth filters), each with its
        mask-quality features (:func:`~grasplog.pipeline.learned.quality.instance_features`):
        what ``grasplog train quality`` and ``train classes`` fit on; with ``agreement``, each
        row ends with the instance's agreement features
        (:func:`~grasplog.pipeline.learned.quality.agreement_features`). Empty without a heap pass."""
        if self._heap is None:
            return []
        instances, height_m = self._first_pass(observation)
        collected: list[tuple[RawInstance, npt.NDArray[np.float64]]] = []
        self._heap_pass(observation, instances, height_m, collect=collected, collect_agreement=agreement)
        return collected

    def _first_pass(
        self, observation: Observation
    ) -> tuple[list[RawInstance], npt.NDArray[np.float32] | None]:
        """(the first pass's instances, heights above the table plane or None)."""
        from grasplog.pipeline.learned.inference import decode_outputs

        raw, height_m = self._forward(observation)
        color = observation.color
        instances = decode_outputs(
            self.spec, raw, frame_width=color.width, frame_height=color.height, params=self._params
        )
        return instances, height_m

    def segment(self, observation: Observation) -> DetectionArray:
        """Instances of the observation, highest score first, ids 1..N."""
        instances, height_m = self._first_pass(observation)
        color = observation.color
        if self._heap is not None:
            instances = self._heap_pass(observation, instances, height_m)
        has_depth = None
        if self.config.min_depth_support > 0 and observation.depth is not None:
            from grasplog.pipeline.frame_cache import color_depth_m

            has_depth = color_depth_m(observation) > 0
        if self.config.min_height_mm > 0 and height_m is None and observation.depth is not None:
            from grasplog.pipeline.table import table_heights_m

            height_m = table_heights_m(observation, seed=self._seed)
        min_height_m = self.config.min_height_mm / 1000.0
        detections: list[Detection] = []
        for inst in instances:
            if inst.score < self.config.score_threshold:
                continue
            if (
                has_depth is not None
                and _depth_support(inst.mask, inst.bbox_px, has_depth) < self.config.min_depth_support
            ):
                continue
            if min_height_m > 0 and height_m is not None:
                top_m = _height_p90_m(inst.mask, inst.bbox_px, height_m)
                if top_m is not None and top_m < min_height_m:
                    continue
            sub: Subcategory = self.spec.subcategories[inst.subcategory_index]  # type: ignore[assignment]
            detections.append(
                Detection(
                    instance_id=len(detections) + 1,
                    bbox_px=inst.bbox_px,
                    category=SUBCATEGORY_TO_CATEGORY[sub],
                    subcategory=sub,
                    score=inst.score,
                    mask=inst.mask,
                    class_name=self.spec.kinds[inst.kind_index],
                    subcategory_probs=tuple(inst.subcategory_probs[i] for i in self._sub_order),
                )
            )
        return DetectionArray(
            stamp_ns=observation.stamp_ns,
            width=color.width,
            height=color.height,
            detections=tuple(detections),
            frame_id=color.frame_id,
        )


def _crop(image: npt.NDArray[Any], box: tuple[int, int, int, int], orientation: str) -> npt.NDArray[Any]:
    """``image[y0:y1, x0:x1]`` of ``box`` as a heap look with ``orientation`` sees it ("" = as it is)."""
    from grasplog.pipeline.learned.heaps import oriented

    x0, y0, x1, y1 = box
    crop = image[y0:y1, x0:x1]
    return oriented(crop, orientation) if orientation else crop


def _load_network(weights: str) -> tuple[Path, SegmenterNet, ModelSpec, str, str]:
    """(path, network in eval mode with conv + batch norm fused and channels-last, spec,
    sha256, model name) of ``segment.weights``-style weights."""
    import torch

    from grasplog.pipeline.learned.model import build_model, fuse_for_inference
    from grasplog.pipeline.learned.weights import load_checkpoint

    path, expected, name = _resolve_weights(weights)
    checkpoint = load_checkpoint(path, expected_sha256=expected)
    model = build_model(checkpoint.spec)
    try:
        model.load_state_dict(checkpoint.state_dict)
    except RuntimeError as err:
        msg = f"the weights in {path} do not fit the network they describe ({err}); retrain them"
        raise ModelError(msg) from err
    model.eval()
    fuse_for_inference(model)  # conv + batch norm folded: one memory pass less per layer
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    return path, model, checkpoint.spec, checkpoint.sha256, name


def _depth_support(
    mask: npt.NDArray[np.bool_], bbox_px: tuple[int, int, int, int], has_depth: npt.NDArray[np.bool_]
) -> float:
    """Share of a mask's pixels with valid depth (read inside its box only)."""
    x0, y0, x1, y1 = bbox_px
    crop = mask[y0:y1, x0:x1]
    area = int(np.count_nonzero(crop))
    return int(np.count_nonzero(crop & has_depth[y0:y1, x0:x1])) / area if area else 0.0


def _height_p90_m(
    mask: npt.NDArray[np.bool_], bbox_px: tuple[int, int, int, int], height_m: npt.NDArray[np.float32]
) -> float | None:
    """90th percentile of a mask's heights above the table (m), None without any valid one."""
    x0, y0, x1, y1 = bbox_px
    values = height_m[y0:y1, x0:x1][mask[y0:y1, x0:x1]]
    values = values[np.isfinite(values)]
    return float(np.percentile(values, 90)) if values.size else None
