"""The shape-confusion table of classify.fused: counting, writing, loading, refusing."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from grasplog.errors import ModelError
from grasplog.pipeline.shape_confusion import (
    CONTEXTS,
    count_pairs,
    detection_contexts,
    load_shape_confusion,
    save_shape_confusion,
    shipped_table_for,
)
from grasplog.types import SUBCATEGORIES


def test_pairs_count_into_truth_rows_and_shape_columns_per_context() -> None:
    counts = count_pairs(
        [
            ("alone", "plain", "plain"),
            ("alone", "plain", "with_handle"),
            ("alone", "plain", "plain"),
            ("alone", "hollow", "long"),
            ("crowded", "plain", "with_handle"),
        ]
    )
    assert sorted(counts) == sorted(CONTEXTS)
    table = np.asarray(counts["alone"])
    assert table.shape == (7, 7)
    assert table.sum() == 4
    assert np.asarray(counts["crowded"]).sum() == 1
    plain, handle = SUBCATEGORIES.index("plain"), SUBCATEGORIES.index("with_handle")
    assert table[plain, plain] == 2
    assert table[plain, handle] == 1
    assert table[SUBCATEGORIES.index("hollow"), SUBCATEGORIES.index("long")] == 1


def test_a_table_round_trips_with_its_hash_and_provenance(tmp_path: Path) -> None:
    counts = count_pairs([("alone", "plain", "plain")] * 9 + [("alone", "plain", "with_handle")])
    path = tmp_path / "t.json"
    sha = save_shape_confusion(path, counts, {"segmenter": "x", "scenes": 3})
    table = load_shape_confusion(str(path))
    assert table.counts == counts
    assert table.sha256 == sha == hashlib.sha256(path.read_bytes()).hexdigest()
    assert table.provenance == {"segmenter": "x", "scenes": 3}
    assert table.objects == 10
    likelihood = table.likelihood(0.5, "alone")
    np.testing.assert_allclose(likelihood.sum(axis=1), 1.0)
    plain = SUBCATEGORIES.index("plain")
    # 9.5 of (10 + 7 × 0.5) for the right call; an unseen row is uniform
    assert likelihood[plain, plain] == pytest.approx(9.5 / 13.5)
    np.testing.assert_allclose(likelihood[SUBCATEGORIES.index("long")], 1 / 7)
    np.testing.assert_allclose(table.likelihood(0.5, "crowded"), 1 / 7)
    # the same counts give the same bytes
    assert save_shape_confusion(tmp_path / "u.json", counts, {"segmenter": "x", "scenes": 3}) == sha


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("{not json", "invalid JSON"),
        ('{"format": "something-else"}', "expected format"),
        (
            json.dumps(
                {"format": "grasplog-shape-confusion", "format_version": 2, "subcategories": ["long"]}
            ),
            "other subcategories",
        ),
        (
            json.dumps(
                {
                    "format": "grasplog-shape-confusion",
                    "format_version": 2,
                    "subcategories": list(SUBCATEGORIES),
                    "counts": {"alone": [[1, 2]], "crowded": [[1, 2]]},
                }
            ),
            "7×7 tables",
        ),
    ],
)
def test_a_broken_table_is_refused_with_how_to_refit_it(tmp_path: Path, content: str, expected: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ModelError, match=expected) as err:
        load_shape_confusion(str(path))
    assert "grasplog train fusion" in str(err.value)


def test_an_unknown_name_says_what_a_table_is() -> None:
    with pytest.raises(ModelError, match="neither a shipped table"):
        load_shape_confusion("shape-confusion-v0")


def test_the_shipped_table_was_fitted_for_the_shipped_default_weights() -> None:
    from grasplog.pipeline.config import default_config
    from grasplog.pipeline.learned.weights import shipped

    config = default_config()
    assert config.stage("classify").params.confusion == "auto"
    weights = config.stage("segment").params.weights
    name = shipped_table_for(shipped(weights).sha256)
    assert name is not None, f"no shipped table for the default weights {weights}"
    table = load_shape_confusion(name)
    assert table.provenance["segmenter"] == f"segment.learned/{weights}"
    assert table.provenance["segmenter_sha256"] == shipped(weights).sha256
    assert table.objects == table.provenance["objects"] > 1000
    assert "grasplog train fusion" in table.provenance["command"]


def test_a_mask_within_a_few_pixels_of_another_is_crowded() -> None:
    def box(x0: int, y0: int, x1: int, y1: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        mask = np.zeros((60, 100), bool)
        mask[y0:y1, x0:x1] = True
        return mask, (x0, y0, x1, y1)

    a, b, c, d = box(5, 5, 20, 20), box(22, 5, 40, 20), box(60, 30, 80, 50), box(60, 5, 80, 25)
    masks = [m for m, _ in (a, b, c, d)]
    boxes = [bb for _, bb in (a, b, c, d)]
    # a and b are 2 px apart; c and d are 5 px apart
    assert detection_contexts(masks, boxes) == ["crowded", "crowded", "alone", "alone"]
    assert detection_contexts([c[0]], [c[1]]) == ["alone"]


def test_auto_picks_the_table_fitted_with_the_same_heap_pass() -> None:
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.learned.weights import shipped
    from grasplog.pipeline.registry import get_stage

    def tables(*assignments: str) -> tuple[tuple[str, str], ...]:
        config = apply_overrides(segmenter="learned", assignments=["pipeline.threads=1", *assignments])
        seg = get_stage("segment", "learned").factory(config.stage("segment").params, config.context)
        classify = get_stage("classify", "fused").factory(config.stage("classify").params, config.context)
        classify.bind_segmenter(tuple(seg.model_info()))
        return tuple(classify.model_info())

    assert tables()[0][0] == "classify.fused/shape-confusion-v10"
    heap = 'segment.heap_weights="heap-v1"'
    assert tables(heap)[0][0] == "classify.fused/shape-confusion-heap-v1"
    assert (
        tables(heap, 'classify.confusion="shape-confusion-v10"')[0][0] == "classify.fused/shape-confusion-v10"
    )
    table = load_shape_confusion("shape-confusion-heap-v1")
    assert table.provenance["heap_sha256"] == shipped("heap-v1").sha256
    assert table.provenance["segmenter_sha256"] == shipped("segmenter-v10").sha256
    # a lookup without a heap pass never returns a table fitted with one, and back
    assert shipped_table_for(shipped("segmenter-v10").sha256) == "shape-confusion-v10"
    assert (
        shipped_table_for(shipped("segmenter-v10").sha256, shipped("heap-v1").sha256)
        == "shape-confusion-heap-v1"
    )
    for heap_name in ("heap-v2", "heap-v3", "heap-v4", "heap-v5"):
        assert (
            tables(f'segment.heap_weights="{heap_name}"')[0][0]
            == f"classify.fused/shape-confusion-{heap_name}"
        )
        assert (
            load_shape_confusion(f"shape-confusion-{heap_name}").provenance["heap_sha256"]
            == shipped(heap_name).sha256
        )
