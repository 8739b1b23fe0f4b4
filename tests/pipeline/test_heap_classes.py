"""The heap pass's class model: features, the softmax fit, the file, and the stage using it."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.learned.classes import (
    class_feature_names,
    class_features,
    load_heap_classes,
    save_heap_classes,
    shipped_classes_for,
)
from grasplog.pipeline.learned.inference import RawInstance
from grasplog.pipeline.learned.mlp import FitSettings, fit_softmax_mlp, softmax, softmax_forward
from grasplog.pipeline.learned.quality import feature_names, instance_features
from grasplog.pipeline.learned.weights import sha256_file, shipped
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig, LearnedSegmenter
from grasplog.types import SUBCATEGORIES

KINDS = ("nut", "screw", "hex_key")
SUBS = ("long", "hollow", "round_grasp")


def _inst(mask: np.ndarray, probs: tuple[float, ...], score: float = 0.4) -> RawInstance:
    ys, xs = np.nonzero(mask)
    best = int(np.argmax(probs))
    return RawInstance(
        mask=mask,
        bbox_px=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
        score=score,
        subcategory_index=best,
        subcategory_prob=probs[best],
        kind_index=1,
        kind_prob=0.6,
        subcategory_probs=probs,
    )


def test_features_are_the_quality_features_and_the_log_class_probabilities() -> None:
    mask = np.zeros((30, 30), bool)
    mask[5:25, 10:13] = True
    inst = _inst(mask, (0.7, 0.0, 0.3))
    rows = class_features([inst], [instance_features(inst, KINDS)])
    names = class_feature_names(KINDS, SUBS)
    assert rows.shape == (1, len(names)) == (1, len(feature_names(KINDS)) + 3)
    assert names[-3:] == ("log_p:long", "log_p:hollow", "log_p:round_grasp")
    assert rows[0, : len(feature_names(KINDS))] == pytest.approx(instance_features(inst, KINDS))
    assert rows[0, -3:] == pytest.approx(np.log([0.7, 1e-4, 0.3]))  # floored at 1e-4
    assert class_features([], []).shape == (0, 0)


def test_the_softmax_fit_learns_what_tells_the_classes_apart_and_is_repeatable() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 2))
    labels = np.where(x[:, 0] > 0.5, 2, np.where(x[:, 1] > 0, 1, 0)).astype(np.int64)
    features = np.concatenate([np.ones((300, 1)), x], axis=1)
    settings = FitSettings(hidden=8, epochs=300)
    mean, scale, *net = fit_softmax_mlp(features, labels, 4, settings)
    assert (mean[0], scale[0]) == (0.0, 1.0)
    probs = softmax(softmax_forward((features - mean) / scale, *net)[1])
    assert probs.shape == (300, 4)
    assert probs.sum(axis=1) == pytest.approx(np.ones(300))
    assert (probs.argmax(axis=1) == labels).mean() > 0.95
    assert probs[:, 3].max() < 0.05  # a class with no row stays unlikely
    again = fit_softmax_mlp(features, labels, 4, settings)
    assert all(np.array_equal(a, b) for a, b in zip((mean, scale, *net), again, strict=True))
    with pytest.raises(ModelError, match=r"labels must lie in 0\.\.3, got 4\.\.4"):
        fit_softmax_mlp(features, np.full(300, 4, np.int64), 4)


def _model(
    tmp_path: Path, kinds: tuple[str, ...], subs: tuple[str, ...], provenance: dict[str, object]
) -> Path:
    """A model of one hidden unit that reads the solidity: a solid mask (a straight bar)
    is the last subcategory, a hollow one (an L) the first."""
    names = class_feature_names(kinds, subs)
    d, k = len(names), len(subs)
    w1 = np.zeros((d, 1))
    w1[names.index("solidity"), 0] = 1.0
    w2 = np.zeros((1, k))
    w2[0, 0], w2[0, -1] = -20.0, 20.0
    b2 = np.zeros(k)
    b2[0], b2[-1] = 15.0, -15.0  # the boundary at a solidity of 0.75
    path = tmp_path / "heap-classes-test.json"
    save_heap_classes(
        path,
        kinds=kinds,
        subcategories=subs,
        mean=np.zeros(d),
        scale=np.ones(d),
        hidden_weights=w1,
        hidden_bias=np.zeros(1),
        output_weights=w2,
        output_bias=b2,
        provenance=provenance,
    )
    return path


def test_a_model_file_round_trips_and_reclassifies(tmp_path: Path) -> None:
    path = _model(tmp_path, KINDS, SUBS, {"note": "test"})
    model = load_heap_classes(str(path))
    assert model.sha256 == sha256_file(path)
    assert (model.kinds, model.subcategories) == (KINDS, SUBS)
    bar, ell = np.zeros((40, 40), bool), np.zeros((40, 40), bool)
    bar[5:35, 10:14] = True
    ell[5:35, 10:14] = True
    ell[31:35, 10:35] = True
    # the network calls both the first subcategory at 0.5
    insts = [_inst(bar, (0.5, 0.1, 0.4), score=0.2), _inst(ell, (0.5, 0.1, 0.4), score=0.2)]
    out = model.reclassify(insts, [instance_features(i, KINDS) for i in insts])
    assert out[0].subcategory_index == 2  # the bar
    assert out[1].subcategory_index == 0  # the L
    for new in out:
        assert sum(new.subcategory_probs) == pytest.approx(1.0)
        assert new.subcategory_prob == max(new.subcategory_probs)
        # the seed's strength (0.2 / 0.5) times the new class probability
        assert new.score == pytest.approx(0.4 * new.subcategory_prob)
    assert out[0].mask is bar
    assert model.reclassify([], []) == []


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"format": "other"}, "not a heap class model"),
        ({"format_version": 99}, "another grasplog version"),
        ({"features": ["bias"]}, "features are not"),
        ({"subcategories": []}, "subcategories must be a list"),
        ({"output_weights": [[1.0]]}, "output_weights must be one list of 1 numbers per output"),
        ({"output_bias": [1.0]}, "output_bias must be 3 finite"),
        ({"hidden_weights": []}, "hidden_weights must be"),
        ({"scale": None}, "scale must be"),
    ],
)
def test_a_bad_model_file_says_what_is_wrong(tmp_path: Path, edit: dict[str, object], expected: str) -> None:
    path = _model(tmp_path, KINDS, SUBS, {})
    payload = json.loads(path.read_text())
    payload.update(edit)
    path.write_text(json.dumps(payload))
    with pytest.raises(ModelError, match=expected):
        load_heap_classes(str(path))


def test_the_stage_gives_heap_instances_the_model_s_classes(tmp_path: Path) -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE

    obs = make_scene(seed=EVAL_SEED_BASE, preset="tools").observation
    config = LearnedSegmentConfig(
        heap_weights="heap-v4", heap_quality="", heap_classes="", score_threshold=0.0
    )
    plain = LearnedSegmenter(config, StageContext(threads=1))
    rows = plain.heap_instances(obs)
    assert len(rows) >= 5
    fitted_for = {
        "segmenter_sha256": shipped("segmenter-v10").sha256,
        "heap_sha256": shipped("heap-v4").sha256,
    }
    path = _model(tmp_path, plain.spec.kinds, plain.spec.subcategories, fitted_for)
    model = load_heap_classes(str(path))
    classed = LearnedSegmenter(replace(config, heap_classes=str(path)), StageContext(threads=1))
    assert classed.model_info()[-1] == ("segment.learned.heap_classes/heap-classes-test", model.sha256)
    again = classed.heap_instances(obs)
    assert [inst.bbox_px for inst, _ in again] == [inst.bbox_px for inst, _ in rows]
    want = model.reclassify([inst for inst, _ in rows], [f for _, f in rows])
    assert [inst.subcategory_probs for inst, _ in again] == [inst.subcategory_probs for inst in want]
    # the model's classes end up in the detections
    boxes = {inst.bbox_px: inst for inst in want}
    heap_dets = [d for d in classed.segment(obs) if d.bbox_px in boxes]
    assert heap_dets
    for det in heap_dets:
        inst = boxes[det.bbox_px]
        assert det.subcategory == SUBCATEGORIES[inst.subcategory_index]
        assert det.score == pytest.approx(inst.score)
    other = _model(tmp_path, KINDS, plain.spec.subcategories, fitted_for)
    with pytest.raises(ConfigError, match="other kinds"):
        LearnedSegmenter(replace(config, heap_classes=str(other)), StageContext(threads=1))
    elsewhere = _model(tmp_path, plain.spec.kinds, plain.spec.subcategories, {"segmenter_sha256": "0" * 64})
    with pytest.raises(ConfigError, match="fitted for other segment and heap weights"):
        LearnedSegmenter(replace(config, heap_classes=str(elsewhere)), StageContext(threads=1))


@pytest.mark.parametrize("heap_name", ["heap-v4", "heap-v5"])
def test_the_shipped_model_goes_with_its_heap_weights_and_is_named_in_the_session(heap_name: str) -> None:
    first, heap = shipped("segmenter-v10").sha256, shipped(heap_name).sha256
    name = shipped_classes_for(first, heap)
    assert name == f"heap-classes-{heap_name}"
    model = load_heap_classes(name)
    assert model.provenance["heap_sha256"] == heap
    assert "grasplog train classes" in model.provenance["command"]
    assert shipped_classes_for(first, shipped("heap-v3").sha256) is None
    seg = LearnedSegmenter(LearnedSegmentConfig(heap_weights=heap_name), StageContext(threads=1))
    assert seg.model_info()[-1] == (f"segment.learned.heap_classes/{name}", model.sha256)
    # heap-v3 has no class model: auto leaves its network's classes
    v3 = LearnedSegmenter(LearnedSegmentConfig(heap_weights="heap-v3"), StageContext(threads=1))
    assert not any(n.startswith("segment.learned.heap_classes/") for n, _ in v3.model_info())
