"""``grasplog report``: the papers' tables, plots, CSV and a self-contained HTML page.

The first session is the recording; the others (replays, or sessions of another
segmenter or config) add one column each to the recognition table, as Mask R-CNN
against YOLOv7 in seed 002.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grasplog.errors import InputError
from grasplog.replay import analysis
from grasplog.replay.analysis import SessionData, Table

__all__ = ["ReportResult", "build_tables", "write_report"]


@dataclass(frozen=True, slots=True)
class ReportResult:
    """Where the report went and what it holds."""

    out_dir: Path
    tables: tuple[Table, ...]
    files: tuple[Path, ...]

    def summary(self) -> str:
        filled = sum(1 for t in self.tables if t.rows)
        lines = [f"{filled}/{len(self.tables)} tables with data; report at {self.out_dir / 'report.html'}"]
        lines += [f"  {t.title}: {t.note}" for t in self.tables if not t.rows]
        return "\n".join(lines)


def build_tables(sessions: Sequence[SessionData]) -> tuple[Table, ...]:
    """Every table of the report, in order."""
    first = sessions[0]
    return (
        analysis.positioning_table(first),
        analysis.positioning_summary(first),
        analysis.grasp_table(first),
        analysis.depth_imputation_table(first),
        analysis.imputation_method_summary(first),
        analysis.recognition_table(sessions),
        analysis.timing_table(first),
        analysis.health_table(first),
    )


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", title.lower()).strip("_")[:60]


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:g}"
    return str(value)


def _markdown(table: Table) -> str:
    lines = [f"## {table.title}", ""]
    if not table.rows:
        return "\n".join([*lines, f"_No data: {table.note}._", ""])
    lines.append("| " + " | ".join(table.columns) + " |")
    lines.append("|" + "---|" * len(table.columns))
    for r, row in enumerate(table.rows):
        cells = [f"**{_fmt(v)}**" if (r, c) in table.bold else _fmt(v) for c, v in enumerate(row)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join([*lines, ""])


def _html_table(table: Table) -> str:
    if not table.rows:
        return f"<h2>{html.escape(table.title)}</h2><p class='empty'>No data: {html.escape(table.note)}.</p>"
    head = "".join(f"<th>{html.escape(c)}</th>" for c in table.columns)
    body = []
    for r, row in enumerate(table.rows):
        cells = "".join(
            f"<td><b>{html.escape(_fmt(v))}</b></td>"
            if (r, c) in table.bold
            else f"<td>{html.escape(_fmt(v))}</td>"
            for c, v in enumerate(row)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<h2>{html.escape(table.title)}</h2><table><tr>{head}</tr>{''.join(body)}</table>"


def _plots(tables: Sequence[Table]) -> list[tuple[str, bytes]]:
    """PNG plots of the positioning and imputation errors (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: list[tuple[str, bytes]] = []
    by_title = {t.title: t for t in tables}
    pos = by_title.get("Positioning per placement (mm, base_link)")
    if pos is not None and pos.rows:
        fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
        labels = [f"P{r[0]}.{r[1]}" for r in pos.rows]
        for i, axis in enumerate("xyz"):
            ax.bar(
                [j + 0.25 * (i - 1) for j in range(len(labels))],
                [r[8 + i] for r in pos.rows],
                width=0.25,
                label=f"err {axis}",
            )
        ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
        ax.set_ylabel("measured − computed (mm)")
        ax.set_title("Positioning error per touch point")
        ax.legend(fontsize=7)
        out.append(("positioning_error.png", _png(fig)))
    imp = by_title.get("Imputation methods: average error")
    if imp is not None and imp.rows:
        fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
        ax.bar([r[0] for r in imp.rows], [r[2] for r in imp.rows])
        ax.set_ylabel("mean depth error (%)")
        ax.set_title("Depth imputation methods")
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        out.append(("imputation_error.png", _png(fig)))
    return out


def _png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    # No timestamps or software versions in the file: the same data gives the same bytes.
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_report(
    session: str, replays: Sequence[str] = (), *, out_dir: str | Path, show_progress: bool = False
) -> ReportResult:
    """Write ``report.md``, ``report.html`` (plots embedded) and one CSV per table."""
    paths = [Path(session), *(Path(r) for r in replays)]
    for p in paths:
        if not p.exists():
            msg = f"session {p} does not exist; pass recorded sessions (grasplog record) or replays (grasplog replay)"
            raise InputError(msg)
    from grasplog.progress import progress

    sessions = [
        analysis.load_session(p)
        for p in progress(
            paths, total=len(paths), desc="loading", unit="session", enabled=None if show_progress else False
        )
    ]
    tables = build_tables(sessions)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for t in tables:
        if not t.rows:
            continue
        path = out / f"{_slug(t.title)}.csv"
        with path.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(t.columns)
            writer.writerows([[_fmt(v) for v in row] for row in t.rows])
        files.append(path)
    plots = _plots(tables)
    for name, data in plots:
        (out / name).write_bytes(data)
        files.append(out / name)
    names = ", ".join(s.name for s in sessions)
    md = [f"# grasplog report: {names}", ""]
    md += [_markdown(t) for t in tables]
    md += [f"![{name}]({name})" for name, _ in plots]
    (out / "report.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    style = "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;margin-bottom:1.5em}td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}th{background:#eee}.empty{color:#a33}"
    imgs = "".join(
        f"<img alt='{n}' src='data:image/png;base64,{base64.b64encode(d).decode()}'/>" for n, d in plots
    )
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>grasplog report</title><style>{style}</style></head><body><h1>grasplog report: {html.escape(names)}</h1>{''.join(_html_table(t) for t in tables)}{imgs}</body></html>"
    (out / "report.html").write_text(page, encoding="utf-8")
    files += [out / "report.md", out / "report.html"]
    return ReportResult(out_dir=out, tables=tables, files=tuple(files))
