"""``grasplog report``: the papers' tables, plots, CSV and a self-contained HTML page.

The first session is the recording; the others (replays, or sessions of another
segmenter or config) add one column group each to the recognition table, as Mask R-CNN
against YOLOv7 in seed 002, and their latency to the timing table.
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
from grasplog.replay import analysis, analysis_perception
from grasplog.replay.analysis import SessionData, Table

__all__ = ["ReportResult", "Section", "build_sections", "write_report"]


@dataclass(frozen=True, slots=True)
class Section:
    """A report section: a heading, what it reproduces, its tables."""

    heading: str
    source: str
    tables: tuple[Table, ...]


@dataclass(frozen=True, slots=True)
class ReportResult:
    """Where the report went and what it holds."""

    out_dir: Path
    sections: tuple[Section, ...]
    files: tuple[Path, ...]

    @property
    def tables(self) -> tuple[Table, ...]:
        return tuple(t for s in self.sections for t in s.tables)

    def table(self, title_prefix: str) -> Table:
        """The first table whose title starts with ``title_prefix``."""
        for t in self.tables:
            if t.title.startswith(title_prefix):
                return t
        msg = f"the report has no table titled {title_prefix!r}...; tables: {', '.join(t.title for t in self.tables)}"
        raise KeyError(msg)

    def summary(self) -> str:
        filled = sum(1 for t in self.tables if t.rows)
        lines = [f"{filled}/{len(self.tables)} tables with data; report at {self.out_dir / 'report.html'}"]
        lines += [f"  no data for {t.title}: {t.note}" for t in self.tables if not t.rows]
        return "\n".join(lines)


def build_sections(sessions: Sequence[SessionData]) -> tuple[Section, ...]:
    """Every section of the report, in order (the first session is the recording)."""
    first = sessions[0]
    return (
        Section(
            "Positioning",
            "seed 000 §III.A, Tables 2-4",
            (analysis.positioning_table(first), analysis.positioning_summary(first)),
        ),
        Section(
            "Touch points and grasps",
            "seed 000 §III.B-C, Tables 5-15",
            (analysis.grasp_table(first), analysis.grasp_summary(first)),
        ),
        Section(
            "Depth imputation",
            "seed 002 §3.2, Table 5",
            (
                analysis_perception.depth_imputation_table(first),
                analysis_perception.imputation_method_summary(first),
            ),
        ),
        Section("Recognition", "seed 002 Tables 2 and 4", (analysis_perception.recognition_table(sessions),)),
        Section(
            "Timing and health",
            "grasplog.timing, grasplog.health",
            (analysis_perception.timing_table(sessions), analysis_perception.health_table(first)),
        ),
    )


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", title.lower()).strip("_")[:60]


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:g}"
    return str(value)


def _cell(value: Any) -> str:
    return _fmt(value).replace("|", "\\|")


def _markdown(table: Table) -> str:
    lines = [f"### {table.title}", ""]
    if not table.rows:
        return "\n".join([*lines, f"_No data: {table.note}._", ""])
    lines.append("| " + " | ".join(_cell(c) for c in table.columns) + " |")
    lines.append("|" + "---|" * len(table.columns))
    for r, row in enumerate(table.rows):
        cells = [
            f"**{_cell(v)}**" if (r, c) in table.bold and _fmt(v) else _cell(v) for c, v in enumerate(row)
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join([*lines, ""])


def _html_table(table: Table) -> str:
    title = f"<h3>{html.escape(table.title)}</h3>"
    if not table.rows:
        return f"{title}<p class='empty'>No data: {html.escape(table.note)}.</p>"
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
    return f"{title}<table><tr>{head}</tr>{''.join(body)}</table>"


# --------------------------------------------------------------------------- plots


def _column(table: Table, name: str) -> list[Any]:
    i = table.columns.index(name)
    return [row[i] for row in table.rows]


def _finite(values: Sequence[Any]) -> bool:
    return any(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _plots(sections: Sequence[Section]) -> dict[str, list[tuple[str, bytes]]]:
    """PNG plots per section heading (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: dict[str, list[tuple[str, bytes]]] = {}
    by_title = {t.title: t for s in sections for t in s.tables}

    pos = by_title.get("Positioning per placement (mm, base_link)")
    if pos is not None and pos.rows:
        fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
        labels = [f"P{p}.{q}" for p, q in zip(_column(pos, "placement"), _column(pos, "point"), strict=True)]
        for i, axis in enumerate("xyz"):
            values = [float(v) for v in _column(pos, f"err {axis}")]
            ax.bar([j + 0.25 * (i - 1) for j in range(len(labels))], values, width=0.25, label=f"err {axis}")
        ax.plot(range(len(labels)), [float(v) for v in _column(pos, "err")], "k.", label="|err|")
        ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
        ax.set_ylabel("measured − computed (mm)")
        ax.set_title("Positioning error per touch point")
        ax.legend(fontsize=7)
        out.setdefault("Positioning", []).append(("positioning_error.png", _png(fig)))
        fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
        placements = _column(pos, "placement")
        for p in sorted(set(placements)):
            idx = [i for i, q in enumerate(placements) if q == p]
            cx, cy = (_column(pos, f"computed {a}") for a in "xy")
            mx, my = (_column(pos, f"measured {a}") for a in "xy")
            (line,) = ax.plot(
                [cx[i] for i in idx], [cy[i] for i in idx], "o", mfc="none", label=f"P{p} computed"
            )
            ax.plot(
                [mx[i] for i in idx],
                [my[i] for i in idx],
                "x",
                color=line.get_color(),
                label=f"P{p} measured",
            )
        ax.set_xlabel("x (mm, base_link)")
        ax.set_ylabel("y (mm, base_link)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("Touched points per placement")
        ax.legend(fontsize=6, ncol=2)
        out["Positioning"].append(("positioning_points.png", _png(fig)))

    grasps = by_title.get("Grasps per object (mm)")
    if grasps is not None and grasps.rows and _finite(_column(grasps, "mean err")):
        fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
        names = [str(v) for v in _column(grasps, "object")]
        ax.bar(names, [float(v) if _finite([v]) else 0.0 for v in _column(grasps, "mean err")], label="mean")
        ax.plot(
            names, [float(v) if _finite([v]) else 0.0 for v in _column(grasps, "max err")], "kv", label="max"
        )
        ax.set_ylabel("grasp point vs truth (mm)")
        ax.set_title("Grasp point error per object")
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        ax.legend(fontsize=7)
        out.setdefault("Touch points and grasps", []).append(("grasp_error.png", _png(fig)))

    imp = by_title.get("Imputation methods ranked by mean depth error")
    if imp is not None and imp.rows:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2), dpi=100)
        names = [str(v) for v in _column(imp, "method")]
        a1.bar(names, [float(v) for v in _column(imp, "mean err %")])
        a1.set_ylabel("mean depth error (%)")
        a1.set_yscale("log")
        a2.bar(names, [float(v) if _finite([v]) else 0.0 for v in _column(imp, "grasp point err mm")])
        a2.set_ylabel("grasp point error (mm)")
        a2.set_yscale("log")
        for a in (a1, a2):
            a.tick_params(axis="x", labelrotation=60, labelsize=7)
        fig.suptitle("Depth imputation methods")
        out.setdefault("Depth imputation", []).append(("imputation_error.png", _png(fig)))

    timing = by_title.get("Stage latency (ms)")
    if timing is not None and timing.rows:
        fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
        labels = [
            f"{s}\n{st}" for s, st in zip(_column(timing, "session"), _column(timing, "stage"), strict=True)
        ]
        values = [
            float(m) if _finite([m]) else float(md) if _finite([md]) else 0.0
            for m, md in zip(_column(timing, "mean"), _column(timing, "median"), strict=True)
        ]
        ax.bar(range(len(labels)), values)
        ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=6)
        ax.set_ylabel("latency (ms)")
        ax.set_title("Stage latency")
        out.setdefault("Timing and health", []).append(("stage_latency.png", _png(fig)))
    return out


