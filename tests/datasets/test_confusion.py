"""Fitting classify.fused's shape-confusion table (``grasplog train fusion``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from grasplog.cli import main
from grasplog.datasets.confusion import fit_fusion_table
from grasplog.pipeline.learned.weights import shipped
from grasplog.pipeline.shape_confusion import load_shape_confusion
from grasplog.pipeline.stages.segment_learned import LearnedSegmentConfig


def test_a_fit_counts_every_matched_object_and_is_reproducible(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    first = fit_fusion_table(path, scenes=3)
    written = path.read_bytes()
    again = fit_fusion_table(path, scenes=3)
    assert first.sha256 == again.sha256
    assert path.read_bytes() == written
    table = load_shape_confusion(str(path))
    assert table.sha256 == first.sha256
    assert table.objects == first.objects == table.provenance["objects"] > 0
    assert table.provenance["segmenter_sha256"] == shipped(LearnedSegmentConfig().weights).sha256
    assert table.provenance["scenes"] == 3
    assert 0.0 <= first.shape_accuracy <= 1.0
    assert 0.0 <= first.fused_accuracy <= 1.0
    # the diagonal (the shape classifier right) holds most objects
    counts = sum(np.asarray(t) for t in table.counts.values())
    assert np.trace(counts) / counts.sum() == pytest.approx(first.shape_accuracy)
    assert sum(table.provenance["objects_by_context"].values()) == table.objects


def test_settings_are_fitted_with_and_recorded(tmp_path: Path) -> None:
    default = fit_fusion_table(tmp_path / "a.json", scenes=2)
    taller = fit_fusion_table(
        tmp_path / "b.json", scenes=2, assignments=["classify.columnar_min_height_mm=300.0"]
    )
    table = load_shape_confusion(str(tmp_path / "b.json"))
    assert table.provenance["assignments"] == ["classify.columnar_min_height_mm=300.0"]
    assert table.provenance["shape_params"]["columnar_min_height_mm"] == 300.0
    assert "--set=classify.columnar_min_height_mm=300.0" in table.provenance["command"]
    # nothing is columnar at 300 mm: the bottles' shape calls move off the columnar columns
    assert taller.sha256 != default.sha256
    assert sum(np.asarray(t)[:, 3:5].sum() for t in table.counts.values()) == 0


def test_train_fusion_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t.json"
    assert main(["train", "fusion", "--scenes", "2", "--threads", "1", "-o", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert load_shape_confusion(str(out)).provenance["scenes"] == 2


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["train", "fusion", "--scenes", "0"], "--scenes must be >= 1"),
        (
            ["train", "fusion", "--scenes", "1", "--set", 'classify.impl="segmenter"'],
            "counts the shape classifier",
        ),
        (["train", "segmenter", "--scenes", "1", "--set", "segment.min_area_px=3"], "--set applies to"),
    ],
)
def test_train_refuses_what_it_cannot_do_in_one_line(
    argv: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*argv, "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert expected in err
    assert err.count("\n") == 1
    assert not (tmp_path / "x").exists()
