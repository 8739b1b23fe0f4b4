"""classify.shape, classify.fused and classify.segmenter: seed 000's eight object types.

``shape`` decides from the mask, the depth under it and the colour along it (see
:mod:`grasplog.pipeline.shape_features`), in this order:

1. a round outline with a centred hole, or a round one too small for its hole to show
   (``small_round_max_mm``), is ``circle/hollow`` (washer, nut, tape roll);
2. an object standing taller than ``columnar_min_height_mm`` is ``columnar``, with a handle
   when its outline has an off-centre hole or a deep convexity defect (a mug);
3. a flat round outline is ``circle/solid`` (a puck);
4. a flat outline neither thin nor elongated is ``blade/blade_with_grasp`` (scissors);
5. a thin one made of two parts of different colour or width (a handle and a blade:
   knife, screwdriver) is ``blade/blade_with_grasp``; a short one (a screw), one with a
   hole or with both ends wider than its middle (a spanner) is ``blade/round_grasp``;
   the rest is ``long`` (pen, ruler, hex key).

``fused`` weighs the learned segmenter's per-subcategory probabilities against the shape
classifier's call on the same mask (naive Bayes): the class ``t`` maximising
``model_weight · log P_model(t) + log P(shape call | t, context)``, with the shape
classifier's likelihood read from a confusion table fitted on validation scenes for that
segmenter, one per context (the mask alone, or touching another: occluded outlines
mislead the shape rules)
(:mod:`grasplog.pipeline.shape_confusion`, ``grasplog train fusion``). Each is right
where the other is weak: the network tells a mug from a bottle and a screwdriver from a
knife by appearance, the shape rules tell scissors, nuts and washers by their outline.

``segmenter`` keeps the classes the segmenter gave (a learned segmenter knows them).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError, ModelError, PipelineError
from grasplog.pipeline.frame_cache import color_depth_m
from grasplog.pipeline.registry import StageContext, register
from grasplog.pipeline.shape_confusion import (
    CONTEXTS,
    ShapeConfusion,
    detection_contexts,
    load_shape_confusion,
    shipped_table_for,
)
from grasplog.pipeline.shape_features import ShapeFeatures, shape_features
from grasplog.pipeline.table import default_table_plane
from grasplog.types import (
    SUBCATEGORIES,
    SUBCATEGORY_TO_CATEGORY,
    Category,
    Detection,
    DetectionArray,
    Observation,
    Subcategory,
)

__all__ = [
    "ClassifyConfig",
    "FusedClassifier",
    "FusedClassifyConfig",
    "SegmenterClassesConfig",
    "SegmenterClassifier",
    "ShapeClassifier",
    "classify_features",
    "shape_params",
]


@dataclass(frozen=True)
class ClassifyConfig:
    """Thresholds of the shape classifier (ratios are unitless)."""

    columnar_min_height_mm: float = 40.0
    """Objects standing at least this high above the table are columnar (mm)."""
    hole_min_fraction: float = 0.02
    """Holes covering at least this share of the outline count as a hole."""
    hole_max_offset: float = 0.5
    """A hole this close to the centre (over the equivalent radius) makes a ring."""
    circle_max_elongation: float = 1.35
    """Round outlines are at most this elongated."""
    circle_min_circularity: float = 0.6
    """Round outlines have at least this circularity (4π·area / perimeter²)."""
    small_round_max_mm: float = 40.0
    """A flat round object at most this long is a nut or a washer (its hole is a few px)."""
    handle_min_defect: float = 0.25
    """A convexity defect this deep (over the equivalent radius) is a handle's gap."""
    handle_max_fill: float = 0.78
    """A handle needs an open top: the median height at most this share of the object's height."""
    open_max_fill: float = 0.35
    """A tall object this hollow from above (median over top height) is a mug, handle seen or not (< 0: never)."""
    long_min_elongation: float = 2.5
    """Long and blade objects are at least this elongated ..."""
    long_max_thinness: float = 0.3
    """... or at most this thick over their length (an L-shaped hex key)."""
    blade_min_tone_split: float = 28.0
    """Two parts differing by this CIELAB ΔE along the axis are a handle and a blade."""
    blade_min_width_ratio: float = 2.5
    """A width ratio along the axis of at least this means a handle and a blade."""
    short_max_mm: float = 70.0
    """A thin one-tone object at most this long grasps round (a screw's head) (mm)."""
    round_min_end_ratio: float = 1.3
    """Both ends this much wider than the middle make a round grasp (a spanner's heads)."""
    ring_px: int = 12
    """Width of the ring around a mask where the local table is fitted (px)."""
    min_table_fraction: float = 0.3
    """Heights are taken above the frame's table plane when it holds this share of the depth, else above a ring fit."""

    def validate(self) -> None:
        """Refuse thresholds that cannot be met."""
        bad = [
            name
            for name, ok in (
                ("columnar_min_height_mm", self.columnar_min_height_mm > 0),
                ("hole_min_fraction", 0 < self.hole_min_fraction < 1),
                ("hole_max_offset", self.hole_max_offset > 0),
                ("circle_max_elongation", self.circle_max_elongation >= 1),
                ("circle_min_circularity", 0 < self.circle_min_circularity <= 1),
                ("handle_min_defect", self.handle_min_defect > 0),
                ("handle_max_fill", 0 < self.handle_max_fill <= 1),
                ("open_max_fill", self.open_max_fill <= self.handle_max_fill),
                ("long_min_elongation", self.long_min_elongation >= 1),
                ("long_max_thinness", 0 < self.long_max_thinness <= 1),
                ("blade_min_width_ratio", self.blade_min_width_ratio >= 1),
                ("blade_min_tone_split", self.blade_min_tone_split >= 0),
                ("small_round_max_mm", self.small_round_max_mm >= 0),
                ("short_max_mm", self.short_max_mm >= 0),
                ("round_min_end_ratio", self.round_min_end_ratio >= 1),
                ("ring_px", self.ring_px >= 2),
                ("min_table_fraction", 0 <= self.min_table_fraction <= 1),
            )
            if not ok
        ]
        if bad:
            msg = f"classify (shape) parameter(s) out of range: {', '.join(bad)}; see `grasplog config`"
            raise ConfigError(msg)


