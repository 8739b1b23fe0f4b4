"""Fitting the heap pass's mask-quality model (``grasplog train quality``) and its class
model (``grasplog train classes``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from grasplog.cli import main
from grasplog.datasets.quality import fit_class_model, fit_quality_model, rank_auc
from grasplog.datasets.training import QUALITY_SEED_BASE
from grasplog.errors import InputError
from grasplog.pipeline.learned.classes import load_heap_classes
from grasplog.pipeline.learned.quality import load_mask_quality
from grasplog.pipeline.learned.weights import shipped

HEAP = 'segment.heap_weights="heap-v4"'


def test_rank_auc_counts_pairs_in_order_and_ties_half() -> None:
    scores = np.array([0.9, 0.8, 0.8, 0.1])
    positive = np.array([True, False, True, False])
    # pairs (positive, negative): (0.9, 0.8) win, (0.9, 0.1) win, (0.8, 0.8) tie, (0.8, 0.1) win
    assert rank_auc(scores, positive) == pytest.approx(3.5 / 4)
    assert np.isnan(rank_auc(scores, np.ones(4, bool)))


def test_a_fit_is_reproducible_and_records_what_it_was_fitted_for(tmp_path: Path) -> None:
    path = tmp_path / "q.json"
    first = fit_quality_model(path, scenes=8, assignments=[HEAP])
    written = path.read_bytes()
    again = fit_quality_model(path, scenes=8, assignments=[HEAP])
    assert again.sha256 == first.sha256
    assert path.read_bytes() == written
    model = load_mask_quality(str(path))
    assert model.sha256 == first.sha256
    provenance = model.provenance
    assert provenance["segmenter_sha256"] == shipped("segmenter-v10").sha256
    assert provenance["heap_sha256"] == shipped("heap-v4").sha256
    assert provenance["instances"] == first.instances > provenance["whole"] == first.whole > 0
    assert str(QUALITY_SEED_BASE) in provenance["seeds"]
    assert f"--set={HEAP}" in provenance["command"]
    assert "looks" not in provenance  # one look, one decoding
    # every resolved heap-pass key, defaults included, but not the models being fitted
    assert provenance["heap_pass"]["heap_weights"] == "heap-v4"
    assert provenance["heap_pass"]["heap_lone_kinds"] == ["wrench"]
    assert provenance["heap_pass"]["heap_decodings"] == []
    assert "heap_quality" not in provenance["heap_pass"]
    looks = fit_quality_model(
        tmp_path / "l.json", scenes=8, assignments=[HEAP, "segment.heap_second_scale=2.5"]
    )
    recorded = load_mask_quality(str(looks.path)).provenance
    assert recorded["looks"] == {"heap_scale": 2.0, "heap_second_scale": 2.5, "heap_decodings": []}
    assert looks.instances > first.instances  # every look's instances
    # in-sample, the model ranks the instances at least as well as the network's scores
    assert first.auc_model >= first.auc_network


def test_a_fit_with_agreement_features_records_them_and_needs_more_than_one_look(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    looks = [HEAP, "segment.heap_second_scale=2.5"]
    report = fit_quality_model(tmp_path / "a.json", scenes=8, assignments=looks, agreement=True)
    model = load_mask_quality(str(report.path))
    assert model.agreement
    assert model.provenance["agreement"] is True
    assert "--agreement" in model.provenance["command"]
    plain = load_mask_quality(str(fit_quality_model(tmp_path / "p.json", scenes=8, assignments=looks).path))
    assert not plain.agreement
    assert "agreement" not in plain.provenance
    assert "--agreement" not in plain.provenance["command"]
    # the same instances, with three more features
    assert report.instances == load_mask_quality(str(tmp_path / "p.json")).provenance["instances"]
    assert model.hidden_weights.shape[0] == plain.hidden_weights.shape[0] + 3
    with pytest.raises(InputError, match="other looks and decodings"):
        fit_quality_model(tmp_path / "one.json", scenes=2, assignments=[HEAP], agreement=True)
    assert (
        main(
            [
                "train",
                "classes",
                "--agreement",
                "--scenes",
                "2",
                f"--set={HEAP}",
                "-o",
                str(tmp_path / "c.json"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--agreement applies to `grasplog train quality` only" in err
    assert err.count("\n") == 1


def test_a_fit_needs_a_heap_pass_and_instances_of_both_kinds(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"name its weights with --set segment\.heap_weights"):
        fit_quality_model(tmp_path / "q.json", scenes=1)
    # a heap pass that crops nothing (every region is wider than 16 pixels) finds nothing
    with pytest.raises(InputError, match=r"found 0 instances on 2 scenes.*use more --scenes"):
        fit_quality_model(tmp_path / "q.json", scenes=2, assignments=[HEAP, "segment.heap_max_px=16"])
    assert not (tmp_path / "q.json").exists()


def test_train_quality_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "q.json"
    argv = ["train", "quality", "--scenes", "8", "--threads", "1", f"--set={HEAP}", "-o", str(out)]
    assert main(argv) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert load_mask_quality(str(out)).provenance["scenes"] == 8
    assert main(["train", "quality", "--scenes", "2", "-o", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "segment.heap_weights" in err
    assert err.count("\n") == 1


def test_a_class_fit_is_reproducible_and_learns_the_whole_instances_classes(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    first = fit_class_model(path, scenes=8, assignments=[HEAP])
    written = path.read_bytes()
    again = fit_class_model(path, scenes=8, assignments=[HEAP])
    assert again.sha256 == first.sha256
    assert path.read_bytes() == written
    model = load_heap_classes(str(path))
    provenance = model.provenance
    assert provenance["heap_sha256"] == shipped("heap-v4").sha256
    assert provenance["instances"] == first.instances > 0
    assert sum(v for k, v in provenance.items() if k.startswith("instances_")) == first.instances
    assert "grasplog train classes --weights segmenter-v10 --scenes 8" in provenance["command"]
    # in-sample, the model's top class is right at least as often as the network's
    assert first.accuracy_model >= first.accuracy_network
    assert first.accuracy_model > 0.9


def test_a_class_fit_needs_a_heap_pass_and_whole_instances(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(InputError, match=r"name its weights with --set segment\.heap_weights"):
        fit_class_model(tmp_path / "c.json", scenes=1)
    with pytest.raises(InputError, match=r"found 0 whole objects on 2 scenes.*use more --scenes"):
        fit_class_model(tmp_path / "c.json", scenes=2, assignments=[HEAP, "segment.heap_max_px=16"])
    assert not (tmp_path / "c.json").exists()
    out = tmp_path / "c.json"
    assert main(["train", "classes", "--scenes", "8", "--threads", "1", f"--set={HEAP}", "-o", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert load_heap_classes(str(out)).provenance["scenes"] == 8
