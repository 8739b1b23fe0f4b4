"""The learned segmenter's heap pass: which regions are zoomed, what replaces what, and
the stage that runs it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from grasplog.errors import ConfigError
from grasplog.pipeline.learned.heaps import (
    HEAP_KINDS,
    LOOK_OVERLAP,
    ORIENTATIONS,
    find_heaps,
    oriented,
    pool_looks,
    replace_heaps,
    shifted,
    unoriented,
)
from grasplog.pipeline.learned.inference import RawInstance
from grasplog.pipeline.learned.model import DEFAULT_KINDS, ModelSpec, build_model
from grasplog.pipeline.learned.weights import save_checkpoint, sha256_file
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.segment_learned import HEAP_ORIENTATIONS, LearnedSegmentConfig, LearnedSegmenter
from grasplog.types import CameraCalibration, CameraIntrinsics, ColorImage, DepthImage, Observation

W, H = 320, 240
KINDS = DEFAULT_KINDS


def _inst(box: tuple[int, int, int, int], kind: str, score: float = 0.5) -> RawInstance:
    x0, y0, x1, y1 = box
    mask = np.zeros((H, W), bool)
    mask[y0:y1, x0:x1] = True
    return RawInstance(
        mask=mask,
        bbox_px=box,
        score=score,
        subcategory_index=0,
        subcategory_prob=0.9,
        kind_index=KINDS.index(kind),
        kind_prob=0.9,
    )


def test_nearby_tools_form_one_heap_and_other_objects_none() -> None:
    tools = [_inst((100, 100, 130, 110), "screw"), _inst((134, 104, 150, 120), "nut")]  # 4 px apart
    bottle = _inst((10, 10, 90, 40), "bottle")
    heaps = find_heaps([*tools, bottle], KINDS, width=W, height=H, max_side_px=128, quantum_px=16)
    assert len(heaps) == 1
    heap = heaps[0]
    assert heap.members == (0, 1)
    x0, y0, x1, y1 = heap.box
    assert (x1 - x0) % 16 == 0
    assert (y1 - y0) % 16 == 0
    assert x0 <= 92  # the crop has a margin...
    assert x1 >= 158
    assert x1 <= W  # ... and stays inside the frame
    assert x0 >= 0
    assert y0 >= 0
    assert y1 <= H
    assert heap.region.sum() == sum(int(t.mask.sum()) for t in tools)
    assert {"screw", "nut", "washer", "hex_key", "wrench"} == set(HEAP_KINDS)


def test_a_region_mostly_of_other_kinds_or_too_large_is_left_alone() -> None:
    # a big mug touching a small nut: mostly not tools by area
    mixed = [_inst((100, 100, 160, 160), "mug"), _inst((162, 120, 172, 130), "nut")]
    assert find_heaps(mixed, KINDS, width=W, height=H, max_side_px=128, quantum_px=16) == []
    wide = [_inst((10, 100, 200, 110), "wrench")]
    assert find_heaps(wide, KINDS, width=W, height=H, max_side_px=128, quantum_px=16) == []
    assert len(find_heaps(wide, KINDS, width=W, height=H, max_side_px=200, quantum_px=16)) == 1
    # at the frame's edge the crop stays inside the frame
    edge = [_inst((300, 0, 320, 12), "washer")]
    (heap,) = find_heaps(edge, KINDS, width=W, height=H, max_side_px=128, quantum_px=16)
    assert heap.box[2] == W
    assert heap.box[1] == 0
    # a lone washer is no heap when the region must cover more pixels
    assert find_heaps(edge, KINDS, width=W, height=H, max_side_px=128, quantum_px=16, min_area_px=241) == []
    assert (
        len(find_heaps(edge, KINDS, width=W, height=H, max_side_px=128, quantum_px=16, min_area_px=240)) == 1
    )


def test_a_lone_instance_needs_the_lone_minimum_and_a_group_only_the_region_minimum() -> None:
    lone = [_inst((100, 100, 150, 120), "wrench")]  # 1000 px
    pair = [_inst((100, 100, 130, 120), "wrench"), _inst((132, 100, 152, 120), "nut")]  # 600 + 400 px
    kw: dict[str, Any] = {"width": W, "height": H, "max_side_px": 128, "quantum_px": 16, "min_area_px": 500}
    assert len(find_heaps(lone, KINDS, **kw, lone_min_area_px=1000)) == 1
    assert find_heaps(lone, KINDS, **kw, lone_min_area_px=1001) == []
    (heap,) = find_heaps(pair, KINDS, **kw, lone_min_area_px=5000)  # a group of two: 1000 >= 500
    assert heap.members == (0, 1)
    # the lone minimum never lowers the region minimum
    assert find_heaps(lone, KINDS, **{**kw, "min_area_px": 1001}, lone_min_area_px=10) == []


def test_the_lone_minimum_applies_to_the_lone_kinds_only() -> None:
    """A lone wrench of 1000 px is no heap under a lone minimum of 2000; a lone "screw"
    that large is (no single screw is: a heap the first pass saw as one blob), unless the
    lone kinds include screws, as sessions recorded before segment.heap_lone_kinds did."""
    kw: dict[str, Any] = {"width": W, "height": H, "max_side_px": 128, "quantum_px": 16, "min_area_px": 500}
    wrench = [_inst((100, 100, 150, 120), "wrench")]
    blob = [_inst((100, 100, 150, 120), "screw")]
    assert find_heaps(wrench, KINDS, **kw, lone_min_area_px=2000, lone_kinds=("wrench",)) == []
    assert len(find_heaps(blob, KINDS, **kw, lone_min_area_px=2000, lone_kinds=("wrench",))) == 1
    assert find_heaps(blob, KINDS, **kw, lone_min_area_px=2000) == []  # None: every kind
    assert LearnedSegmentConfig().heap_lone_kinds == ("wrench",)
    from grasplog.pipeline.stages.segment_learned import HEAP_KIND_NAMES

    assert set(HEAP_KIND_NAMES) == set(HEAP_KINDS)
    with pytest.raises(ConfigError, match=r"heap_lone_kinds must name heap kinds .*got knife"):
        LearnedSegmentConfig(heap_lone_kinds=("wrench", "knife")).validate()


def test_heap_area_minimums_must_not_be_negative() -> None:
    with pytest.raises(ConfigError, match="heap_lone_min_px"):
        LearnedSegmentConfig(heap_lone_min_px=-1).validate()
    with pytest.raises(ConfigError, match="heap_min_px"):
        LearnedSegmentConfig(heap_min_px=-5).validate()


def test_heap_instances_replace_the_members_and_neighbours_cut_by_the_crop_are_dropped() -> None:
    first = [_inst((100, 100, 140, 110), "wrench", 0.4), _inst((10, 10, 90, 40), "bottle", 0.9)]
    (heap,) = find_heaps(first, KINDS, width=W, height=H, max_side_px=128, quantum_px=16)
    x0, y0, x1, y1 = heap.box
    crop_w, crop_h = x1 - x0, y1 - y0

    def crop_inst(box: tuple[int, int, int, int], score: float) -> RawInstance:
        mask = np.zeros((crop_h, crop_w), bool)
        mask[box[1] : box[3], box[0] : box[2]] = True
        return RawInstance(mask, box, score, 0, 0.9, KINDS.index("screw"), 0.9)

    inside = [
        crop_inst((100 - x0, 100 - y0, 118 - x0, 110 - y0), 0.6),
        crop_inst((120 - x0, 100 - y0, 140 - x0, 110 - y0), 0.3),
    ]
    outside = crop_inst((0, 0, 4, 4), 0.95)  # a corner of the crop, far from the heap
    zoomed = shifted([*inside, outside], heap.box, W, H)
    assert zoomed[0].bbox_px == (100, 100, 118, 110)
    assert zoomed[0].mask[100:110, 100:118].all()
    assert int(zoomed[0].mask.sum()) == 180
    out = replace_heaps(first, [heap], [zoomed])
    assert [i.score for i in out] == [0.9, 0.6, 0.3]  # the bottle, the two heap instances
    assert all(i is not first[0] for i in out)
    # a heap pass that finds no more instances than the first pass leaves the region to it
    kept = replace_heaps(first, [heap], [zoomed[:1] + zoomed[2:]])
    assert kept == sorted(first, key=lambda i: -i.score)
    # with min_score only the confident ones count: one (0.6) is not more than one member
    assert replace_heaps(first, [heap], [zoomed], min_score=0.5) == sorted(first, key=lambda i: -i.score)
    # both count at 0.3, and then both replace it, the less confident one too
    assert [i.score for i in replace_heaps(first, [heap], [zoomed], min_score=0.3)] == [0.9, 0.6, 0.3]


def test_heap_replace_score_must_be_a_probability_below_one() -> None:
    with pytest.raises(ConfigError, match="heap_replace_score"):
        LearnedSegmentConfig(heap_replace_score=1.0).validate()


def test_two_looks_pool_the_best_scoring_and_drop_what_lies_in_them() -> None:
    pair = _inst((10, 10, 50, 20), "screw", 0.5)  # one look: two screws merged
    left, right = _inst((10, 10, 29, 20), "screw", 0.7), _inst((31, 10, 50, 20), "screw", 0.6)
    apart = _inst((100, 100, 110, 110), "nut", 0.2)
    again = _inst((100, 100, 111, 111), "nut", 0.2)  # the other look's nut, a tie
    pooled = pool_looks([[(pair, "a"), (apart, "a")], [(left, "b"), (right, "b"), (again, "b")]])
    # the two screws outscore the pair they lie in; of the two nuts the first look's stays
    assert [(inst.bbox_px, tag) for inst, tag in pooled] == [
        (left.bbox_px, "b"),
        (right.bbox_px, "b"),
        (apart.bbox_px, "a"),
    ]
    # the merged pair scoring higher wins over both halves instead
    better = replace(pair, score=0.9)
    assert [inst for inst, _ in pool_looks([[(better, 0)], [(left, 1), (right, 1)]])] == [better]
    # a small overlap (a tool crossing another) keeps both
    cross = _inst((26, 0, 34, 30), "hex_key", 0.65)
    assert len(pool_looks([[(left, 0), (cross, 0)]])) == 2
    assert pool_looks([]) == []


def _weights(tmp_path: Path, name: str, spec: ModelSpec, seed: int, *, everything: bool = False) -> Path:
    """Freshly initialised weights; ``everything``: foreground and core everywhere (the
    frame decodes as objects whatever it shows)."""
    torch.manual_seed(seed)
    path = tmp_path / f"{name}.pt"
    state = build_model(spec).state_dict()
    if everything:
        state["head.bias"][0] = 6.0  # foreground
        state["head.bias"][4] = 6.0  # core
    save_checkpoint(path, spec=spec, state_dict=state, meta={"note": "test"})
    return path


SMALL = ModelSpec(input_width=64, widths=(4, 8, 8, 8, 8), decoder_channels=8, head_channels=8)


def _observation() -> Observation:
    rng = np.random.default_rng(4)
    intr = CameraIntrinsics(width=W, height=H, fx=250.0, fy=250.0, cx=159.5, cy=119.5)
    return Observation(
        color=ColorImage(stamp_ns=5, pixels=rng.integers(0, 256, (H, W, 3), dtype=np.uint8)),
        depth=DepthImage(stamp_ns=5, raw=rng.integers(500, 700, (H, W)).astype(np.uint16)),
        calibration=CameraCalibration(color=intr, depth=intr),
    )


def test_the_stage_names_both_networks_and_runs_deterministically(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # networks that know tools only: whatever they find is a heap to zoom
    tools_only = replace(SMALL, kinds=HEAP_KINDS)
    first = _weights(tmp_path, "first", tools_only, 0, everything=True)
    heap = _weights(tmp_path, "heap", replace(tools_only, embed_channels=4), 1, everything=True)
    from grasplog.pipeline.learned import heaps as heaps_module

    found: list[int] = []
    real_find = heaps_module.find_heaps

    def counting_find(*args: Any, **kwargs: Any) -> list[Any]:
        result = real_find(*args, **kwargs)
        found.append(len(result))
        return result

    monkeypatch.setattr(heaps_module, "find_heaps", counting_find)
    config = LearnedSegmentConfig(
        weights=str(first),
        heap_weights=str(heap),
        heap_min_px=0,
        heap_max_px=400,
        score_threshold=0.0,
        min_area_px=1,
        min_height_mm=0.0,
        min_depth_support=0.0,
    )
    seg = LearnedSegmenter(config, StageContext(threads=1))
    assert seg.model_info() == (
        ("segment.learned/first", sha256_file(first)),
        ("segment.learned.heap/heap", sha256_file(heap)),
    )
    obs = _observation()
    a, b = seg.segment(obs), seg.segment(obs)
    assert len(a) == len(b)
    for da, db in zip(a, b, strict=True):
        assert np.array_equal(da.mask, db.mask)
        assert da.score == db.score
    assert found
    assert all(n > 0 for n in found)  # the heap pass ran on every frame
    # a scale whose crops do not zoom to multiples of 32 by themselves still runs
    odd = LearnedSegmenter(replace(config, heap_scale=2.4), StageContext(threads=1))
    assert all(d.mask.shape == (H, W) for d in odd.segment(obs))
    # and so does a second look at another scale, as deterministically
    two = LearnedSegmenter(replace(config, heap_second_scale=2.4), StageContext(threads=1))
    first_look, second_look = two.segment(obs), two.segment(obs)
    assert [d.score for d in first_look] == [d.score for d in second_look]
    assert all(np.array_equal(a.mask, b.mask) for a, b in zip(first_look, second_look, strict=True))
    with pytest.raises(ConfigError, match="heap_second_scale"):
        replace(config, heap_second_scale=0.2).validate()


def test_the_heap_pass_decodes_with_its_own_keys_or_the_first_pass_s(tmp_path: Path) -> None:
    first = _weights(tmp_path, "first", SMALL, 0)
    heap = _weights(tmp_path, "heap", replace(SMALL, embed_channels=4), 1)
    base = LearnedSegmentConfig(
        weights=str(first), heap_weights=str(heap), core_threshold=0.3, min_seed_px=3, vote_merge_px=15.0
    )
    # by default (-1) the first pass's
    same = LearnedSegmenter(base, StageContext(threads=1))._heap
    assert same is not None
    assert (same.params.core_threshold, same.params.min_seed_px, same.params.vote_merge_px) == (0.3, 3, 15.0)
    assert same.params.embed_merge_gap_px == 0.0
    tuned = replace(base, heap_core_threshold=0.5, heap_min_seed_px=4, heap_vote_merge_px=0.0)
    own = LearnedSegmenter(tuned, StageContext(threads=1))._heap
    assert own is not None
    assert (own.params.core_threshold, own.params.min_seed_px, own.params.vote_merge_px) == (0.5, 4, 0.0)
    for bad, key in (
        ({"heap_core_threshold": 1.0}, "heap_core_threshold"),
        ({"heap_min_seed_px": 0}, "heap_min_seed_px"),
        ({"heap_vote_merge_px": -2.0}, "heap_vote_merge_px"),
        ({"heap_embed_merge_gap_px": -1.0}, "heap_embed_merge_gap_px"),
    ):
        with pytest.raises(ConfigError, match=key):
            replace(base, **bad).validate()  # type: ignore[arg-type]


def test_heap_weights_must_fit_the_first_pass(tmp_path: Path) -> None:
    first = _weights(tmp_path, "first", SMALL, 0)
    no_embed = _weights(tmp_path, "plain", SMALL, 1)
    with pytest.raises(ConfigError, match="no embedding branch"):
        LearnedSegmenter(
            LearnedSegmentConfig(weights=str(first), heap_weights=str(no_embed)), StageContext(threads=1)
        )
    # without the embedding steps the same weights are accepted
    LearnedSegmenter(
        LearnedSegmentConfig(
            weights=str(first), heap_weights=str(no_embed), heap_embed_split=0.0, heap_embed_merge=0.0
        ),
        StageContext(threads=1),
    )
    other = _weights(tmp_path, "other", replace(SMALL, kinds=("a", "b"), embed_channels=2), 2)
    with pytest.raises(ConfigError, match="other classes"):
        LearnedSegmenter(
            LearnedSegmentConfig(weights=str(first), heap_weights=str(other)), StageContext(threads=1)
        )
    with pytest.raises(ConfigError, match="heap_scale"):
        LearnedSegmentConfig(heap_scale=8.0).validate()


def _matched(config: LearnedSegmentConfig, seeds: range) -> tuple[int, int]:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.replay.metrics import mask_iou_matrix, match_frame

    seg = LearnedSegmenter(config, StageContext(threads=1))
    found = total = 0
    for seed in seeds:
        scene = make_scene(seed=seed, preset="tools")
        dets = seg.segment(scene.observation)
        iou = mask_iou_matrix([d.mask for d in dets], [t.mask for t in scene.truth])
        match = match_frame(iou, [d.score for d in dets], threshold=0.5)
        found += sum(1 for v in match.truth_iou if v > 0)
        total += len(scene.truth)
    return found, total


@pytest.mark.parametrize(
    ("weights", "second_scale", "more"),
    [
        ("heap-v1", 0.0, 8),
        ("heap-v2", 0.0, 10),
        ("heap-v3", 0.0, 11),
        ("heap-v4", 0.0, 14),
        ("heap-v4", 2.5, 14),
        ("heap-v5", 0.0, 14),
    ],
)
def test_the_shipped_heap_weights_find_more_tools_of_a_heap(
    weights: str, second_scale: float, more: int
) -> None:
    """The heap pass on three heaps of same-colour tools: the first pass (segmenter-v10)
    matches 6 of their 27 tools one to one at mask IoU >= 0.5, with heap-v1 16, with
    heap-v2 18, with heap-v3 19, with heap-v4 22 (scored by mask-quality-heap-v4, as
    auto picks it, or not), with heap-v4 and a second look at 2.5 21, with heap-v5 22."""
    from grasplog.datasets.training import EVAL_SEED_BASE

    seeds = range(EVAL_SEED_BASE, EVAL_SEED_BASE + 3)
    first, total = _matched(LearnedSegmentConfig(), seeds)
    heap, _ = _matched(LearnedSegmentConfig(heap_weights=weights, heap_second_scale=second_scale), seeds)
    assert total == 27
    assert heap >= first + more


def test_shiny_tools_with_little_valid_depth_are_kept() -> None:
    """bench-v1 scene 1043 (tools): three of its nuts and screws, found by the heap pass,
    have valid depth on 10-20 % of their masks (shiny metal loses depth). The old
    depth-support minimum of 0.2 dropped them; the default (0.05) keeps them, and still
    drops the real captures' colour-only background (tests/pipeline/test_single.py)."""
    from grasplog.datasets.presets import scene_spec
    from grasplog.datasets.synthetic import render_scene
    from grasplog.pipeline.frame_cache import color_depth_m
    from grasplog.replay.metrics import mask_iou_matrix, match_frame

    scene = render_scene(scene_spec("bench-v1", seed=1043))
    has_depth = color_depth_m(scene.observation) > 0
    found = {}
    for support in (0.2, LearnedSegmentConfig().min_depth_support):
        seg = LearnedSegmenter(
            LearnedSegmentConfig(heap_weights="heap-v4", min_depth_support=support), StageContext(threads=1)
        )
        dets = seg.segment(scene.observation)
        iou = mask_iou_matrix([d.mask for d in dets], [t.mask for t in scene.truth])
        match = match_frame(iou, [d.score for d in dets], threshold=0.5)
        found[support] = {j: dets.detections[i] for i, j in enumerate(match.pred_to_truth) if j >= 0}
    default = LearnedSegmentConfig().min_depth_support
    assert default < 0.2
    extra = set(found[default]) - set(found[0.2])
    assert len(extra) >= 2
    for j in extra:
        share = float(has_depth[found[default][j].mask].mean())
        assert default <= share < 0.2
        assert scene.truth[j].kind in HEAP_KINDS