def classify_features(features: ShapeFeatures, config: ClassifyConfig) -> tuple[Category, Subcategory]:
    """The (category, subcategory) of one object's features."""
    early = _class_before_profiles(features, config)
    if early is not None:
        return early
    # Flat, thin, not round: the profiles along the long axis decide.
    has_hole = features.hole_fraction >= config.hole_min_fraction
    size_mm = features.length_m * 1000.0 if math.isfinite(features.length_m) else math.inf
    if (
        features.tone_split >= config.blade_min_tone_split
        or features.width_ratio >= config.blade_min_width_ratio
    ):
        return "blade", "blade_with_grasp"
    if size_mm <= config.short_max_mm or has_hole or features.end_ratio >= config.round_min_end_ratio:
        return "blade", "round_grasp"
    return "long", "long"


def _class_before_profiles(
    features: ShapeFeatures, config: ClassifyConfig
) -> tuple[Category, Subcategory] | None:
    """The class when it is decided without the axis profiles (width, end, tone), else None."""
    has_hole = features.hole_fraction >= config.hole_min_fraction
    centred_hole = has_hole and features.hole_offset <= config.hole_max_offset
    round_outline = (
        features.elongation <= config.circle_max_elongation
        and features.circularity >= config.circle_min_circularity
    )
    size_mm = features.length_m * 1000.0 if math.isfinite(features.length_m) else math.inf
    if round_outline and (centred_hole or size_mm <= config.small_round_max_mm):
        return "circle", "hollow"
    tall = math.isfinite(features.height_m) and features.height_m * 1000.0 >= config.columnar_min_height_mm
    if tall:
        # A mug seen from above shows its inside, far below its rim; a lying bottle's top is
        # solid (its median height near its highest). Stacked bottles' occluded outlines have
        # deep notches and holes, so the outline alone would call them mugs.
        open_top = features.height_fill <= config.handle_max_fill
        handle = open_top and (
            features.height_fill <= config.open_max_fill
            or (has_hole and not centred_hole)
            or (
                features.defect_depth >= config.handle_min_defect
                and features.elongation < config.long_min_elongation
            )
        )
        return ("columnar", "with_handle") if handle else ("columnar", "plain")
    if round_outline:
        return "circle", "solid"
    thin = features.elongation >= config.long_min_elongation or features.thinness <= config.long_max_thinness
    if not thin:
        return "blade", "blade_with_grasp"
    return None


