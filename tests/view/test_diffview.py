"""The diff view: golden and candidate side by side, the first divergence marked."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from cell_sessions import cell_replay, cell_session
from test_session_view import archetypes, read_rrd, rows

from grasplog.cli import main
from grasplog.errors import InputError
from grasplog.replay.diff import DiffReport, diff_sessions
from grasplog.view import blueprint as bp
from grasplog.view.diffview import CANDIDATE_PREFIX, GOLDEN_PREFIX, save_diff_view


@pytest.fixture(scope="module")
def diverging(tmp_path_factory: pytest.TempPathFactory) -> DiffReport:
    """The fixed session against a replay that takes each object's depth by 'skip' (zeros averaged in)."""
    golden, _ = cell_session(tmp_path_factory, "fixed")
    candidate = cell_replay(tmp_path_factory, "fixed", "depth.method=skip")
    report = diff_sessions(golden, candidate)
    assert not report.ok
    assert report.first_divergence is not None
    return report


def test_both_sessions_side_by_side_with_the_divergence_marked(diverging: DiffReport, tmp_path: Path) -> None:
    out = save_diff_view(diverging, tmp_path / "diff.rrd")
    done = subprocess.run(
        [str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(out)],
        check=False,
        capture_output=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    chunks = read_rrd(out)
    for prefix in (GOLDEN_PREFIX, CANDIDATE_PREFIX):
        for entity, kind in (
            (bp.ENTITY_COLOR, "Image"),
            (bp.ENTITY_SEGMENTATION, "SegmentationImage"),
            (f"{bp.ENTITY_ARM}/link_1/visual_0", "Asset3D"),
            (bp.ENTITY_EVENTS, "TextLog"),
        ):
            assert kind in archetypes(chunks[bp.prefixed(prefix, entity)])
    first = diverging.first_divergence
    assert first is not None
    for prefix in (GOLDEN_PREFIX, CANDIDATE_PREFIX):
        levels = rows(chunks[bp.prefixed(prefix, bp.ENTITY_EVENTS)], "TextLog:level")
        texts = rows(chunks[bp.prefixed(prefix, bp.ENTITY_EVENTS)], "TextLog:text")
        marked = [t for (lvl,), (t,) in zip(levels, texts, strict=True) if lvl == "ERROR"]
        assert len(marked) == 1
        assert first.topic in marked[0]
        assert first.field in marked[0]
        if first.pixel_uv is not None:
            (point,) = rows(chunks[bp.prefixed(prefix, bp.ENTITY_MARKER)], "Points2D:positions")[0]
            assert point == pytest.approx(list(first.pixel_uv))
    # The candidate's depths differ: its chosen depth is the 'skip' estimate.
    assert first.stage == "depth" or first.upstream_stage == "depth"


def test_identical_diff_has_no_marker(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    golden, _ = cell_session(tmp_path_factory, "hand")
    report = diff_sessions(golden, golden)
    assert report.identical
    assert report.first_divergence is None
    chunks = read_rrd(save_diff_view(report, tmp_path / "same.rrd"))
    assert not any(e.endswith(bp.ENTITY_MARKER) for e in chunks)
    assert bp.prefixed(GOLDEN_PREFIX, bp.ENTITY_COLOR) in chunks


def test_missing_session_is_an_input_error(diverging: DiffReport, tmp_path: Path) -> None:
    gone = dataclasses.replace(diverging, candidate_path=str(tmp_path / "gone.mcap"))
    with pytest.raises(InputError, match="candidate"):
        save_diff_view(gone, tmp_path / "x.rrd")


def test_cli_diff_writes_the_view(diverging: DiffReport, tmp_path: Path) -> None:
    out = tmp_path / "cli.rrd"
    code = main(["diff", diverging.golden_path, diverging.candidate_path, "--rrd", str(out)])
    assert code == 1
    assert out.is_file()
