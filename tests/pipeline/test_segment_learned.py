"""The learned segmenter: decoding, weights files, the stage, the shipped weights, lazy torch."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.learned.inference import DecodeParams, decode_outputs, prepare_input
from grasplog.pipeline.learned.model import ModelSpec, build_model, fuse_for_inference, split_outputs
from grasplog.pipeline.learned.targets import (
    BALANCE_MAX,
    BOUNDARY_WEIGHT,
    CONTACT_WEIGHT,
    contact_band,
    encode_targets,
    ideal_output,
    segmenter_loss,
    stack_targets,
)
from grasplog.pipeline.learned.weights import (
    SHIPPED_WEIGHTS,
    load_checkpoint,
    save_checkpoint,
    sha256_file,
    shipped_path,
)
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig, LearnedSegmenter
from grasplog.pipeline.table import table_heights_m
from grasplog.types import CameraCalibration, CameraIntrinsics, ColorImage, DepthImage, Observation

SMALL = ModelSpec(input_width=64, widths=(4, 8, 8, 8, 8), decoder_channels=8, head_channels=8, head="centers")


def _logits_from_targets(
    spec: ModelSpec, ids: np.ndarray, classes: dict[int, tuple[int, int]], *, contact_core: bool = False
) -> torch.Tensor:
    """A perfect network output for an instance image (what training aims at)."""
    return ideal_output(spec, encode_targets(spec, ids, classes, contact_core=contact_core))


@pytest.mark.parametrize(
    ("head", "grouping"), [("centers", "centers"), ("core", "centers"), ("core", "core")]
)
def test_decoding_inverts_the_targets_of_touching_objects(head: str, grouping: str) -> None:
    spec = replace(SMALL, head=head)
    ids = np.zeros((30, 40), np.uint8)
    ids[5:15, 4:20] = 1  # a bar
    ids[5:25, 20:30] = 2  # touching it on the right
    ids[20:28, 2:10] = 3
    classes = {1: (0, 0), 2: (3, 7), 3: (2, 4)}
    raw = _logits_from_targets(spec, ids, classes)
    params = DecodeParams(min_area_px=10, grouping=grouping)  # type: ignore[arg-type]
    found = decode_outputs(spec, raw, frame_width=80, frame_height=60, params=params)
    assert len(found) == 3
    full = np.kron(ids, np.ones((2, 2), np.uint8))
    by_sub = {inst.subcategory_index: inst for inst in found}
    assert set(by_sub) == {0, 3, 2}
    for k, (sub, kind) in classes.items():
        inst = by_sub[sub]
        truth = full == k
        iou = (inst.mask & truth).sum() / (inst.mask | truth).sum()
        assert iou > 0.9
        assert inst.kind_index == kind
        assert inst.score > 0.9
    assert by_sub[0].bbox_px == (8, 10, 40, 30)


def test_core_target_peaks_inside_each_object_and_dips_where_they_touch() -> None:
    spec = replace(SMALL, head="core")
    ids = np.zeros((30, 40), np.uint8)
    ids[5:15, 4:20] = 1
    ids[5:15, 20:36] = 2  # same size, touching along x = 20
    t = encode_targets(spec, ids, {1: (0, 0), 2: (0, 0)})
    assert t.core[10, 12] == pytest.approx(1.0, abs=0.1)
    assert t.core[10, 28] == pytest.approx(1.0, abs=0.1)
    assert t.core[10, 19] < 0.25  # the seam between them
    assert t.core[10, 20] < 0.25
    assert np.all(t.core[ids == 0] == 0)


def _thin_bars() -> np.ndarray:
    """A hex key (2 px wide) touching a screw end to end, and a nut ring touching the screw."""
    ids = np.zeros((30, 48), np.uint8)
    ids[10:12, 4:20] = 1
    ids[10:12, 20:36] = 2
    ids[8:14, 36:42] = 3
    ids[10:12, 38:40] = 0  # the nut's hole: its ring is 2 px wide
    return ids


def test_contact_core_gives_touching_thin_objects_a_seed_each() -> None:
    spec = replace(SMALL, head="core")
    ids = _thin_bars()
    classes = {1: (0, 2), 2: (0, 13), 3: (1, 5)}
    params = DecodeParams(min_area_px=10, grouping="core", core_threshold=0.5)
    # the plain core target is ~1 all over objects this thin: the three decode as one
    plain = decode_outputs(
        spec, _logits_from_targets(spec, ids, classes), frame_width=96, frame_height=60, params=params
    )
    assert len(plain) == 1
    raw = _logits_from_targets(spec, ids, classes, contact_core=True)
    found = decode_outputs(spec, raw, frame_width=96, frame_height=60, params=params)
    assert len(found) == 3
    full = np.kron(ids, np.ones((2, 2), np.uint8))
    for inst in found:
        k = int(np.bincount(full[inst.mask]).argmax())
        truth = full == k
        assert (inst.mask & truth).sum() / (inst.mask | truth).sum() > 0.8


def test_split_kinds_keeps_touching_thin_objects_of_different_kinds_apart() -> None:
    spec = replace(SMALL, head="core")
    ids = _thin_bars()
    ids[ids == 3] = 0  # the hex key (kind 2) and the screw (kind 13) only
    classes = {1: (0, 2), 2: (0, 13)}
    raw = _logits_from_targets(spec, ids, classes)
    params = DecodeParams(min_area_px=10, grouping="core", core_threshold=0.5)
    assert len(decode_outputs(spec, raw, frame_width=96, frame_height=60, params=params)) == 1
    split = replace(params, split_kinds=0.5)
    found = decode_outputs(spec, raw, frame_width=96, frame_height=60, params=split)
    assert sorted(inst.kind_index for inst in found) == [2, 13]
    # one kind on both: nothing to tell them apart
    same = _logits_from_targets(spec, ids, {1: (0, 2), 2: (0, 2)})
    assert len(decode_outputs(spec, same, frame_width=96, frame_height=60, params=split)) == 1


def test_contact_band_lies_on_the_occluded_side() -> None:
    ids = _thin_bars()
    band = contact_band(ids)  # no depth: the larger id's side
    assert set(np.unique(ids[band])) == {2, 3}
    assert band[10:12, 20].all()
    assert not band[10:12, 19].any()
    depth = np.full(ids.shape, 500, np.uint16)
    depth[ids == 1] = 520  # the hex key lies below the screw
    depth[ids == 3] = 0  # the nut has no depth: the fallback decides its contact
    band = contact_band(ids, depth)
    assert band[10:12, 19].all()
    assert not band[10:12, 20].any()
    assert band[10:12, 36].all()
    assert not band[10:12, 35].any()
    assert not band[ids == 0].any()
    assert not contact_band(np.where(ids == 1, 1, 0).astype(np.uint8)).any()  # alone: no contact


def test_contact_band_weighs_more_in_the_balanced_loss() -> None:
    spec = replace(SMALL, head="core")
    ids = _thin_bars()
    classes = {1: (0, 2), 2: (0, 13), 3: (1, 5)}
    plain = encode_targets(spec, ids, classes)
    t = encode_targets(spec, ids, classes, contact_core=True)
    band = contact_band(ids)
    assert np.allclose(t.weight[band], plain.weight[band] * CONTACT_WEIGHT)
    assert np.array_equal(t.weight[~band], plain.weight[~band])
    assert np.all(t.core[band] == 0)
    assert np.array_equal(t.core[~band], plain.core[~band])


def test_core_grouping_needs_a_core_head() -> None:
    raw = torch.zeros((1, SMALL.out_channels, 30, 40))
    with pytest.raises(ModelError, match="core head"):
        decode_outputs(SMALL, raw, frame_width=80, frame_height=60, params=DecodeParams(grouping="core"))


def test_weights_without_a_head_field_load_as_the_centres_head() -> None:
    data = SMALL.to_dict()
    del data["head"]
    assert ModelSpec.from_dict(data).head == "centers"
    with pytest.raises(ModelError, match="head"):
        replace(SMALL, head="nope")


def test_decoding_an_empty_frame_gives_nothing() -> None:
    raw = _logits_from_targets(SMALL, np.zeros((30, 40), np.uint8), {})
    assert decode_outputs(SMALL, raw, frame_width=80, frame_height=60, params=DecodeParams()) == []


def test_prepare_input_channels() -> None:
    rgb = np.full((48, 64, 3), 255, np.uint8)
    depth = np.full((48, 64), 0.6, np.float32)
    depth[10:20, 10:20] = 0.5
    depth[0, :] = 0.0
    x = prepare_input(SMALL, rgb, depth)
    assert x.shape == (5, 48, 64)
    assert np.allclose(x[:3], 0.5)
    assert x[3, 15, 15] == pytest.approx(1.0)  # 10 cm above the table
    assert x[3, 30, 30] == 0.0
    assert x[4, 0].sum() == 0
    assert x[4, 30, 30] == 1.0
    assert np.all(prepare_input(SMALL, rgb, None)[3:] == 0)


def _small_weights(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    path = tmp_path / "small.pt"
    save_checkpoint(path, spec=SMALL, state_dict=build_model(SMALL).state_dict(), meta={"note": "test"})
    return path


def _observation(width: int = 128, height: int = 96) -> Observation:
    rng = np.random.default_rng(3)
    intr = CameraIntrinsics(width=width, height=height, fx=100.0, fy=100.0, cx=63.5, cy=47.5)
    return Observation(
        color=ColorImage(stamp_ns=11, pixels=rng.integers(0, 256, (height, width, 3), dtype=np.uint8)),
        depth=DepthImage(stamp_ns=11, raw=rng.integers(500, 700, (height, width)).astype(np.uint16)),
        calibration=CameraCalibration(color=intr, depth=intr),
    )


def test_weights_round_trip_and_hash_check(tmp_path: Path) -> None:
    path = _small_weights(tmp_path)
    ck = load_checkpoint(path, expected_sha256=sha256_file(path))
    assert ck.spec == SMALL
    assert ck.meta == {"note": "test"}
    with pytest.raises(ModelError, match="sha256"):
        load_checkpoint(path, expected_sha256="0" * 64)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ModelError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="format tag"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(ModelError, match="do not exist"):
        load_checkpoint(tmp_path / "none.pt")


def test_stage_runs_deterministically_and_reports_its_model(tmp_path: Path) -> None:
    path = _small_weights(tmp_path)
    config = LearnedSegmentConfig(weights=str(path), score_threshold=0.0, center_threshold=0.0, min_area_px=1)
    seg = LearnedSegmenter(config, StageContext(threads=1))
    obs = _observation()
    a = seg.segment(obs)
    b = seg.segment(obs)
    assert (a.width, a.height, a.stamp_ns) == (128, 96, 11)
    assert len(a) == len(b)
    for da, db in zip(a, b, strict=True):
        assert np.array_equal(da.mask, db.mask)
        assert da.score == db.score
        assert da.mask.shape == (96, 128)
    assert [d.instance_id for d in a] == list(range(1, len(a) + 1))
    assert seg.model_info() == (("segment.learned/small", sha256_file(path)),)
    assert torch.get_num_threads() == 1
    assert torch.are_deterministic_algorithms_enabled()


def test_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="score_threshold"):
        apply_overrides(segmenter="learned", assignments=["segment.score_threshold=1.5"])
    with pytest.raises(ConfigError, match=r"min_height_mm must be in \[0, 100\) mm"):
        apply_overrides(segmenter="learned", assignments=["segment.min_height_mm=-1"])
    with pytest.raises(ModelError, match="neither shipped"):
        LearnedSegmenter(LearnedSegmentConfig(weights="no-such-model"), StageContext())
    other = replace(SMALL, widths=(4, 8, 8, 8, 16))
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "bad.pt", spec=SMALL, state_dict=build_model(other).state_dict(), meta={})
    with pytest.raises(ModelError, match="do not fit"):
        LearnedSegmenter(LearnedSegmentConfig(weights=str(tmp_path / "bad.pt")), StageContext())


def test_shipped_weights_match_their_recorded_hash() -> None:
    assert SHIPPED_WEIGHTS, "grasplog/models/models.json lists no shipped weights"
    registry = json.loads((Path(__file__).parents[2] / "grasplog/models/models.json").read_text())
    assert [m["name"] for m in registry["models"]] == [w.name for w in SHIPPED_WEIGHTS]
    for entry in SHIPPED_WEIGHTS:
        path = shipped_path(entry.name)
        assert sha256_file(path) == entry.sha256
        assert path.stat().st_size < 8 * 1024 * 1024
        assert entry.command.startswith("grasplog train segmenter")


def _run_python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_torch_is_not_imported_until_a_learned_stage_is_built() -> None:
    out = _run_python(
        "import sys, grasplog\n"
        "from grasplog.pipeline.config import apply_overrides, default_config\n"
        "from grasplog.pipeline.registry import implementations\n"
        "implementations('segment'); default_config()\n"
        "c = apply_overrides(segmenter='learned'); c.to_toml()\n"
        "apply_overrides(segmenter='torchscript:/tmp/x.pt')\n"
        "print('torch' in sys.modules, c.stage('segment').impl)\n"
    )
    assert out == "False learned"


def test_building_a_classical_pipeline_does_not_import_torch() -> None:
    out = _run_python(
        "import sys\n"
        "from grasplog.pipeline import Pipeline\n"
        "from grasplog.pipeline.config import apply_overrides\n"
        "Pipeline(apply_overrides(segmenter='classical'))\n"
        "print('torch' in sys.modules)\n"
    )
    assert out == "False"


def test_the_default_pipeline_segments_with_the_shipped_learned_model() -> None:
    from grasplog.pipeline import default_config

    config = default_config()
    assert config.stage("segment").impl == "learned"
    assert config.stage("classify").impl == "fused"
    assert config.stage("segment").params.weights == "segmenter-v10"


@pytest.mark.slow
def test_shipped_segmenter_finds_every_isolated_object() -> None:
    """Issue 5: the learned segmenter finds every isolated object of a handful of scenes.

    segmenter-v10 (the default weights), segmenter-v12, segmenter-v11, segmenter-v8 and segmenter-v7 find all 14 objects of these
    scenes at mask IoU >= 0.5; segmenter-v6 found 12 (it missed a ruler, IoU 0.39, and a screw, 0.40),
    segmenter-v3 11, segmenter-v2 4.
    """
    from grasplog.datasets.synthetic import make_scene
    from grasplog.datasets.training import EVAL_SEED_BASE
    from grasplog.replay.metrics import mask_iou_matrix

    found_at_least = 14
    seg = LearnedSegmenter(LearnedSegmentConfig(), StageContext(threads=1))
    found, total = 0, 0
    for seed in range(EVAL_SEED_BASE, EVAL_SEED_BASE + 6):
        scene = make_scene(seed=seed, preset="isolated")
        dets = seg.segment(scene.observation)
        assert all(d.mask.any() and d.mask.shape == scene.truth[0].mask.shape for d in dets)
        iou = mask_iou_matrix([d.mask for d in dets], [t.mask for t in scene.truth])
        best = iou.max(axis=0) if len(dets) else np.zeros(len(scene.truth))
        found += int((best >= 0.5).sum())
        total += len(scene.truth)
    assert total == 14
    assert found >= found_at_least


def _big_and_small_objects() -> tuple[ModelSpec, np.ndarray, dict[int, tuple[int, int]]]:
    """A 40×40 px square (weight 1 inside) and a 5×5 px one (sqrt(1024 / 25) = 6.4, capped at BALANCE_MAX)."""
    ids = np.zeros((60, 80), np.uint8)
    ids[5:45, 5:45] = 1
    ids[50:55, 60:65] = 2
    return replace(SMALL, head="core"), ids, {1: (0, 0), 2: (1, 1)}


def test_instance_weights_favour_small_objects_and_boundaries() -> None:
    spec, ids, classes = _big_and_small_objects()
    t = encode_targets(spec, ids, classes)
    assert t.weight[25, 25] == pytest.approx(1.0)
    assert t.weight[52, 62] == pytest.approx(BALANCE_MAX)
    assert t.weight[30, 60] == pytest.approx(1.0)  # plain table
    assert t.weight[5, 25] == pytest.approx(BOUNDARY_WEIGHT)  # the big square's edge, inside
    assert t.weight[4, 25] == pytest.approx(BOUNDARY_WEIGHT)  # ... and just outside
    assert t.weight[50, 60] == pytest.approx(BALANCE_MAX * BOUNDARY_WEIGHT)


def test_balanced_loss_weighs_a_missed_small_object_more() -> None:
    spec, ids, classes = _big_and_small_objects()
    batch = stack_targets([encode_targets(spec, ids, classes)])
    perfect = _logits_from_targets(spec, ids, classes)
    missed = perfect.clone()
    missed[0, 0, 50:55, 60:65] = -8.0  # the small object's foreground is lost
    plain = segmenter_loss(spec, missed, batch)[1].fg - segmenter_loss(spec, perfect, batch)[1].fg
    balanced = (
        segmenter_loss(spec, missed, batch, balanced=True)[1].fg
        - segmenter_loss(spec, perfect, batch, balanced=True)[1].fg
    )
    assert plain > 0
    assert balanced > 3 * plain


def _core_logits(core: np.ndarray, fg: np.ndarray) -> torch.Tensor:
    spec = replace(SMALL, head="core")
    h, w = core.shape
    out = torch.zeros((1, spec.out_channels, h, w))
    out[0, 0] = torch.from_numpy(np.where(fg, 8.0, -8.0))
    c = np.clip(core, 1e-4, 1 - 1e-4)
    out[0, 4] = torch.from_numpy(np.log(c / (1 - c)).astype(np.float32))
    return out


def test_seam_merging_rejoins_one_object_and_keeps_touching_objects_apart() -> None:
    spec = replace(SMALL, head="core")
    fg = np.zeros((30, 60), bool)
    fg[10:20, 2:58] = True
    core = np.zeros((30, 60), np.float32)
    core[12:18, 4:56] = 0.4  # a long body ...
    core[13:17, 8:18] = 0.9  # ... with two thick parts the threshold cuts into two seeds
    core[13:17, 40:50] = 0.9
    raw = _core_logits(core, fg)
    off = DecodeParams(grouping="core", min_area_px=10)
    assert len(decode_outputs(spec, raw, frame_width=120, frame_height=60, params=off)) == 2
    on = replace(off, seam_core=0.2)  # the seam crosses the body: 6 of its 10 rows at 0.4
    (merged,) = decode_outputs(spec, raw, frame_width=120, frame_height=60, params=on)
    assert merged.mask.sum() == pytest.approx(4 * fg.sum(), rel=0.05)
    core[:, 28:32] = 0.0  # now two objects meeting at x = 30: the seam is their edges
    raw = _core_logits(core, fg)
    assert len(decode_outputs(spec, raw, frame_width=120, frame_height=60, params=on)) == 2


def _with_votes(raw: torch.Tensor, spec: ModelSpec, centres_x: np.ndarray, centre_y: float) -> torch.Tensor:
    """Set the offset channels so that the pixel in column c votes for (centres_x[c], centre_y)."""
    h, w = raw.shape[2:]
    cols = np.arange(w, dtype=np.float32)[None, :].repeat(h, 0)
    rows = np.arange(h, dtype=np.float32)[:, None].repeat(w, 1)
    raw = raw.clone()
    raw[0, 2] = torch.from_numpy((centres_x[None, :] - cols) / spec.offset_scale)
    raw[0, 3] = torch.from_numpy((centre_y - rows) / spec.offset_scale)
    return raw


def test_vote_merging_rejoins_pieces_that_vote_for_one_centre() -> None:
    spec = replace(SMALL, head="core")
    fg = np.zeros((30, 60), bool)
    fg[10:20, 2:58] = True
    core = np.zeros((30, 60), np.float32)
    core[13:17, 8:18] = 0.9  # two seeds, no core between them: the seam would never merge
    core[13:17, 40:50] = 0.9
    one_centre = _with_votes(_core_logits(core, fg), spec, np.full(60, 30.0, np.float32), 15.0)
    two_centres = _with_votes(
        _core_logits(core, fg), spec, np.where(np.arange(60) < 30, 13.0, 45.0).astype(np.float32), 15.0
    )
    off = DecodeParams(grouping="core", min_area_px=10, seam_core=0.2)
    on = replace(off, vote_merge_px=8.0)  # frame pixels: 4 output pixels at this scale
    assert len(decode_outputs(spec, one_centre, frame_width=120, frame_height=60, params=off)) == 2
    (merged,) = decode_outputs(spec, one_centre, frame_width=120, frame_height=60, params=on)
    assert merged.mask.sum() == pytest.approx(4 * fg.sum(), rel=0.05)
    assert len(decode_outputs(spec, two_centres, frame_width=120, frame_height=60, params=on)) == 2
    # with a seam threshold, only pieces whose seam crosses a body merge by votes
    body = core.copy()
    body[10:20, 18:40] = 0.3  # below the seed threshold, but no edge: one object
    one_body = _with_votes(_core_logits(body, fg), spec, np.full(60, 30.0, np.float32), 15.0)
    two_bodies = _with_votes(
        _core_logits(body, fg), spec, np.where(np.arange(60) < 30, 13.0, 45.0).astype(np.float32), 15.0
    )
    seam = replace(on, seam_core=0.0, vote_merge_seam=0.2)
    assert len(decode_outputs(spec, one_centre, frame_width=120, frame_height=60, params=seam)) == 2
    assert len(decode_outputs(spec, one_body, frame_width=120, frame_height=60, params=seam)) == 1
    assert len(decode_outputs(spec, two_bodies, frame_width=120, frame_height=60, params=seam)) == 2


def test_vote_growth_gives_a_seedless_piece_to_the_object_it_votes_for() -> None:
    spec = replace(SMALL, head="core")
    fg = np.zeros((30, 60), bool)
    fg[10:20, 2:58] = True
    core = np.zeros((30, 60), np.float32)
    core[13:17, 6:14] = 0.9  # object A's seed (centre column 10)
    core[13:17, 30:50] = 0.9  # object B's seed (centre column 40)
    # columns 20-29 are a piece of A that B covers in part: no seed, nearer B's seed,
    # voting for A's centre
    centres = np.where(np.arange(60) < 30, 10.0, 40.0).astype(np.float32)
    raw = _with_votes(_core_logits(core, fg), spec, centres, 15.0)
    off = DecodeParams(grouping="core", min_area_px=10)
    on = replace(off, grow_votes_px=10.0)  # frame pixels: 5 output pixels at this scale
    piece = np.zeros((60, 120), bool)
    piece[20:40, 40:60] = True  # columns 20-29 at twice the resolution

    nearest = decode_outputs(spec, raw, frame_width=120, frame_height=60, params=off)
    by_votes = decode_outputs(spec, raw, frame_width=120, frame_height=60, params=on)
    left_nearest = min(nearest, key=lambda inst: inst.bbox_px[0])
    left_votes = min(by_votes, key=lambda inst: inst.bbox_px[0])
    assert (left_nearest.mask & piece).sum() < piece.sum() // 2  # the nearest seed is B's
    assert len(by_votes) == 2
    assert (left_votes.mask & piece).sum() == piece.sum()  # its votes give it to A
    with pytest.raises(ConfigError, match="grow_votes_px"):
        LearnedSegmentConfig(grow_votes_px=-1.0).validate()


def test_vote_into_joins_a_small_piece_that_votes_for_a_bigger_instance() -> None:
    spec = replace(SMALL, head="core")
    fg = np.zeros((30, 60), bool)
    fg[5:25, 2:40] = True  # a big body ...
    fg[12:18, 40:48] = True  # ... and a small piece at its side
    core = np.zeros((30, 60), np.float32)
    core[8:22, 6:36] = 0.9
    core[13:17, 42:46] = 0.9
    centres = np.full(60, 20.0, np.float32)  # every pixel votes for the body's centre
    raw = _with_votes(_core_logits(core, fg), spec, centres, 15.0)
    off = DecodeParams(grouping="core", min_area_px=10)
    assert len(decode_outputs(spec, raw, frame_width=120, frame_height=60, params=off)) == 2
    (joined,) = decode_outputs(
        spec, raw, frame_width=120, frame_height=60, params=replace(off, vote_into=True)
    )
    assert joined.mask.sum() == pytest.approx(4 * fg.sum(), rel=0.05)
    # the body is ~16 times the piece: a ratio above that keeps the piece apart
    for ratio, count in ((10.0, 1), (20.0, 2)):
        params = replace(off, vote_into=True, vote_into_ratio=ratio)
        assert len(decode_outputs(spec, raw, frame_width=120, frame_height=60, params=params)) == count
    # two touching objects of one size: the left one's votes land on the right one, no merge
    fg2 = np.zeros((30, 60), bool)
    fg2[10:20, 2:58] = True
    core2 = np.zeros((30, 60), np.float32)
    core2[12:18, 4:27] = 0.9
    core2[12:18, 33:56] = 0.9
    raw2 = _with_votes(_core_logits(core2, fg2), spec, np.full(60, 45.0, np.float32), 15.0)
    assert (
        len(decode_outputs(spec, raw2, frame_width=120, frame_height=60, params=replace(off, vote_into=True)))
        == 2
    )


def test_plane_depth_feature_reads_the_height_map() -> None:
    spec = replace(SMALL, depth_feature="plane")
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), 0.6, np.float32)
    height = np.zeros((48, 64), np.float32)
    height[10:20, 10:20] = 0.05
    height[0, :] = np.nan
    x = prepare_input(spec, rgb, depth, height_m=height)
    assert x[3, 15, 15] == pytest.approx(0.5)
    assert x[3, 30, 30] == 0.0
    assert x[4, 0].sum() == 0
    assert x[4, 30, 30] == 1.0
    # a tilted table: depth changes across the frame, the height above the plane does not
    tilted = np.linspace(0.4, 0.8, 48, dtype=np.float32)[:, None] * np.ones((1, 64), np.float32)
    flat = prepare_input(spec, rgb, tilted, height_m=np.zeros((48, 64), np.float32))
    assert np.all(flat[3] == 0.0)
    assert np.abs(prepare_input(replace(spec, depth_feature="median"), rgb, tilted)[3]).max() > 1.0


def test_weights_without_a_depth_feature_load_as_median() -> None:
    data = SMALL.to_dict()
    del data["depth_feature"]
    assert ModelSpec.from_dict(data).depth_feature == "median"
    assert ModelSpec().depth_feature == "plane"
    with pytest.raises(ModelError, match="depth_feature"):
        replace(SMALL, depth_feature="raw")


def test_table_heights_are_zero_on_the_table_and_the_objects_stand_above_it() -> None:
    from grasplog.datasets.presets import scene_spec
    from grasplog.datasets.synthetic import render_scene

    scene = render_scene(scene_spec("isolated", seed=4, mount="hand"))
    heights = table_heights_m(scene.observation, seed=0)
    assert heights is not None
    objects = np.zeros(heights.shape, bool)
    for truth in scene.truth:
        objects |= np.asarray(truth.mask, bool)
    table = ~objects & np.isfinite(heights)
    assert abs(float(np.median(heights[table]))) < 0.003
    on = objects & np.isfinite(heights)
    assert float(np.median(heights[on])) > 0.005


def test_a_foreground_region_without_a_seed_joins_no_object() -> None:
    spec = replace(SMALL, head="core")
    fg = np.zeros((30, 60), bool)
    fg[5:15, 5:20] = True  # an object with a core ...
    fg[22:28, 0:60] = True  # ... and a strip of near table the network calls foreground
    core = np.zeros((30, 60), np.float32)
    core[8:12, 9:16] = 0.9
    raw = _core_logits(core, fg)
    params = DecodeParams(grouping="core", min_area_px=10)
    (inst,) = decode_outputs(spec, raw, frame_width=120, frame_height=60, params=params)
    assert not inst.mask[44:56].any()
    assert inst.bbox_px[3] <= 32


def test_fused_network_computes_the_same_function() -> None:
    spec = replace(SMALL, head="core", fine_channels=4)
    torch.manual_seed(1)
    net = build_model(spec)
    for module in net.modules():  # trained-looking batch-norm statistics
        if isinstance(module, torch.nn.BatchNorm2d):
            assert module.running_mean is not None
            assert module.running_var is not None
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    with pytest.raises(ModelError, match="eval mode"):
        fuse_for_inference(net)
    net.eval()
    x = torch.randn(2, 5, 64, 96)
    with torch.no_grad():
        plain = net(x)
        fused = fuse_for_inference(net)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
        assert torch.allclose(fused(x), plain, rtol=1e-4, atol=1e-5)


def test_fine_branch_output_unfolds_to_the_input_resolution() -> None:
    spec = replace(SMALL, head="core", fine_channels=4)
    torch.manual_seed(2)
    out = build_model(spec).eval()(torch.randn(1, 5, 64, 96))
    assert out.shape == (1, spec.out_channels, 32, 48)
    parts = split_outputs(spec, out)
    assert parts["fine_fg"].shape == (1, 1, 64, 96)
    assert parts["kind"].shape[1] == len(spec.kinds)
    data = spec.to_dict()
    del data["fine_channels"]
    assert ModelSpec.from_dict(data).fine_channels == 0


def test_fine_foreground_cuts_the_hole_of_a_small_ring() -> None:
    spec = replace(SMALL, head="core", fine_channels=4)
    ids = np.zeros((30, 40), np.uint8)
    yy, xx = np.mgrid[0:30, 0:40]
    ids[(yy - 15) ** 2 + (xx - 20) ** 2 <= 25] = 1  # a disc at the output resolution ...
    fine = np.zeros((60, 80), np.uint8)
    fy, fx = np.mgrid[0:60, 0:80]
    r2 = (fy - 30.5) ** 2 + (fx - 40.5) ** 2
    fine[(r2 <= 100) & (r2 > 16)] = 1  # ... that is a ring at the input resolution
    classes = {1: (1, 6)}
    raw = _logits_from_targets(replace(spec, fine_channels=0), ids, classes)
    fine_logit = torch.from_numpy(np.where(fine > 0, 8.0, -8.0).astype(np.float32))[None, None]
    raw = torch.cat([raw, torch.nn.functional.pixel_unshuffle(fine_logit, 2)], dim=1)
    params = DecodeParams(grouping="core", min_area_px=10)
    (inst,) = decode_outputs(spec, raw, frame_width=80, frame_height=60, params=params)
    assert not inst.mask[29:33, 39:43].any()  # the hole
    truth = fine > 0
    assert (inst.mask & truth).sum() / (inst.mask | truth).sum() > 0.85
    t = encode_targets(spec, ids, classes, fine_ids=fine)
    assert t.fine_fg is not None
    assert t.fine_fg.shape == (60, 80)
    with pytest.raises(ValueError, match="fine_ids"):
        encode_targets(spec, ids, classes)


def test_fine_core_separates_thin_objects_the_output_resolution_cannot() -> None:
    spec = replace(SMALL, head="core", fine_channels=2, fine_core=True)
    fine = np.zeros((60, 96), np.uint8)
    fine[20:22, 8:40] = 1  # a hex key 2 input px wide, touching a screw end to end
    fine[20:22, 40:72] = 2
    ids = fine[::2, ::2]  # one output px wide: one connected core at the output resolution
    classes = {1: (0, 2), 2: (0, 13)}
    t = encode_targets(spec, ids, classes, fine_ids=fine, contact_core=True)
    assert t.fine_core is not None
    assert t.fine_core_weight is not None
    assert t.fine_core[20:22, 40].max() == 0  # the contact band, on the larger id's side
    assert t.fine_core_weight[20, 40] == CONTACT_WEIGHT
    # the output-resolution maps without the contact band, the fine ones with it
    coarse = _logits_from_targets(replace(spec, fine_channels=0, fine_core=False), ids, classes)
    raw = torch.cat([coarse, ideal_output(spec, t)[:, coarse.shape[1] :]], dim=1)
    assert raw.shape == (1, spec.out_channels, 30, 48)
    params = DecodeParams(grouping="core", min_area_px=10, core_threshold=0.5)
    found = decode_outputs(spec, raw, frame_width=96, frame_height=60, params=params)
    assert sorted(inst.kind_index for inst in found) == [2, 13]
    for inst in found:
        truth = fine == (1 if inst.kind_index == 2 else 2)
        assert (inst.mask & truth).sum() / (inst.mask | truth).sum() > 0.8
    # the same network without its fine core: one instance
    plain = decode_outputs(
        replace(spec, fine_core=False), raw[:, :-4], frame_width=96, frame_height=60, params=params
    )
    assert len(plain) == 1
    with pytest.raises(ModelError, match="fine_core needs"):
        replace(SMALL, fine_core=True)
    # stored only when on: weights without it keep the bytes they had before it existed
    assert "fine_core" not in replace(spec, fine_core=False).to_dict()
    assert ModelSpec.from_dict(spec.to_dict()) == spec
    assert ModelSpec.from_dict(replace(spec, fine_core=False).to_dict()).fine_core is False


def test_balanced_loss_can_leave_the_class_terms_unweighted() -> None:
    spec, ids, classes = _big_and_small_objects()
    batch = stack_targets([encode_targets(spec, ids, classes)])
    raw = _logits_from_targets(spec, ids, classes)
    raw[0, 5:] = 0.0  # no class knowledge: every pixel's class loss is log(classes)
    raw[0, 5, 50:55, 60:65] = 4.0  # ... except the small object's, confidently wrong
    weighted = segmenter_loss(spec, raw, batch, balanced=True)[1]
    plain = segmenter_loss(spec, raw, batch, balanced=True, balance_classes=False)[1]
    unbalanced = segmenter_loss(spec, raw, batch)[1]
    assert plain.subcategory == pytest.approx(unbalanced.subcategory)
    assert weighted.subcategory > plain.subcategory
    assert plain.fg == pytest.approx(weighted.fg)


def test_ideal_output_decodes_to_its_targets_and_needs_the_fine_ones() -> None:
    spec = replace(SMALL, head="core", fine_channels=2, fine_core=True)
    fine = np.zeros((48, 64), np.uint8)
    fine[6:20, 6:24] = 1
    fine[26:44, 30:58] = 2
    ids = fine[::2, ::2]
    classes = {1: (0, 2), 2: (1, 5)}
    raw = ideal_output(spec, encode_targets(spec, ids, classes, fine_ids=fine))
    found = decode_outputs(
        spec, raw, frame_width=64, frame_height=48, params=DecodeParams(grouping="core", min_area_px=10)
    )
    assert sorted((inst.subcategory_index, inst.kind_index) for inst in found) == [(0, 2), (1, 5)]
    for inst in found:
        truth = fine == (1 if inst.kind_index == 2 else 2)
        assert (inst.mask == truth).all()
    with pytest.raises(ValueError, match="fine targets"):
        ideal_output(spec, encode_targets(replace(spec, fine_channels=0, fine_core=False), ids, classes))


def test_center_weight_scales_the_centre_terms_only() -> None:
    spec, ids, classes = _big_and_small_objects()
    batch = stack_targets([encode_targets(spec, ids, classes)])
    raw = _logits_from_targets(spec, ids, classes)
    raw[0, 1:4] += 0.5  # heatmap and offsets off by a margin, the rest perfect
    one_total, one = segmenter_loss(spec, raw, batch, balanced=True)
    four_total, four = segmenter_loss(spec, raw, batch, balanced=True, center_weight=4.0)
    assert one.center > 0
    assert one.offset > 0
    assert (four.center, four.offset, four.fg, four.core) == (one.center, one.offset, one.fg, one.core)
    centre_terms = one.center + one.offset  # a core head weighs its offsets 1
    assert float(four_total - one_total) == pytest.approx(3.0 * centre_terms, rel=1e-5)
