"""Training the learned segmenter: loss goes down, runs are bit-reproducible, options are checked."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from grasplog.datasets.training import (
    EVAL_SEED_BASE,
    NO_HEIGHT,
    TrainingSample,
    TrainOptions,
    _network_input,
    augment_sample,
    toy_scene_factory,
    train_scene_seed,
    train_segmenter,
)
from grasplog.errors import InputError
from grasplog.pipeline.learned.model import ModelSpec
from grasplog.pipeline.learned.weights import Checkpoint, load_checkpoint, sha256_file

SPEC = ModelSpec(input_width=96, widths=(8, 12, 16, 24, 32), decoder_channels=16, head_channels=12)


def _options(output: Path, **kw: object) -> TrainOptions:
    base: dict[str, object] = {
        "output": output,
        "scenes": 24,
        "epochs": 6,
        "seed": 3,
        "threads": 1,
        "batch_size": 6,
        "crop_px": (96, 72),
        "spec": SPEC,
        "scene_factory": toy_scene_factory,
        "log_every": 2,
    }
    base.update(kw)
    return TrainOptions(**base)  # type: ignore[arg-type]


def test_training_reduces_the_loss_and_is_bit_reproducible(tmp_path: Path) -> None:
    rng_before = torch.get_rng_state()
    a = train_segmenter(_options(tmp_path / "a.pt", epochs=8))
    b = train_segmenter(_options(tmp_path / "b.pt", epochs=8))
    assert torch.equal(torch.get_rng_state(), rng_before), "training must not touch the global generator"
    assert a.epoch_losses[-1] < 0.9 * a.epoch_losses[0]
    assert a.epoch_losses == b.epoch_losses
    ca, cb = load_checkpoint(a.output), load_checkpoint(b.output)
    assert ca.state_dict.keys() == cb.state_dict.keys()
    for key, value in ca.state_dict.items():
        assert torch.equal(value, cb.state_dict[key]), key
    assert a.sha256 == sha256_file(a.output) == b.sha256
    assert ca.spec == SPEC
    assert ca.meta["options"]["seed"] == 3
    assert not (tmp_path / "a.partial.pt").exists()
    assert "sha256" in a.summary()


def test_another_seed_gives_other_weights(tmp_path: Path) -> None:
    a = train_segmenter(_options(tmp_path / "a.pt", epochs=1))
    b = train_segmenter(_options(tmp_path / "b.pt", epochs=1, seed=4))
    assert a.sha256 != b.sha256


def test_metrics_log_is_json_lines(tmp_path: Path) -> None:
    report = train_segmenter(_options(tmp_path / "w.pt", epochs=2))
    lines = [json.loads(line) for line in report.metrics_path.read_text().splitlines()]
    assert report.metrics_path == tmp_path / "w.metrics.jsonl"
    assert lines[0]["event"] == "start"
    assert lines[-1] == {**lines[-1], "event": "done", "sha256": report.sha256, "steps": report.steps}
    steps = [line for line in lines if line["event"] == "step"]
    assert steps[0]["step"] == 0
    assert {"total", "fg", "center", "offset", "subcategory", "kind", "lr"} <= set(steps[0])
    assert [line["epoch"] for line in lines if line["event"] == "epoch"] == [0, 1]


def test_options_are_validated(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"\.pt"):
        train_segmenter(_options(tmp_path / "w.bin"))
    with pytest.raises(InputError, match="scenes"):
        train_segmenter(_options(tmp_path / "w.pt", scenes=0))


def test_training_seeds_never_reach_the_evaluation_seeds() -> None:
    assert train_scene_seed(0, 0) == 0
    assert train_scene_seed(1000, 999_999) < EVAL_SEED_BASE


def _sample() -> TrainingSample:
    return toy_scene_factory(5, "isolated", ModelSpec(input_width=160))


def test_background_replacement_keeps_the_objects() -> None:
    sample = _sample()
    out = augment_sample(
        sample, np.random.default_rng(1), augment=False, replace_background=True, crop_px=(160, 120)
    )
    assert np.array_equal(out.ids, sample.ids)
    assert np.array_equal(out.depth_mm, sample.depth_mm)
    import cv2

    inner = cv2.erode((sample.ids > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.array_equal(out.rgb[inner], sample.rgb[inner])
    assert not np.array_equal(out.rgb[~(sample.ids > 0)], sample.rgb[~(sample.ids > 0)])


def test_augmentation_moves_labels_with_pixels() -> None:
    sample = _sample()
    out = augment_sample(
        sample, np.random.default_rng(2), augment=True, replace_background=False, crop_px=(96, 64)
    )
    assert out.rgb.shape == (64, 96, 3)
    assert out.ids.shape == out.depth_mm.shape == (64, 96)
    assert set(np.unique(out.ids).tolist()) <= set(np.unique(sample.ids).tolist())
    # objects stand above the table in the toy scenes: depth and labels moved together
    on = out.ids > 0
    valid = out.depth_mm > 0
    if (on & valid).any():
        assert out.depth_mm[on & valid].max() < 600
    assert np.all(out.depth_mm[~on & valid] == 600)


def test_the_scale_range_sets_how_large_objects_come_out() -> None:
    sample = _sample()
    h, w = sample.ids.shape
    areas = {}
    for factor in (0.5, 1.0):
        out = augment_sample(
            sample,
            np.random.default_rng(3),
            augment=True,
            replace_background=False,
            crop_px=(w, h),
            scale_range=(factor, factor),
        )
        areas[factor] = int(np.count_nonzero(out.ids))
    # the same draws otherwise (rotation, flip): half the size is a quarter of the pixels
    assert areas[0.5] == pytest.approx(areas[1.0] / 4, rel=0.15)


def test_augmentation_moves_table_heights_with_the_labels() -> None:
    base = _sample()
    height = np.where(base.ids > 0, 600 - base.depth_mm.astype(np.int32), 0).astype(np.int16)
    sample = replace(base, height_mm=height)
    for seed in range(4):
        out = augment_sample(
            sample, np.random.default_rng(seed), augment=True, replace_background=True, crop_px=(96, 64)
        )
        assert out.height_mm is not None
        assert out.height_mm.shape == out.ids.shape
        known = out.height_mm != NO_HEIGHT
        assert np.all(out.height_mm[(out.ids > 0) & known] > 0)
        assert np.all(out.height_mm[(out.ids == 0) & known] == 0)
        # the network reads the heights, not the depth
        x = _network_input(replace(SPEC, depth_feature="plane"), out)
        on = (out.ids > 0) & known
        if on.any():
            assert np.allclose(x[3][on], out.height_mm[on] / 1000.0 / SPEC.depth_scale_m, atol=1e-6)
        assert np.all(x[4][~known] == 0)


@pytest.mark.parametrize(("option", "value"), [("instance_weights", True), ("scale_augment", False)])
def test_an_option_changes_the_run_and_is_recorded_only_when_set(
    tmp_path: Path, option: str, value: bool
) -> None:
    plain = train_segmenter(_options(tmp_path / "a.pt", epochs=1))
    changed = train_segmenter(_options(tmp_path / "b.pt", epochs=1, **{option: value}))
    assert plain.sha256 != changed.sha256
    assert load_checkpoint(changed.output).meta["options"][option] is value
    assert option not in load_checkpoint(plain.output).meta["options"]


def test_a_network_with_a_fine_branch_trains(tmp_path: Path) -> None:
    spec = replace(SPEC, fine_channels=4)
    report = train_segmenter(_options(tmp_path / "f.pt", epochs=3, spec=spec, instance_weights=True))
    assert report.epoch_losses[-1] < report.epoch_losses[0]
    assert load_checkpoint(report.output).spec.fine_channels == 4


class _InterruptedError(Exception):
    """Stands in for Ctrl-C or a killed session part-way through a run."""


def _interrupt_after(monkeypatch: pytest.MonkeyPatch, samples: int) -> None:
    """Make the run stop, as if killed, after ``samples`` augmented samples."""
    from grasplog.datasets import training

    real = training.augment_sample
    calls = 0

    def counting(*args: object, **kwargs: object) -> TrainingSample:
        nonlocal calls
        calls += 1
        if calls > samples:
            raise _InterruptedError
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(training, "augment_sample", counting)


def _log_without_times(path: Path) -> list[dict[str, object]]:
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    return [
        {k: v for k, v in line.items() if k != "elapsed_s"} for line in lines if line["event"] != "resume"
    ]


def test_an_interrupted_run_resumes_to_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    whole = train_segmenter(_options(tmp_path / "whole.pt", epochs=4))
    out = tmp_path / "cut.pt"
    # 24 scenes a epoch: stop in the middle of epoch 2, after its third batch
    _interrupt_after(monkeypatch, 2 * 24 + 3 * 6)
    with pytest.raises(_InterruptedError):
        train_segmenter(_options(out, epochs=4))
    monkeypatch.undo()
    partial = out.with_suffix(".partial.pt")
    assert load_checkpoint(partial).meta == {"epoch": 1}  # a loadable look at the run so far
    log = out.with_suffix(".metrics.jsonl")
    assert any(json.loads(line).get("epoch") == 2 for line in log.read_text().splitlines())
    resumed = train_segmenter(_options(out, epochs=4, resume=True))
    assert resumed.resumed_at_epoch == 2
    assert "resumed at epoch 2" in resumed.summary()
    assert resumed.sha256 == whole.sha256
    assert resumed.epoch_losses == whole.epoch_losses
    assert resumed.first_loss == whole.first_loss
    assert resumed.steps == whole.steps
    assert not partial.exists()
    assert _log_without_times(log) == _log_without_times(whole.metrics_path)
    events = [json.loads(line)["event"] for line in log.read_text().splitlines()]
    assert events.count("resume") == 1
    assert events.count("start") == 1


def test_resume_without_an_interrupted_run_starts_afresh(tmp_path: Path) -> None:
    fresh = train_segmenter(_options(tmp_path / "a.pt", epochs=2))
    resumed = train_segmenter(_options(tmp_path / "b.pt", epochs=2, resume=True))
    assert resumed.resumed_at_epoch == 0
    assert resumed.sha256 == fresh.sha256


def test_resume_refuses_a_run_with_other_options(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "w.pt"
    _interrupt_after(monkeypatch, 24 + 1)
    with pytest.raises(_InterruptedError):
        train_segmenter(_options(out, epochs=3))
    monkeypatch.undo()
    with pytest.raises(InputError, match=r"seed: 3 in the run, 4 now"):
        train_segmenter(_options(out, epochs=3, seed=4, resume=True))
    with pytest.raises(InputError, match="another network"):
        train_segmenter(_options(out, epochs=3, spec=replace(SPEC, fine_channels=2), resume=True))
    assert out.with_suffix(".partial.pt").is_file(), "a refused resume must keep the interrupted run"


def test_resume_refuses_a_partial_file_without_training_state(tmp_path: Path) -> None:
    from grasplog.pipeline.learned.weights import save_checkpoint

    model = torch.nn.Linear(1, 1)
    save_checkpoint(tmp_path / "w.partial.pt", spec=SPEC, state_dict=model.state_dict(), meta={"epoch": 0})
    with pytest.raises(InputError, match="no training state"):
        train_segmenter(_options(tmp_path / "w.pt", epochs=2, resume=True))


def test_varied_camera_poses_keep_to_their_documented_ranges() -> None:
    from grasplog.datasets.spec import WORKSPACE_CENTER_M, default_T_world_from_camera
    from grasplog.datasets.training import varied_T_world_from_camera

    for mount, max_tilt_deg, (near_m, far_m) in (("fixed", 65.0, (0.45, 0.70)), ("hand", 20.0, (0.35, 0.55))):
        rng = np.random.default_rng(7)
        poses = [varied_T_world_from_camera(rng, mount) for _ in range(300)]  # type: ignore[arg-type]
        default = default_T_world_from_camera(mount)  # type: ignore[arg-type]
        varied = [T for T in poses if not np.allclose(T, default)]
        assert 0.55 < len(varied) / len(poses) < 0.78, "a third of the draws keep the default pose"
        tilts, hits = [], []
        for T in varied:
            assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
            eye, axis = T[:3, 3], T[:3, 2]
            tilts.append(np.degrees(np.arccos(-axis[2])))
            s = -eye[2] / axis[2]  # where the optical axis meets the table
            hits.append(eye + s * axis)
            assert near_m - 1e-9 <= s <= far_m + 1e-9
        assert min(tilts) >= 0.0
        assert max(tilts) <= max_tilt_deg + 1e-6
        assert max(tilts) > 0.8 * max_tilt_deg, "the range is drawn, not a corner of it"
        off_m = np.abs(np.asarray(hits)[:, :2] - np.asarray(WORKSPACE_CENTER_M))
        assert off_m.max() <= 0.04 + 1e-9
    again = varied_T_world_from_camera(np.random.default_rng(7), "fixed")
    assert np.array_equal(again, varied_T_world_from_camera(np.random.default_rng(7), "fixed"))


def test_the_varied_factory_shows_the_same_scene_from_another_view() -> None:
    from grasplog.datasets.training import synthetic_scene_factory, varied_camera_scene_factory

    spec = ModelSpec(input_width=160)
    seed = next(s for s in range(20) if np.random.default_rng((s, 13)).random() >= 1 / 3)
    plain = synthetic_scene_factory(seed, "isolated", spec)
    varied = varied_camera_scene_factory(seed, "isolated", spec)
    assert sorted(plain.classes.values()) == sorted(varied.classes.values())
    assert plain.rgb.shape == varied.rgb.shape
    assert not np.array_equal(plain.ids, varied.ids)


def test_vary_camera_is_recorded_and_needs_the_synthetic_cell(tmp_path: Path) -> None:
    from grasplog.datasets.training import _options_dict

    on = _options_dict(replace(_options(tmp_path / "w.pt"), vary_camera=True), init_sha256=None)
    assert on["vary_camera"] is True
    assert "vary_camera" not in _options_dict(_options(tmp_path / "w.pt"), init_sha256=None)
    with pytest.raises(InputError, match="scene_factory"):
        train_segmenter(_options(tmp_path / "w.pt", vary_camera=True))


def test_augmentation_without_scaling_keeps_object_sizes_and_the_other_draws() -> None:
    sample = _sample()
    areas = np.bincount(sample.ids.ravel())[1:]
    crop = (sample.ids.shape[1], sample.ids.shape[0])
    kept: list[float] = []
    scaled: list[float] = []
    for k in range(12):
        plain = augment_sample(
            sample,
            np.random.default_rng(k),
            augment=True,
            replace_background=False,
            crop_px=crop,
            scale=False,
        )
        rescaled = augment_sample(
            sample, np.random.default_rng(k), augment=True, replace_background=False, crop_px=crop
        )
        for out, into in ((plain, kept), (rescaled, scaled)):
            got = np.bincount(out.ids.ravel(), minlength=len(areas) + 1)[1:]
            whole = [i for i in range(len(areas)) if got[i] > 0 and not _touches_border(out.ids == i + 1)]
            into.extend(got[i] / areas[i] for i in whole)
    assert kept
    assert np.allclose(kept, 1.0, atol=0.08), "rotation and flip keep an object's area"
    assert np.ptp(scaled) > 0.4, "scaling by 0.75-1.3 changes it"


def _touches_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def test_fine_tuning_starts_from_the_given_weights_and_records_them(tmp_path: Path) -> None:
    base = train_segmenter(_options(tmp_path / "base.pt", epochs=2))
    # a vanishing learning rate leaves the weights where they started: the base's, not a
    # fresh initialisation's (the batch-norm statistics still move, so only parameters)
    tuned = train_segmenter(
        _options(tmp_path / "tuned.pt", epochs=1, spec=None, init=str(base.output), learning_rate=1e-12)
    )
    fresh = train_segmenter(_options(tmp_path / "fresh.pt", epochs=1, learning_rate=1e-12))
    cb, ct, cf = (load_checkpoint(r.output) for r in (base, tuned, fresh))
    assert ct.spec == cb.spec
    weights = [k for k, v in cb.state_dict.items() if k.endswith(".weight") and v.dtype.is_floating_point]
    assert weights
    for key in weights:
        torch.testing.assert_close(ct.state_dict[key], cb.state_dict[key], rtol=0, atol=1e-6)
    assert any(not torch.allclose(cf.state_dict[k], cb.state_dict[k], atol=1e-3) for k in weights)
    assert ct.meta["options"]["init"] == str(base.output)
    assert ct.meta["options"]["init_sha256"] == base.sha256
    assert "init" not in cb.meta["options"]
    # its own network: another spec is refused, as is a file that is not there
    with pytest.raises(InputError, match="its own network"):
        train_segmenter(
            _options(tmp_path / "x.pt", epochs=1, init=str(base.output), spec=replace(SPEC, input_width=128))
        )
    with pytest.raises(InputError, match="neither shipped weights"):
        train_segmenter(_options(tmp_path / "y.pt", epochs=1, spec=None, init=str(tmp_path / "none.pt")))


def test_fine_tuning_can_grow_a_fine_core_branch(tmp_path: Path) -> None:
    base = train_segmenter(_options(tmp_path / "base.pt", epochs=1))
    grown_spec = replace(SPEC, fine_channels=2, fine_core=True)
    grown = train_segmenter(
        _options(
            tmp_path / "grown.pt",
            epochs=1,
            spec=grown_spec,
            init=str(base.output),
            learning_rate=1e-12,
            contact_core=True,
        )
    )
    cb, cg = load_checkpoint(base.output), load_checkpoint(grown.output)
    assert cg.spec == grown_spec
    assert cg.meta["options"]["contact_core"] is True
    fine = [k for k in cg.state_dict if k.startswith("fine_")]
    assert fine
    assert not any(k.startswith("fine_") for k in cb.state_dict)
    # the base's layers start from its weights; the fine branch from a fresh initialisation
    for key, value in cb.state_dict.items():
        if key.endswith(".weight") and value.dtype.is_floating_point:
            torch.testing.assert_close(cg.state_dict[key], value, rtol=0, atol=1e-6)
    assert math.isfinite(grown.final_loss)


def test_fine_tuning_can_grow_an_embedding_branch(tmp_path: Path) -> None:
    base = train_segmenter(_options(tmp_path / "base.pt", epochs=1))
    grown_spec = replace(SPEC, embed_channels=3)
    grown = train_segmenter(_options(tmp_path / "grown.pt", epochs=2, spec=grown_spec, init=str(base.output)))
    cb, cg = load_checkpoint(base.output), load_checkpoint(grown.output)
    assert cg.spec == grown_spec
    assert any(k.startswith("embed_head.") for k in cg.state_dict)
    assert not any(k.startswith("embed_head.") for k in cb.state_dict)
    steps = [json.loads(line) for line in grown.metrics_path.read_text().splitlines()]
    embed = [s["embed"] for s in steps if s.get("event") == "step"]
    assert embed
    assert all(math.isfinite(v) and v > 0 for v in embed)
    base_steps = [json.loads(line) for line in base.metrics_path.read_text().splitlines()]
    assert all("embed" not in s for s in base_steps)  # logs without the branch keep their form
    # another network than the init's (not just a branch added) is refused
    with pytest.raises(InputError, match="has its own network"):
        train_segmenter(
            _options(
                tmp_path / "bad.pt",
                epochs=1,
                spec=replace(grown_spec, head_channels=8),
                init=str(base.output),
            )
        )


def _tuned_from_an_embedding_base(tmp_path: Path, spec: ModelSpec) -> tuple[Checkpoint, Checkpoint]:
    """(base, tuned): a one-epoch network with a 3-channel embedding branch, and ``spec``
    fine-tuned from it at a learning rate (1e-12) that leaves the weights where they start."""
    base = train_segmenter(_options(tmp_path / "base.pt", epochs=1, spec=replace(SPEC, embed_channels=3)))
    tuned = train_segmenter(
        _options(tmp_path / "tuned.pt", epochs=1, spec=spec, init=str(base.output), learning_rate=1e-12)
    )
    return load_checkpoint(base.output), load_checkpoint(tuned.output)


def test_fine_tuning_can_switch_on_coordinate_channels_and_keeps_the_branch(tmp_path: Path) -> None:
    coords_spec = replace(SPEC, embed_channels=3, embed_coord_px=16.0)
    cb, ct = _tuned_from_an_embedding_base(tmp_path, coords_spec)
    assert ct.spec == coords_spec
    # the branch keeps the init's weights (the learning rate moves them by ~1e-12)
    torch.testing.assert_close(
        ct.state_dict["embed_head.0.0.weight"], cb.state_dict["embed_head.0.0.weight"], rtol=0, atol=1e-6
    )


def test_fine_tuning_can_reshape_the_embedding_branch(tmp_path: Path) -> None:
    deep_spec = replace(SPEC, embed_channels=3, embed_layers=2)
    cb, cd = _tuned_from_an_embedding_base(tmp_path, deep_spec)
    assert cd.spec == deep_spec
    # the shared layers start from the init; the reshaped branch afresh (its first layer
    # has the init's shape, but not its weights)
    torch.testing.assert_close(
        cd.state_dict["stem.0.weight"], cb.state_dict["stem.0.weight"], rtol=0, atol=1e-6
    )
    assert not torch.allclose(cd.state_dict["embed_head.0.0.weight"], cb.state_dict["embed_head.0.0.weight"])


def test_the_seed_ranges_never_overlap() -> None:
    """Held-out, validation, second validation and quality-fitting scenes come from
    disjoint seed ranges, each far larger than any benchmark or fit draws (a few
    thousand seeds: 3000 scenes with a held-out table finish take ~8000), and all above
    every seed training draws."""
    from grasplog.datasets.training import (
        EVAL_SEED_BASE,
        QUALITY_SEED_BASE,
        SECOND_VALIDATION_SEED_BASE,
        VALIDATION_SEED_BASE,
        held_out_seeds,
    )

    bases = [EVAL_SEED_BASE, VALIDATION_SEED_BASE, SECOND_VALIDATION_SEED_BASE, QUALITY_SEED_BASE]
    assert bases == sorted(bases)
    assert min(b - a for a, b in itertools.pairwise(bases)) >= 250_000
    # 30 scenes with a held-out finish take a few times as many seeds, far under the gap
    assert held_out_seeds(30, first=SECOND_VALIDATION_SEED_BASE)[-1] < SECOND_VALIDATION_SEED_BASE + 1_000
