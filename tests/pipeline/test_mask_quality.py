"""The heap pass's mask-quality model: features, the fit, the file, and the stage using it."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.learned.inference import RawInstance
from grasplog.pipeline.learned.quality import (
    AGREEMENT_FEATURES,
    BASE_FEATURES,
    FitSettings,
    agreement_features,
    feature_names,
    fit_mlp,
    heap_looks,
    instance_features,
    load_mask_quality,
    mlp_forward,
    save_mask_quality,
    shipped_quality_for,
)
from grasplog.pipeline.learned.weights import sha256_file, shipped
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig, LearnedSegmenter

KINDS = ("nut", "screw", "wrench")


def _inst(mask: np.ndarray, kind: str = "nut", score: float = 0.5) -> RawInstance:
    ys, xs = np.nonzero(mask)
    return RawInstance(
        mask=mask,
        bbox_px=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
        score=score,
        subcategory_index=0,
        subcategory_prob=0.8,
        kind_index=KINDS.index(kind),
        kind_prob=0.7,
    )


def _feature(values: np.ndarray, name: str, kinds: tuple[str, ...] = KINDS) -> float:
    return float(values[feature_names(kinds).index(name)])


def test_features_tell_a_whole_nut_from_two_merged_and_a_piece() -> None:
    ring = np.zeros((60, 80), bool)
    ring[10:30, 10:30] = True
    ring[16:24, 16:24] = False  # the nut's hole
    two = ring.copy()
    two[10:30, 40:60] = ring[10:30, 10:30]  # a second nut beside it, apart
    bar = np.zeros((60, 80), bool)
    bar[20:24, 5:65] = True
    one, pair, long_ = (
        instance_features(_inst(ring), KINDS),
        instance_features(_inst(two), KINDS),
        instance_features(_inst(bar, "screw", 0.2), KINDS),
    )
    assert one.shape == (len(feature_names(KINDS)),) == (len(BASE_FEATURES) + 4 * len(KINDS),)
    assert _feature(one, "holes") == 1.0
    assert _feature(pair, "holes") == 2.0
    assert _feature(one, "fragmented") == 0.0
    assert _feature(pair, "fragmented") == 1.0
    assert _feature(pair, "largest_part") == pytest.approx(0.5)
    assert _feature(one, "log_area") == pytest.approx(np.log(20 * 20 - 8 * 8))
    assert _feature(pair, "solidity") < 0.75 < _feature(one, "solidity")
    assert _feature(long_, "solidity") == pytest.approx(1.0, abs=0.05)
    assert _feature(long_, "elongation") > 2.0 > _feature(one, "elongation")
    assert _feature(long_, "log_score") == pytest.approx(np.log(0.2))
    # per kind: only the predicted kind's columns are set
    assert _feature(long_, "kind:screw") == 1.0
    assert _feature(long_, "kind:nut") == _feature(long_, "kind:nut*log_area") == 0.0
    assert _feature(long_, "kind:screw*log_area^2") == pytest.approx(_feature(long_, "log_area") ** 2)


def test_agreement_features_tell_a_merged_pair_and_its_pieces_from_a_tool_every_set_finds() -> None:
    """Three hypothesis sets of one crop: two cut a pair of screws apart, one merges
    them; a nut beside them is found alike by all three."""
    shape = (40, 60)
    left, right, nut = (np.zeros(shape, bool) for _ in range(3))
    left[5:10, 5:25] = True
    right[5:10, 25:45] = True
    nut[20:35, 40:55] = True
    nut_shifted = np.roll(nut, 1, axis=1)  # nearly the same mask
    apart = [_inst(left, "screw"), _inst(right, "screw"), _inst(nut)]
    merged = [_inst(left | right, "screw"), _inst(nut_shifted)]
    rows = agreement_features([apart, list(apart), merged], shape)
    assert [r.shape for r in rows] == [(3, len(AGREEMENT_FEATURES)), (3, 3), (2, 3)]
    agree, split, part = (
        AGREEMENT_FEATURES.index(n) for n in ("agree_iou", "split_elsewhere", "part_elsewhere")
    )
    # the merged mask: half as large as each piece's IoU with it, split by both other sets
    assert rows[2][0, agree] == pytest.approx(0.5)
    assert rows[2][0, split] == 1.0
    assert rows[2][0, part] == 0.0
    # each piece: found again by the other apart set (IoU 1), part of the merged mask
    assert rows[0][0, agree] == pytest.approx((1.0 + 0.5) / 2)
    assert rows[0][0, part] == pytest.approx(0.5)
    assert rows[0][0, split] == 0.0
    # the nut: found by every set, neither split nor a part
    nut_iou = (nut & nut_shifted).sum() / (nut | nut_shifted).sum()
    assert rows[0][2, agree] == pytest.approx((1.0 + nut_iou) / 2)
    assert rows[2][1].tolist() == pytest.approx([nut_iou, 0.0, 0.0])
    # one set: nothing to agree with
    assert agreement_features([apart], shape)[0].tolist() == [[0.0, 0.0, 0.0]] * 3
    assert agreement_features([[], merged], shape)[1].tolist() == [[0.0, 0.0, 0.0]] * 2


def test_a_model_with_agreement_features_round_trips_and_needs_them(tmp_path: Path) -> None:
    assert feature_names(KINDS, agreement=True) == feature_names(KINDS) + AGREEMENT_FEATURES
    path = _model(tmp_path, KINDS, {}, feature="agree_iou", weight=1.0, agreement=True)
    model = load_mask_quality(str(path))
    assert model.agreement
    assert not load_mask_quality(str(_model(tmp_path, KINDS, {}))).agreement
    mask = np.zeros((20, 20), bool)
    mask[2:8, 2:8] = True
    inst = _inst(mask)
    row = np.concatenate([instance_features(inst, KINDS), [0.9, 0.0, 0.0]])
    assert model.rescore([inst], [row])[0].score == pytest.approx(0.8 / (1 + np.exp(-0.9)))
    with pytest.raises(ModelError, match="agreement features"):
        model.rescore([inst])


def test_the_fit_ranks_by_what_separates_the_rows_and_is_repeatable() -> None:
    from grasplog.datasets.quality import rank_auc

    rng = np.random.default_rng(3)
    n = 400
    good = rng.random(n) < 0.5
    # the second column tells the rows apart, the third is noise
    x = np.column_stack([np.ones(n), rng.normal(size=n) + 2.0 * good, rng.normal(size=n)])
    fitted = fit_mlp(x, good.astype(float), FitSettings(hidden=8, epochs=200))
    again = fit_mlp(x, good.astype(float), FitSettings(hidden=8, epochs=200))
    assert all(np.array_equal(a, b) for a, b in zip(fitted, again, strict=True))
    mean, scale, w1, b1, w2, b2 = fitted
    assert (mean[0], scale[0]) == (0.0, 1.0)  # the bias column is left as it is
    assert w1.shape == (3, 8)
    logits = mlp_forward((x - mean) / scale, w1, b1, w2, b2)[1]
    assert rank_auc(logits, good) > 0.85
    # another seed starts elsewhere
    assert not np.array_equal(
        fit_mlp(x, good.astype(float), FitSettings(hidden=8, epochs=200, seed=1))[2], w1
    )
    # with nothing to tell the rows apart, the probability is the share of positives
    const = np.ones((10, 1))
    m0, s0, *net = fit_mlp(const, np.array([1.0] * 3 + [0.0] * 7), FitSettings(hidden=4))
    p = 1 / (1 + np.exp(-mlp_forward((const - m0) / s0, *net)[1]))
    assert p == pytest.approx(np.full(10, 0.3), abs=0.02)
    with pytest.raises(ModelError, match="at least one row"):
        fit_mlp(np.zeros((0, 3)), np.zeros(0))


def _model(
    tmp_path: Path,
    kinds: tuple[str, ...],
    provenance: dict[str, object],
    *,
    feature: str = "log_area",
    weight: float = 2.0,
    agreement: bool = False,
) -> Path:
    """A model of one hidden unit whose logit is ``weight`` times one feature (by default
    twice the log area: the larger, the likelier)."""
    names = feature_names(kinds, agreement=agreement)
    d = len(names)
    w1 = np.zeros((d, 1))
    w1[names.index(feature), 0] = weight
    path = tmp_path / ("mask-quality-test-agreement.json" if agreement else "mask-quality-test.json")
    save_mask_quality(
        path,
        kinds=kinds,
        mean=np.zeros(d),
        scale=np.ones(d),
        hidden_weights=w1,
        hidden_bias=np.zeros(1),
        output_weights=np.ones(1),
        output_bias=0.0,
        provenance=provenance,
        agreement=agreement,
    )
    return path


def test_a_model_file_round_trips_and_rescores(tmp_path: Path) -> None:
    path = _model(tmp_path, KINDS, {"note": "test"})
    model = load_mask_quality(str(path))
    assert model.sha256 == sha256_file(path)
    assert model.kinds == KINDS
    small, large = np.zeros((40, 40), bool), np.zeros((40, 40), bool)
    small[5:7, 5:7] = True
    large[5:25, 5:25] = True
    out = model.rescore([_inst(small, score=0.9), _inst(large, score=0.1)])
    # the model's probability times the class probability (0.8)
    assert out[1].score == pytest.approx(0.8, abs=1e-3)
    assert out[1].mask is large  # only the score changes
    assert out[0].score == pytest.approx(0.8 / (1 + np.exp(-2.0 * np.log(4))))
    assert model.rescore([]) == []


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"format": "other"}, "not a mask-quality model"),
        ({"format_version": 99}, "another grasplog version"),
        ({"features": ["bias"]}, "features are not"),
        ({"output_weights": [1.0, 2.0]}, "output_weights must be 1 finite"),
        ({"hidden_weights": []}, "hidden_weights must be"),
        ({"hidden_weights": [[1.0]]}, "each row of hidden_weights must be"),
        ({"output_bias": None}, "output_bias must be"),
        ({"scale": None}, "scale must be"),
    ],
)
def test_a_bad_model_file_says_what_is_wrong(tmp_path: Path, edit: dict[str, object], expected: str) -> None:
    path = _model(tmp_path, KINDS, {})
    payload = json.loads(path.read_text())
    payload.update(edit)
    path.write_text(json.dumps(payload))
    with pytest.raises(ModelError, match=expected):
        load_mask_quality(str(path))
    with pytest.raises(ModelError, match="neither a shipped model"):
        load_mask_quality(str(tmp_path / "missing.json"))


@pytest.mark.parametrize("heap_name", ["heap-v4", "heap-v5"])
def test_the_shipped_model_goes_with_its_heap_weights_and_is_named_in_the_session(heap_name: str) -> None:
    first, heap = shipped("segmenter-v10").sha256, shipped(heap_name).sha256
    name = shipped_quality_for(first, heap)
    assert name == f"mask-quality-{heap_name}"
    model = load_mask_quality(name)
    assert model.provenance["heap_sha256"] == heap
    assert "grasplog train quality" in model.provenance["command"]
    assert shipped_quality_for(first, shipped("heap-v3").sha256) is None
    seg = LearnedSegmenter(LearnedSegmentConfig(heap_weights=heap_name), StageContext(threads=1))
    assert seg.model_info()[2] == (f"segment.learned.heap_quality/{name}", model.sha256)
    off = LearnedSegmenter(
        LearnedSegmentConfig(heap_weights="heap-v4", heap_quality="", heap_classes=""),
        StageContext(threads=1),
    )
    assert len(off.model_info()) == 2
    # a model fitted for other weights is refused, with what to do
    with pytest.raises(ConfigError, match="fitted for other segment and heap weights"):
        LearnedSegmenter(
            LearnedSegmentConfig(heap_weights="heap-v3", heap_quality=name), StageContext(threads=1)
        )


def test_the_stage_scores_heap_instances_with_the_model(tmp_path: Path) -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE

    obs = make_scene(seed=EVAL_SEED_BASE, preset="tools").observation
    config = LearnedSegmentConfig(
        heap_weights="heap-v4", heap_quality="", heap_classes="", score_threshold=0.0
    )
    plain = LearnedSegmenter(config, StageContext(threads=1))
    rows = plain.heap_instances(obs)
    assert len(rows) >= 5  # a heap split into several tools
    assert all(f.shape == (len(feature_names(plain.spec.kinds)),) for _, f in rows)
    fitted_for = {
        "segmenter_sha256": shipped("segmenter-v10").sha256,
        "heap_sha256": shipped("heap-v4").sha256,
    }
    model_path = _model(tmp_path, plain.spec.kinds, fitted_for)
    model = load_mask_quality(str(model_path))
    scored = LearnedSegmenter(replace(config, heap_quality=str(model_path)), StageContext(threads=1))
    assert scored.model_info()[-1] == ("segment.learned.heap_quality/mask-quality-test", model.sha256)
    # the same instances, each scored by the model from the network's features
    again = scored.heap_instances(obs)
    assert [inst.bbox_px for inst, _ in again] == [inst.bbox_px for inst, _ in rows]
    expected = model.probability(np.stack([f for _, f in rows])) * [inst.subcategory_prob for inst, _ in rows]
    assert [inst.score for inst, _ in again] == pytest.approx(expected.tolist())
    assert [inst.score for inst, _ in rows] != pytest.approx(expected.tolist())
    # the detections: the model's scores for the heap pass's, the network's for the rest
    heap_boxes = {inst.bbox_px for inst, _ in rows}
    plain_scores = {d.bbox_px: d.score for d in plain.segment(obs)}
    by_model = {inst.bbox_px: inst.score for inst, _ in again}
    for det in scored.segment(obs):
        want = by_model[det.bbox_px] if det.bbox_px in heap_boxes else plain_scores[det.bbox_px]
        assert det.score == pytest.approx(want)
    other = _model(tmp_path, KINDS, fitted_for)
    with pytest.raises(ConfigError, match="other kinds"):
        LearnedSegmenter(replace(config, heap_quality=str(other)), StageContext(threads=1))


def test_the_stage_gives_a_model_with_agreement_features_each_instance_s_agreement(tmp_path: Path) -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE

    obs = make_scene(seed=EVAL_SEED_BASE, preset="tools").observation
    config = LearnedSegmentConfig(
        heap_weights="heap-v4", heap_quality="", heap_classes="", heap_second_scale=2.5, score_threshold=0.0
    )
    plain = LearnedSegmenter(config, StageContext(threads=1))
    rows = plain.heap_instances(obs, agreement=True)
    base = plain.heap_instances(obs)
    n = len(feature_names(plain.spec.kinds))
    assert all(f.shape == (n + len(AGREEMENT_FEATURES),) for _, f in rows)
    assert all(np.array_equal(f[:n], g) for (_, f), (_, g) in zip(rows, base, strict=True))
    agree = np.stack([f[n:] for _, f in rows])
    assert agree[:, 0].max() > 0.8  # the two looks find some tools alike
    assert ((agree >= 0) & (agree <= 1)).all()
    names = feature_names(plain.spec.kinds, agreement=True)
    w1 = np.zeros((len(names), 1))
    w1[names.index("agree_iou"), 0] = 4.0
    path = tmp_path / "mask-quality-agree.json"
    save_mask_quality(
        path,
        kinds=plain.spec.kinds,
        mean=np.zeros(len(names)),
        scale=np.ones(len(names)),
        hidden_weights=w1,
        hidden_bias=np.zeros(1),
        output_weights=np.ones(1),
        output_bias=-2.0,
        provenance={
            "segmenter_sha256": shipped("segmenter-v10").sha256,
            "heap_sha256": shipped("heap-v4").sha256,
        },
        agreement=True,
    )
    scored = LearnedSegmenter(replace(config, heap_quality=str(path)), StageContext(threads=1))
    again = scored.heap_instances(obs)
    expected = load_mask_quality(str(path)).probability(np.stack([f for _, f in rows]))
    expected *= [inst.subcategory_prob for inst, _ in rows]
    assert [inst.score for inst, _ in again] == pytest.approx(expected.tolist())


def test_auto_prefers_the_model_fitted_with_the_same_looks() -> None:
    """mask-quality-heap-v4 is fitted with one look, mask-quality-heap-v4-looks with a
    second look at 2.5 and the extra decoding (0.3, 1.2, 1.0): auto picks the one fitted
    with the config's looks, and the one-look model for any other."""
    assert heap_looks(2.0, 0.0, ()) == {}
    full = heap_looks(2.0, 2.5, ((0.3, 1.2, 1.0),))
    assert full == {"heap_scale": 2.0, "heap_second_scale": 2.5, "heap_decodings": [[0.3, 1.2, 1.0]]}
    first, heap = shipped("segmenter-v10").sha256, shipped("heap-v4").sha256
    assert shipped_quality_for(first, heap, full) == "mask-quality-heap-v4-looks"
    assert shipped_quality_for(first, heap) == "mask-quality-heap-v4"
    assert shipped_quality_for(first, heap, heap_looks(2.0, 3.0, ())) == "mask-quality-heap-v4"
    mirrored = heap_looks(2.0, 0.0, (), ("lr",))
    assert mirrored == {
        "heap_scale": 2.0,
        "heap_second_scale": 0.0,
        "heap_decodings": [],
        "heap_orientations": ["lr"],
    }
    assert shipped_quality_for(first, heap, mirrored) == "mask-quality-heap-v4"
    assert load_mask_quality("mask-quality-heap-v4-looks").provenance["looks"] == full
    config = LearnedSegmentConfig(
        heap_weights="heap-v4", heap_second_scale=2.5, heap_decodings=((0.3, 1.2, 1.0),)
    )
    names = [name for name, _ in LearnedSegmenter(config, StageContext(threads=1)).model_info()]
    assert "segment.learned.heap_quality/mask-quality-heap-v4-looks" in names


def test_auto_picks_the_model_fitted_with_the_turned_looks() -> None:
    """mask-quality-heap-v5-turns is fitted on the instances of the five turned and
    mirrored looks beside the heap's own: auto picks it for that setting, the one-look
    model for heap-v5 otherwise, and its provenance records the looks."""
    every = ("lr", "ud", "rot90", "rot180", "rot270")
    first, heap = shipped("segmenter-v10").sha256, shipped("heap-v5").sha256
    turns = heap_looks(2.0, 0.0, (), every)
    assert shipped_quality_for(first, heap, turns) == "mask-quality-heap-v5-turns"
    assert shipped_quality_for(first, heap, heap_looks(2.0, 0.0, (), ("lr",))) == "mask-quality-heap-v5"
    model = load_mask_quality("mask-quality-heap-v5-turns")
    assert model.provenance["looks"] == turns
    assert "heap_orientations" in model.provenance["command"]
    config = LearnedSegmentConfig(heap_weights="heap-v5", heap_orientations=every)
    names = [name for name, _ in LearnedSegmenter(config, StageContext(threads=1)).model_info()]
    assert "segment.learned.heap_quality/mask-quality-heap-v5-turns" in names
