"""``grasplog report``: tables into Markdown, CSV and a self-contained HTML page."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest
from cell_sessions import cell_replay, cell_session

from grasplog.cli import main
from grasplog.errors import InputError
from grasplog.replay import analysis
from grasplog.replay.report import ReportResult, write_report


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> ReportResult:
    session, _ = cell_session(tmp_path_factory, "fixed")
    replay = cell_replay(tmp_path_factory, "fixed")
    return write_report(session, [replay], out_dir=tmp_path_factory.mktemp("report"))


def test_every_section_is_present_and_filled(report: ReportResult) -> None:
    headings = [s.heading for s in report.sections]
    assert headings == [
        "Positioning",
        "Touch points and grasps",
        "Depth imputation",
        "Recognition",
        "Timing and health",
    ]
    assert all(t.rows for t in report.tables), [t.title for t in report.tables if not t.rows]
    md = (report.out_dir / "report.md").read_text(encoding="utf-8")
    for s in report.sections:
        assert f"## {s.heading}" in md
    assert "**" in md  # the best imputation method is bold


def test_csv_holds_the_table_numbers(report: ReportResult) -> None:
    table = report.table("Positioning per placement")
    path = report.out_dir / "positioning_per_placement_mm_base_link.csv"
    assert path in report.files
    with path.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == table.columns
    assert len(rows) - 1 == len(table.rows) == 12
    for got, want in zip(rows[1:], table.rows, strict=True):
        assert [float(v) for v in got] == pytest.approx([float(v) for v in want])


def test_html_is_self_contained(report: ReportResult) -> None:
    page = (report.out_dir / "report.html").read_text(encoding="utf-8")
    sources = re.findall(r"src='([^']*)'", page) + re.findall(r'src="([^"]*)"', page)
    pngs = [p for p in report.files if p.suffix == ".png"]
    assert len(sources) == len(pngs) >= 3
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert "<link" not in page
    assert "http" not in page
    assert page.count("<table>") == sum(1 for t in report.tables if t.rows)


def test_recognition_has_a_column_group_per_session(report: ReportResult) -> None:
    table = report.table("Recognition")
    assert table.columns[1::3] == ("fixed rate", "fixed.replay rate")
    # A replay of the same config recognises the same objects.
    for row in table.rows:
        assert row[1:4] == row[4:7]


def test_sections_without_data_say_so(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    hand, _ = cell_session(tmp_path_factory, "hand")
    result = write_report(hand, out_dir=tmp_path)
    empty = [t for t in result.tables if not t.rows]
    assert {t.title for t in empty} >= {
        "Grasps per object placement (mm, base_link)",
        "Depth imputation (seed 002 Table 5, mm)",
        "Stage latency (ms)",
    }
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    for t in empty:
        assert t.note
        assert f"_No data: {t.note}._" in md
        assert "No data:" in page
    assert analysis.load_session(hand).calibration is not None
    assert "no data for" in result.summary()


def test_missing_session_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        write_report(tmp_path / "nope.mcap", out_dir=tmp_path / "out")


def test_cli_writes_the_report(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    hand, _ = cell_session(tmp_path_factory, "hand")
    assert main(["report", str(hand), "-o", str(tmp_path)]) == 0
    assert (tmp_path / "report.html").is_file()
    assert main(["report", str(tmp_path / "missing.mcap"), "-o", str(tmp_path)]) == 2