def _with_class(det: Detection, category: Category, subcategory: Subcategory) -> Detection:
    return dataclasses.replace(det, category=category, subcategory=subcategory)


@register("classify", "shape", ClassifyConfig)
class ShapeClassifier:
    """Seed 000's eight types from mask shape and depth (no model)."""

    def __init__(self, config: ClassifyConfig, context: StageContext) -> None:
        self.config = config
        self.context = context

    def features(
        self, observation: Observation, detections: DetectionArray, *, lazy: bool = False
    ) -> tuple[ShapeFeatures, ...]:
        """The features of every detection, in order.

        With ``lazy``, an object whose class is decided before the axis profiles (see
        :func:`classify_features`) gets them as 1, 1, 0, 1 instead of measured: the
        classes are the same, the profiles' cost is saved.
        """
        # The colour-grid depth is shared with the depth and grasp stages (computed once per frame).
        depth_m = color_depth_m(observation) if observation.depth is not None else None
        intr = observation.calibration.color
        rgb = np.ascontiguousarray(observation.color.rgb())
        plane = None
        if depth_m is not None and detections.detections:
            # The frame's table plane as the classical segmenter fits it with its defaults
            # (computed once per frame: a hit when segment.classical ran on this frame).
            plane = default_table_plane(observation, seed=self.context.seed)
            if plane is not None and plane.inlier_fraction < self.config.min_table_fraction:
                plane = None
        return tuple(
            shape_features(
                det.mask,
                depth_m=depth_m,
                intrinsics=intr,
                color_rgb=rgb,
                ring_px=self.config.ring_px,
                plane=plane,
                bbox_px=det.bbox_px,
                profiles_if=self._needs_profiles if lazy else None,
            )
            for det in detections.detections
        )

    def _needs_profiles(self, features: ShapeFeatures) -> bool:
        return _class_before_profiles(features, self.config) is None

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        """The detections with category and subcategory set from their shape."""
        feats = self.features(observation, detections, lazy=True)
        out = tuple(
            _with_class(det, *classify_features(f, self.config))
            for det, f in zip(detections.detections, feats, strict=True)
        )
        return dataclasses.replace(detections, detections=out)


@dataclass(frozen=True)
class FusedClassifyConfig(ClassifyConfig):
    """The shape classifier's thresholds, plus how its call is weighed against the model's."""

    confusion: str = "auto"
    """Shape-confusion table: auto (the shipped table fitted on the learned segmenter's weights), a shipped name (grasplog/models/MODELS.md) or a file from `grasplog train fusion`; fit for the segmenter whose masks it classifies."""
    model_weight: float = 1.0
    """Exponent on the segmenter's probabilities (0 = the shape call with the table's most likely truth; large = the segmenter's class)."""
    smoothing: float = 0.5
    """Added to every count of the table before it is normalised (a pair never seen is unlikely, not impossible)."""
    rescore: bool = True
    """The score's class factor becomes the fused probability of the chosen class (segment.learned scores an object by its seed's strength times its top class probability): an object the two disagree on ranks lower."""

    def validate(self) -> None:
        """Refuse thresholds that cannot be met."""
        ClassifyConfig.validate(self)
        if not 0.0 <= self.model_weight <= 100.0:
            msg = (
                f"classify.model_weight must be in [0, 100] (1 = plain naive Bayes), got {self.model_weight}"
            )
            raise ConfigError(msg)
        if not self.smoothing > 0.0:
            msg = f"classify.smoothing must be > 0 (0.5 is the default), got {self.smoothing}"
            raise ConfigError(msg)