def test_extra_decodings_are_pooled_with_the_look_s_own(tmp_path: Path) -> None:
    """segment.heap_decodings: each extra (core threshold, embed split, embed merge) decodes
    the same network output again. An extra decoding equal to the heap pass's own adds
    nothing (its instances are the same and pooled away; heap_instances, what the models
    are fitted on, holds each twice); another one cuts the heaps of a tools scene
    differently, and the heap pass's instances that stay never overlap by more than the
    pooling allows."""
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE

    obs = make_scene(seed=EVAL_SEED_BASE, preset="tools").observation
    base = LearnedSegmentConfig(heap_weights="heap-v4", score_threshold=0.0)
    plain_seg = LearnedSegmenter(base, StageContext(threads=1))
    plain = {(d.bbox_px, d.score) for d in plain_seg.segment(obs)}
    candidates = [(inst.bbox_px, inst.score) for inst, _ in plain_seg.heap_instances(obs)]
    own = (base.core_threshold, base.heap_embed_split, base.heap_embed_merge)
    same = LearnedSegmenter(replace(base, heap_decodings=(own,)), StageContext(threads=1))
    assert {(d.bbox_px, d.score) for d in same.segment(obs)} <= plain
    assert sorted((i.bbox_px, i.score) for i, _ in same.heap_instances(obs)) == sorted(candidates * 2)
    other = LearnedSegmenter(replace(base, heap_decodings=((0.3, 1.2, 1.0),)), StageContext(threads=1))
    dets = list(other.segment(obs))
    assert {(d.bbox_px, d.score) for d in dets} != plain
    heap_boxes = {inst.bbox_px for inst, _ in other.heap_instances(obs)}
    pooled = [d for d in dets if d.bbox_px in heap_boxes]
    assert len(pooled) >= 5
    for k, a in enumerate(pooled):
        for b in pooled[k + 1 :]:
            inter = int((a.mask & b.mask).sum())
            assert inter <= LOOK_OVERLAP * min(int(a.mask.sum()), int(b.mask.sum()))
    with pytest.raises(ConfigError, match=r"heap_decodings\[1\] must be"):
        replace(base, heap_decodings=(own, (1.0, 1.2, 1.0))).validate()
    first = _weights(tmp_path, "first", SMALL, 0)
    no_embed = _weights(tmp_path, "plain", SMALL, 1)
    no_steps = {"heap_embed_split": 0.0, "heap_embed_merge": 0.0}
    with pytest.raises(ConfigError, match=r"embed_split and embed_merge of segment\.heap_decodings"):
        LearnedSegmenter(
            LearnedSegmentConfig(
                weights=str(first), heap_weights=str(no_embed), heap_decodings=((0.4, 1.2, 0.0),), **no_steps
            ),
            StageContext(threads=1),
        )


