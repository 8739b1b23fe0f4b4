"""classify.shape on drawn shapes and synthetic-cell scenes; classify.fused weighs the
learned segmenter's probabilities against it; classify.segmenter passes through."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scene_drawing import Prism, disc, draw_scene, rect, union

from grasplog.errors import ConfigError, PipelineError
from grasplog.pipeline.config import resolve_config
from grasplog.pipeline.masks import bbox_of_mask
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.shape_confusion import ShapeConfusion, count_pairs
from grasplog.pipeline.stages.classify import (
    ClassifyConfig,
    FusedClassifier,
    FusedClassifyConfig,
    SegmenterClassifier,
    ShapeClassifier,
)
from grasplog.types import SUBCATEGORIES, Detection, DetectionArray, Observation, Subcategory


def _detections(obs: Observation, masks: list[np.ndarray]) -> DetectionArray:
    dets = tuple(
        Detection(
            instance_id=i,
            bbox_px=bbox_of_mask(m),
            category="long",
            subcategory="long",
            score=0.9,
            mask=m,
        )
        for i, m in enumerate(masks, start=1)
    )
    return DetectionArray(stamp_ns=obs.stamp_ns, width=640, height=480, detections=dets)


def _classify(prisms: list[Prism]) -> list[tuple[str, str]]:
    obs, truth = draw_scene(prisms)
    out = ShapeClassifier(ClassifyConfig(), StageContext())(obs, _detections(obs, truth))
    return [(d.category, d.subcategory) for d in out]


BLUE, STEEL, BLACK = (40, 80, 170), (175, 178, 182), (30, 30, 32)


@pytest.mark.parametrize(
    ("prism", "expected"),
    [
        (Prism(disc(320, 240, 38, hole=25), 0.020, (200, 170, 110)), ("circle", "hollow")),  # tape roll
        (Prism(disc(320, 240, 12, hole=5), 0.003, STEEL), ("circle", "hollow")),  # washer
        (Prism(disc(320, 240, 38), 0.025, BLACK), ("circle", "solid")),  # puck
        (Prism(disc(320, 240, 33), 0.205, (40, 150, 70)), ("columnar", "plain")),  # standing bottle
        (Prism(rect(320, 240, 200, 66, 20), 0.066, (40, 150, 70)), ("columnar", "plain")),  # lying bottle
        (Prism(rect(320, 240, 140, 11, 35), 0.012, BLUE), ("long", "long")),  # pen
        (Prism(rect(320, 240, 300, 32, -10), 0.0025, (230, 232, 220)), ("long", "long")),  # ruler
        (Prism(rect(320, 240, 44, 7, 0), 0.010, STEEL), ("blade", "round_grasp")),  # screw
        (
            Prism(
                union(rect(260, 240, 150, 13, 0), disc(180, 240, 18), disc(340, 240, 19, hole=8)),
                0.006,
                STEEL,
            ),
            ("blade", "round_grasp"),
        ),  # spanner
    ],
)
def test_single_colour_shapes(prism: Prism, expected: tuple[str, str]) -> None:
    assert _classify([prism]) == [expected]


RED = (190, 40, 40)


def _mug(*, handle: bool) -> list[Prism]:
    """A mug from above: rim and handle 95 mm high, its inside down to an 8 mm floor."""
    outline = union(disc(300, 240, 41), rect(356, 240, 34, 12, 0)) if handle else disc(300, 240, 41)
    return [Prism(outline, 0.095, RED), Prism(disc(300, 240, 36), 0.008, (150, 30, 30))]


@pytest.mark.parametrize("handle", [True, False])
def test_mug_is_told_by_its_open_top(handle: bool) -> None:
    # Seen or hidden, the handle does not decide: the inside far below the rim does.
    obs, truth = draw_scene(_mug(handle=handle))
    out = ShapeClassifier(ClassifyConfig(), StageContext())(obs, _detections(obs, [truth[0] | truth[1]]))
    assert (out.detections[0].category, out.detections[0].subcategory) == ("columnar", "with_handle")


def test_notched_lying_bottle_with_a_solid_top_is_no_mug() -> None:
    # A lying bottle half hidden by another across it: a deep notch in its outline, but its
    # top is solid, so it is no mug (the outline-only rule called it one).
    bottle = Prism(rect(320, 240, 130, 66, 0), 0.066, (40, 150, 70))
    across = Prism(rect(320, 200, 50, 80, 0), 0.132, BLUE)
    obs, truth = draw_scene([bottle, across])
    feats = ShapeClassifier(ClassifyConfig(), StageContext()).features(obs, _detections(obs, [truth[0]]))
    assert feats[0].height_fill > 0.8
    outline_only = ClassifyConfig(handle_max_fill=1.0, open_max_fill=-1.0)
    assert (
        ShapeClassifier(outline_only, StageContext())(obs, _detections(obs, [truth[0]]))
        .detections[0]
        .subcategory
        == "with_handle"
    )
    out = ShapeClassifier(ClassifyConfig(), StageContext())(obs, _detections(obs, [truth[0]]))
    assert (out.detections[0].category, out.detections[0].subcategory) == ("columnar", "plain")


def test_synthetic_stacked_bottles_are_plain_columnar() -> None:
    from grasplog.datasets.synthetic import make_scene

    classifier = ShapeClassifier(ClassifyConfig(), StageContext())
    right = total = 0
    for seed in range(940, 944):
        scene = make_scene(seed=seed, preset="stacked")
        dets = _detections(scene.observation, [t.mask for t in scene.truth])
        for det in classifier(scene.observation, dets):
            total += 1
            right += (det.category, det.subcategory) == ("columnar", "plain")
    assert right / total >= 0.8, (right, total)


def test_two_tone_knife_is_a_blade_with_grasp_part() -> None:
    handle = Prism(rect(250, 240, 105, 24, 0), 0.017, (100, 60, 30))
    blade = Prism(rect(365, 240, 125, 20, 0), 0.008, STEEL)
    obs, truth = draw_scene([handle, blade])
    out = ShapeClassifier(ClassifyConfig(), StageContext())(obs, _detections(obs, [truth[0] | truth[1]]))
    assert (out.detections[0].category, out.detections[0].subcategory) == ("blade", "blade_with_grasp")


def test_ids_masks_scores_and_boxes_are_kept() -> None:
    obs, truth = draw_scene(
        [Prism(disc(200, 200, 30), 0.02, BLACK), Prism(rect(450, 300, 140, 11, 0), 0.012, BLUE)]
    )
    dets = _detections(obs, truth)
    out = ShapeClassifier(ClassifyConfig(), StageContext())(obs, dets)
    for a, b in zip(dets, out, strict=True):
        assert (a.instance_id, a.bbox_px, a.score) == (b.instance_id, b.bbox_px, b.score)
        assert a.mask is b.mask


def test_segmenter_classes_pass_through_and_both_are_registered() -> None:
    obs, truth = draw_scene([Prism(disc(200, 200, 30), 0.02, BLACK)])
    dets = _detections(obs, truth)
    assert (
        SegmenterClassifier(get_stage("classify", "segmenter").config_cls(), StageContext())(obs, dets)
        is dets
    )
    assert resolve_config([{"classify": {"impl": "shape"}}]).stage("classify").impl == "shape"
    assert resolve_config([{"classify": {"impl": "segmenter"}}]).stage("classify").impl == "segmenter"


def test_synthetic_cell_isolated_objects_are_classified() -> None:
    from grasplog.datasets.synthetic import make_scene

    classifier = ShapeClassifier(ClassifyConfig(), StageContext())
    right = total = 0
    for seed in range(910, 925):
        scene = make_scene(seed=seed, preset="isolated")
        obs = scene.observation
        # Classify the true masks: this measures the classifier, not the segmenter.
        dets = _detections(obs, [t.mask for t in scene.truth])
        out = classifier(obs, dets)
        for det, truth in zip(out, scene.truth, strict=True):
            total += 1
            right += (det.category, det.subcategory) == (truth.category, truth.subcategory)
    assert right / total >= 0.8, (right, total)


def _probs(**given: float) -> tuple[float, ...]:
    """Probabilities over SUBCATEGORIES: the named ones, the rest sharing what is left."""
    rest = (1.0 - sum(given.values())) / (len(SUBCATEGORIES) - len(given))
    return tuple(given.get(sub, rest) for sub in SUBCATEGORIES)


def _fused(
    pairs: list[tuple[Subcategory, Subcategory]],
    crowded: list[tuple[Subcategory, Subcategory]] | None = None,
    **params: float,
) -> FusedClassifier:
    """A fused classifier over a table of ``pairs`` alone and ``crowded`` (default: the same)."""
    triples = [("alone", t, s) for t, s in pairs] + [("crowded", t, s) for t, s in crowded or pairs]
    table = ShapeConfusion(name="t", counts=count_pairs(triples), sha256="0" * 64, provenance={})
    return FusedClassifier(FusedClassifyConfig(**params), StageContext(), table)  # type: ignore[arg-type]


# The shape classifier never misses scissors (blade_with_grasp) but calls a third of the
# plain bottles with_handle; the model is the other way round.
PAIRS: list[tuple[Subcategory, Subcategory]] = (
    [("blade_with_grasp", "blade_with_grasp")] * 40
    + [("round_grasp", "round_grasp")] * 30
    + [("round_grasp", "long")] * 10
    + [("plain", "plain")] * 40
    + [("plain", "with_handle")] * 20
    + [("with_handle", "with_handle")] * 20
)


def test_fused_class_takes_the_reliable_call_of_either() -> None:
    fused = _fused(PAIRS)
    # The model leans to round_grasp; the shape call, never wrong on scissors in the
    # table, decides: it would have called round_grasp objects round_grasp or long.
    assert (
        fused.decide(_probs(round_grasp=0.6, blade_with_grasp=0.3), "blade_with_grasp") == "blade_with_grasp"
    )
    # A confident model against a shape call that is often wrong for that truth.
    assert fused.decide(_probs(plain=0.97), "with_handle") == "plain"
    # Both agree: no change.
    assert fused.decide(_probs(with_handle=0.9), "with_handle") == "with_handle"


def test_model_weight_moves_the_balance_between_the_two() -> None:
    probs, call = _probs(round_grasp=0.6, blade_with_grasp=0.3), "blade_with_grasp"
    assert _fused(PAIRS, model_weight=0.0).decide(probs, call) == "blade_with_grasp"
    assert _fused(PAIRS, model_weight=50.0).decide(probs, call) == "round_grasp"
    with pytest.raises(ConfigError, match="model_weight"):
        FusedClassifyConfig(model_weight=-1.0).validate()
    with pytest.raises(ConfigError, match="smoothing"):
        FusedClassifyConfig(smoothing=0.0).validate()


def test_fused_classifier_refuses_detections_without_probabilities() -> None:
    obs, truth = draw_scene([Prism(disc(200, 200, 30), 0.02, BLACK)])
    with pytest.raises(PipelineError, match="per-subcategory probabilities"):
        _fused(PAIRS)(obs, _detections(obs, truth))


def test_fused_classifier_keeps_everything_but_the_class_and_names_its_table() -> None:
    obs, truth = draw_scene(
        [Prism(disc(200, 200, 30), 0.02, BLACK), Prism(rect(450, 300, 140, 11, 0), 0.012, BLUE)]
    )
    plain = _probs(plain=0.95)
    dets = _detections(obs, truth)
    dets = DetectionArray(
        stamp_ns=dets.stamp_ns,
        width=dets.width,
        height=dets.height,
        detections=tuple(replace(d, subcategory_probs=plain) for d in dets),
    )
    kept = FusedClassifier(FusedClassifyConfig(rescore=False), StageContext())
    rescored = FusedClassifier(FusedClassifyConfig(), StageContext())
    shape = ShapeClassifier(ClassifyConfig(), StageContext())(obs, dets)
    for a, b, c, s in zip(dets, kept(obs, dets), rescored(obs, dets), shape, strict=True):
        assert (a.instance_id, a.bbox_px, a.score, a.subcategory_probs) == (
            b.instance_id,
            b.bbox_px,
            b.score,
            b.subcategory_probs,
        )
        assert a.mask is b.mask
        assert (b.category, b.subcategory) == (c.category, c.subcategory)
        # the score's class factor (0.95) becomes the fused probability of the class
        posterior = rescored.posterior(plain, s.subcategory)
        assert c.score == pytest.approx(a.score * posterior.max() / 0.95)
        assert posterior.sum() == pytest.approx(1.0)
    ((name, sha),) = rescored.model_info()
    assert name == "classify.fused/shape-confusion-v10"  # the default weights' table
    assert len(sha) == 64


@pytest.mark.slow
def test_default_chain_classifies_every_object_of_a_handful_of_scenes() -> None:
    """The default weights' masks (segmenter-v10; v8 and v7 before it) with the fused classes, on the recall test's six isolated
    scenes and six stacked ones: every object found at IoU >= 0.5 gets its subcategory.
    Measured when the fused classifier became the default: alone, the model gets 12 of
    the 14 isolated objects right (it calls a pair of scissors and a nut otherwise), the
    shape classifier 29 of the 33 stacked ones."""
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE
    from grasplog.pipeline.config import default_config
    from grasplog.replay.metrics import mask_iou_matrix, match_frame

    config = default_config()
    seg_cfg, cls_cfg = config.stage("segment"), config.stage("classify")
    segmenter = get_stage("segment", seg_cfg.impl).factory(seg_cfg.params, StageContext(threads=1))
    classify = get_stage("classify", cls_cfg.impl).factory(cls_cfg.params, StageContext(threads=1))
    for preset, found_at_least in (("isolated", 14), ("stacked", 33)):
        right = found = 0
        for seed in range(EVAL_SEED_BASE, EVAL_SEED_BASE + 6):
            scene = make_scene(seed=seed, preset=preset)
            dets = classify(scene.observation, segmenter.segment(scene.observation))
            iou = mask_iou_matrix([d.mask for d in dets], [t.mask for t in scene.truth])
            match = match_frame(iou, [d.score for d in dets], threshold=0.5)
            for det, j in zip(dets.detections, match.pred_to_truth, strict=True):
                if j >= 0:
                    found += 1
                    right += det.subcategory == scene.truth[j].subcategory
        assert found >= found_at_least, (preset, found)
        assert right == found, (preset, right, found)


def test_a_table_refuses_shape_thresholds_it_was_not_fitted_at() -> None:
    shipped = FusedClassifier(FusedClassifyConfig(), StageContext())
    assert shipped.fitted_for_sha256 is not None
    with pytest.raises(ConfigError, match=r"columnar_min_height_mm \(40.0 -> 30.0\)") as err:
        FusedClassifier(FusedClassifyConfig(columnar_min_height_mm=30.0), StageContext())
    assert "grasplog train fusion --set classify.columnar_min_height_mm=30.0" in str(err.value)
    # the fusion's own parameters are not the table's business
    FusedClassifier(FusedClassifyConfig(model_weight=2.0, rescore=False), StageContext())


def test_a_pipeline_refuses_a_table_fitted_on_other_weights() -> None:
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.core import Pipeline

    v6 = 'segment.weights="segmenter-v6"'
    with pytest.raises(ConfigError, match="fitted on other segmenter weights") as err:
        Pipeline(
            apply_overrides(segmenter="learned", assignments=[v6, 'classify.confusion="shape-confusion-v7"'])
        )
    assert "grasplog train fusion --weights" in str(err.value)
    # auto finds no shipped table for v6 and says so
    with pytest.raises(ConfigError, match=r"no shipped table fitted on segment\.learned/segmenter-v6") as err:
        Pipeline(apply_overrides(segmenter="learned", assignments=[v6]))
    assert "grasplog train fusion --weights" in str(err.value)
    # the same weights with their own classes need no table
    Pipeline(apply_overrides(segmenter="learned", assignments=[v6, 'classify.impl="segmenter"']))


@pytest.mark.parametrize(
    ("weights", "table"),
    [
        ("segmenter-v12", "shape-confusion-v12"),
        ("segmenter-v11", "shape-confusion-v11"),
        ("segmenter-v10", "shape-confusion-v10"),
        ("segmenter-v8", "shape-confusion-v8"),
        ("segmenter-v9", "shape-confusion-v9"),
    ],
)
def test_the_auto_table_is_the_one_fitted_on_the_weights_in_use(weights: str, table: str) -> None:
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.core import Pipeline
    from grasplog.pipeline.shape_confusion import load_shape_confusion

    pipeline = Pipeline(apply_overrides(segmenter="learned", assignments=[f'segment.weights="{weights}"']))
    expected = load_shape_confusion(table)
    assert (f"classify.fused/{table}", expected.sha256) in pipeline.model_info()
    # a default-built stage starts from the default weights' table
    default = FusedClassifier(FusedClassifyConfig(), StageContext())
    assert default.model_info()[0][0] == "classify.fused/shape-confusion-v10"


def test_the_shape_call_counts_for_more_on_an_outline_no_other_object_hides() -> None:
    """A bottle under another has notches the shape rules take for a mug's handle; alone, it does not."""
    alone = [("plain", "plain")] * 99 + [("plain", "with_handle")] + [("with_handle", "with_handle")] * 20
    crowded = (
        [("plain", "plain")] * 70 + [("plain", "with_handle")] * 30 + [("with_handle", "with_handle")] * 20
    )
    fused = _fused(alone, crowded)
    confident_bottle = _probs(plain=0.8, with_handle=0.033)
    assert fused.decide(confident_bottle, "with_handle", "alone") == "with_handle"
    assert fused.decide(confident_bottle, "with_handle", "crowded") == "plain"