#: ``classify.confusion`` value that picks the shipped table of the segmenter's weights.
AUTO_TABLE = "auto"


def _default_table() -> str:
    """The shipped table fitted on the learned segmenter's default weights."""
    from grasplog.pipeline.learned.weights import shipped
    from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig

    weights = LearnedSegmentConfig().weights
    name = shipped_table_for(shipped(weights).sha256)
    if name is None:
        msg = f"no shipped shape-confusion table fits the default segmenter {weights}; fit one with `grasplog train fusion --weights {weights} -o table.json`"
        raise ModelError(msg)
    return name


def shape_params(config: ClassifyConfig) -> dict[str, Any]:
    """The shape classifier's parameters of a (possibly extended) classify config."""
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(ClassifyConfig)}


@register("classify", "fused", FusedClassifyConfig)
class FusedClassifier:
    """The learned segmenter's class probabilities weighed against the shape classifier's call."""

    #: Floor under the model's probabilities before the logarithm.
    _EPS = 1e-6

    def __init__(
        self, config: FusedClassifyConfig, context: StageContext, table: ShapeConfusion | None = None
    ) -> None:
        """``table`` replaces the one ``config.confusion`` names (a fit in progress).

        With ``confusion = "auto"`` the table is first the default weights' and
        :meth:`bind_segmenter` swaps in the one fitted on the segmenter actually used.
        """
        self.config = config
        self.context = context
        self._shape = ShapeClassifier(config, context)
        self._auto = table is None and config.confusion == AUTO_TABLE
        if table is None:
            table = load_shape_confusion(_default_table() if self._auto else config.confusion)
        self._use(table)

    def _use(self, table: ShapeConfusion) -> None:
        """Classify with ``table`` (refused when fitted at other shape thresholds)."""
        fitted = table.provenance.get("shape_params")
        if isinstance(fitted, dict):
            changed = [
                (name, fitted[name], value)
                for name, value in shape_params(self.config).items()
                if name in fitted and fitted[name] != value
            ]
            if changed:
                what = ", ".join(f"{n} ({a} -> {b})" for n, a, b in changed)
                sets = " ".join(f"--set classify.{n}={b!r}" for n, _, b in changed)
                msg = f"classify.fused's table {table.name} counts the shape classifier's calls at other thresholds than this config's: {what}; refit it for them with `grasplog train fusion {sets} -o table.json` and --set classify.confusion='\"table.json\"'"
                raise ConfigError(msg)
        self._table = table
        self._log_likelihood = {c: np.log(table.likelihood(self.config.smoothing, c)) for c in CONTEXTS}

    @property
    def fitted_for_sha256(self) -> str | None:
        """The sha256 of the segmenter weights the table was fitted on (None when unrecorded)."""
        value = self._table.provenance.get("segmenter_sha256")
        return value if isinstance(value, str) else None

    def bind_segmenter(self, models: tuple[tuple[str, str], ...]) -> None:
        """Fit the table to the segmenter (its ``model_info``) whose masks come in.

        With ``confusion = "auto"`` the shipped table fitted on those weights (and on the
        same heap pass, when the segmenter has one and such a table is shipped) replaces
        the default one; a table named in the config (or none shipped for the weights)
        fitted on other weights is refused, with the command that fits one.
        """
        from grasplog.pipeline.stages.segment_learned import heap_model

        fitted = self.fitted_for_sha256
        shas = tuple(sha for _, sha in models)
        heap = heap_model(models)
        if self._auto and heap is not None:
            # a table fitted with the same heap pass, when one is shipped
            name = shipped_table_for(shas[0], heap[1])
            if name is not None:
                self._use(load_shape_confusion(name))
                return
        if fitted is None or fitted in shas:
            return
        weights = ", ".join(name for name, _ in models) or "a segmenter without weights"
        fix = "fit one for these with `grasplog train fusion --weights W -o table.json` and --set classify.confusion='\"table.json\"', or use --set classify.impl='\"segmenter\"'"
        if self._auto:
            for sha in shas:
                name = shipped_table_for(sha)
                if name is not None:
                    self._use(load_shape_confusion(name))
                    return
            msg = f"classify.fused has no shipped table fitted on {weights}; {fix}"
            raise ConfigError(msg)
        msg = f"classify.fused's table {self.config.confusion!r} was fitted on other segmenter weights (sha256 {fitted[:12]}…) than {weights}; {fix}"
        raise ConfigError(msg)

    def model_info(self) -> tuple[tuple[str, str], ...]:
        """(table name, sha256) of the shape-confusion table in use."""
        return ((f"classify.fused/{self._table.name}", self._table.sha256),)

    def posterior(
        self, subcategory_probs: tuple[float, ...], shape_call: Subcategory, context: str = "alone"
    ) -> npt.NDArray[np.float64]:
        """The fused probability of every subcategory (SUBCATEGORIES order) for one object
        whose mask is ``alone`` or ``crowded`` (touches another detection's)."""
        probs = np.maximum(np.asarray(subcategory_probs, dtype=np.float64), self._EPS)
        column = self._log_likelihood[context][:, SUBCATEGORIES.index(shape_call)]
        logit = self.config.model_weight * np.log(probs) + column
        e = np.exp(logit - logit.max())
        return np.asarray(e / e.sum())

    def decide(
        self, subcategory_probs: tuple[float, ...], shape_call: Subcategory, context: str = "alone"
    ) -> Subcategory:
        """The fused subcategory of one object."""
        return SUBCATEGORIES[int(np.argmax(self.posterior(subcategory_probs, shape_call, context)))]

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        """The detections with the fused category and subcategory."""
        missing = [
            d.instance_id for d in detections.detections if len(d.subcategory_probs) != len(SUBCATEGORIES)
        ]
        if missing:
            msg = f'classify.fused needs the segmenter\'s per-subcategory probabilities, and detection(s) {missing} have none; use it after segment.learned, or set classify.impl = "shape"'
            raise PipelineError(msg)
        shaped = self._shape(observation, detections)
        contexts = detection_contexts(
            [d.mask for d in detections.detections], [d.bbox_px for d in detections.detections]
        )
        out = []
        for det, shape_det, context in zip(detections.detections, shaped.detections, contexts, strict=True):
            posterior = self.posterior(det.subcategory_probs, shape_det.subcategory, context)
            chosen = int(np.argmax(posterior))
            sub = SUBCATEGORIES[chosen]
            score = det.score
            if self.config.rescore:
                score *= float(posterior[chosen]) / max(det.subcategory_probs)
            out.append(
                dataclasses.replace(det, category=SUBCATEGORY_TO_CATEGORY[sub], subcategory=sub, score=score)
            )
        return dataclasses.replace(detections, detections=tuple(out))


@dataclass(frozen=True)
class SegmenterClassesConfig:
    """No parameters: the segmenter's classes are kept as they are."""


@register("classify", "segmenter", SegmenterClassesConfig)
class SegmenterClassifier:
    """Keeps the classes the segmenter gave (for a learned segmenter that knows them)."""

    def __init__(self, config: SegmenterClassesConfig, context: StageContext) -> None:
        self.config = config
        self.context = context

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        """The detections unchanged."""
        return detections