def _box_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_instances_of_a_turned_crop_turn_back_onto_the_crop(orientation: str) -> None:
    """What a look decodes on the mirrored or turned crop, turned back, covers the same
    pixels as on the crop itself, boxes and all."""
    image = np.arange(H * W * 3, dtype=np.int32).reshape(H, W, 3)
    seen = oriented(image, orientation)
    assert seen.flags.c_contiguous
    assert seen.shape == ((W, H, 3) if orientation in ("rot90", "rot270", "tr", "atr") else image.shape)
    # the four corners go where the orientation takes them (rot90: anticlockwise)
    corners = {
        "lr": (image[0, -1], image[-1, -1]),
        "ud": (image[-1, 0], image[0, 0]),
        "rot90": (image[0, -1], image[0, 0]),
        "rot180": (image[-1, -1], image[0, -1]),
        "rot270": (image[-1, 0], image[-1, -1]),
        "tr": (image[0, 0], image[0, -1]),
        "atr": (image[-1, -1], image[-1, 0]),
    }[orientation]
    assert np.array_equal(seen[0, 0], corners[0])
    assert np.array_equal(seen[-1, 0], corners[1])
    inst = _inst((10, 30, 50, 45), "hex_key")
    foot = replace(inst, mask=inst.mask & (np.arange(W)[None, :] < 20 + np.arange(H)[:, None] // 2))
    on_seen = replace(
        foot, mask=oriented(foot.mask, orientation), bbox_px=_box_of(oriented(foot.mask, orientation))
    )
    (back,) = unoriented([on_seen], orientation, W, H)
    assert np.array_equal(back.mask, foot.mask)
    assert back.bbox_px == _box_of(foot.mask)
    assert (back.score, back.kind_index) == (foot.score, foot.kind_index)
    with pytest.raises(ValueError, match="orientation must be one of lr, ud, rot90, rot180, rot270, tr, atr"):
        oriented(image, "x")


def test_heap_orientations_must_be_distinct_known_ones() -> None:
    for bad in (("x",), ("lr", "lr")):
        with pytest.raises(
            ConfigError, match=r"segment\.heap_orientations must be distinct orientations of lr, ud, rot90"
        ):
            LearnedSegmentConfig(heap_orientations=bad).validate()
    LearnedSegmentConfig(heap_orientations=ORIENTATIONS).validate()
    assert HEAP_ORIENTATIONS == ORIENTATIONS


@pytest.mark.parametrize("orientation", ["lr", "rot90"])
def test_a_turned_look_adds_the_same_tools_cut_again(orientation: str) -> None:
    """segment.heap_orientations: a look at the mirrored or turned crop adds its instances,
    turned back, to the heap's hypotheses: they lie on the scene's tools as well as the
    first look's do (a mask left mirrored, or off by a few pixels, would not: the
    mirrored look's, shifted 7 px, fall from 0.44 to 0.16), with boxes that fit their
    masks; the stage stays deterministic."""
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE

    scene = make_scene(seed=EVAL_SEED_BASE, preset="tools")
    obs = scene.observation

    def truth_iou(mask: np.ndarray) -> float:
        return max(float((mask & t.mask).sum() / (mask | t.mask).sum()) for t in scene.truth)

    base = LearnedSegmentConfig(heap_weights="heap-v4", score_threshold=0.0)
    plain = [inst for inst, _ in LearnedSegmenter(base, StageContext(threads=1)).heap_instances(obs)]
    seg = LearnedSegmenter(replace(base, heap_orientations=(orientation,)), StageContext(threads=1))
    plain_keys = {(inst.bbox_px, inst.score) for inst in plain}
    added = [inst for inst, _ in seg.heap_instances(obs) if (inst.bbox_px, inst.score) not in plain_keys]
    assert len(added) >= 5
    assert all(inst.bbox_px == _box_of(inst.mask) for inst in added)
    on_tools = float(np.median([truth_iou(inst.mask) for inst in added]))
    assert on_tools >= max(0.3, 0.8 * float(np.median([truth_iou(inst.mask) for inst in plain])))
    again = LearnedSegmenter(replace(base, heap_orientations=(orientation,)), StageContext(threads=1))
    first, second = seg.segment(obs), again.segment(obs)
    assert [(d.bbox_px, d.score) for d in first] == [(d.bbox_px, d.score) for d in second]