def _png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    # No software version in the file: the same data gives the same bytes.
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


# --------------------------------------------------------------------------- writing

_STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:1400px}"
    "table{border-collapse:collapse;margin-bottom:1.5em}"
    "td,th{border:1px solid #bbb;padding:2px 6px;font-size:12px;text-align:right}"
    "th{background:#eee}td:first-child{text-align:left}.empty{color:#a33}.src{color:#666;font-size:13px}"
)


def write_report(
    session: str | Path,
    replays: Sequence[str | Path] = (),
    *,
    out_dir: str | Path,
    show_progress: bool = False,
) -> ReportResult:
    """Write ``report.md``, ``report.html`` (plots embedded) and one CSV per table into ``out_dir``.

    Raises InputError when a session does not exist or cannot be read.
    """
    from grasplog.errors import GrasplogError
    from grasplog.progress import progress

    paths = [Path(session), *(Path(r) for r in replays)]
    for p in paths:
        if not p.is_file():
            msg = f"session {p} does not exist; pass recorded sessions (grasplog record) or replays (grasplog replay)"
            raise InputError(msg)
    sessions = []
    for p in progress(
        paths, total=len(paths), desc="report", unit="session", enabled=None if show_progress else False
    ):
        try:
            sessions.append(analysis.load_session(p))
        except GrasplogError:
            raise
        except (OSError, ValueError) as err:
            msg = f"cannot read session {p} for the report: {err}; check it with `grasplog info {p}`"
            raise InputError(msg) from err
    sections = build_sections(sessions)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for t in (t for s in sections for t in s.tables):
        if not t.rows:
            continue
        path = out / f"{_slug(t.title)}.csv"
        with path.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(t.columns)
            writer.writerows([[_fmt(v) for v in row] for row in t.rows])
        files.append(path)
    plots = _plots(sections)
    for name, data in (item for items in plots.values() for item in items):
        (out / name).write_bytes(data)
        files.append(out / name)
    names = ", ".join(s.name for s in sessions)
    md = [f"# grasplog report: {names}", ""]
    page = [f"<h1>grasplog report: {html.escape(names)}</h1>"]
    for s in sections:
        md += [f"## {s.heading}", "", f"_{s.source}_", ""]
        md += [_markdown(t) for t in s.tables]
        md += [f"![{name}]({name})\n" for name, _ in plots.get(s.heading, [])]
        page.append(f"<h2>{html.escape(s.heading)}</h2><p class='src'>{html.escape(s.source)}</p>")
        page += [_html_table(t) for t in s.tables]
        page += [
            f"<p><img alt='{name}' src='data:image/png;base64,{base64.b64encode(data).decode()}'/></p>"
            for name, data in plots.get(s.heading, [])
        ]
    (out / "report.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    doc = (
        "<!doctype html><html><head><meta charset='utf-8'><title>grasplog report</title>"
        f"<style>{_STYLE}</style></head><body>{''.join(page)}</body></html>\n"
    )
    (out / "report.html").write_text(doc, encoding="utf-8")
    files += [out / "report.md", out / "report.html"]
    return ReportResult(out_dir=out, sections=sections, files=tuple(files))
