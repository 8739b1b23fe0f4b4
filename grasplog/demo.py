"""The full loop on the demo scenario: record, replay, diff, report, view.

``make demo`` runs ``grasplog demo --out demo-out``; every step is a library call that
the CLI also exposes, so the printed commands can be rerun one by one.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

__all__ = ["DEMO_FILES", "run_demo"]

#: The artefacts ``run_demo`` writes, relative to its output folder.
DEMO_FILES = ("demo.mcap", "replay.mcap", "report/report.html", "demo.rrd")


def run_demo(out_dir: str | Path, *, seed: int = 0, scenario: Any = None, show_progress: bool = True) -> str:
    """Record the demo scenario, replay and diff it, write the report and the .rrd.

    ``scenario`` (a :class:`grasplog.recorder.scenario.Scenario`) replaces the full demo
    scenario of ``seed``, for a quick run. A diff out of tolerance also gets a
    side-by-side ``diff.rrd`` with the first divergence marked. Returns the lines that
    tell the user where each artefact is.
    """
    from grasplog.pipeline.config import default_config
    from grasplog.recorder.live import record_scenario
    from grasplog.recorder.scenario import demo_scenario
    from grasplog.replay.diff import diff_sessions
    from grasplog.replay.engine import ReplayOptions, replay_session
    from grasplog.replay.report import write_report
    from grasplog.view.diffview import save_diff_view
    from grasplog.view.session import view_session

    wall0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    session, replay, report_dir, rrd = (out / f for f in ("demo.mcap", "replay.mcap", "report", "demo.rrd"))
    script = scenario if scenario is not None else demo_scenario(seed=seed)

    lines = [f"grasplog demo -> {out}/"]
    recorded = record_scenario(
        script, session, config=default_config(), show_progress=show_progress, demo=True
    )
    lines.append(
        f"  recorded  {session}  ({recorded.summary().splitlines()[0].removeprefix(f'wrote {session}: ')})"
    )
    replayed = replay_session(ReplayOptions(session=session, output=replay, show_progress=show_progress))
    lines.append(f"  replayed  {replay}  ({replayed.summary().splitlines()[0]})")
    diff = diff_sessions(session, replay)
    verdict = "identical" if diff.identical else "within tolerance" if diff.ok else "OUT OF TOLERANCE"
    lines.append(f"  diff      {verdict}  (grasplog diff {session} {replay})")
    if not diff.ok:
        lines.append(f"  diff view {save_diff_view(diff, out / 'diff.rrd')}  (first divergence marked)")
        if diff.first_divergence is not None:
            lines.append(f"            {diff.first_divergence.describe()}")
    drifted = [t for t in diff.topics if t.drifted and not t.ignored]
    if drifted:
        lines.append(
            "            bytes differ within tolerance on "
            + ", ".join(f"{t.topic} ({t.drifted} of {t.matched})" for t in drifted)
        )
    report = write_report(session, [replay], out_dir=report_dir, show_progress=show_progress)
    lines.append(
        f"  report    {report_dir / 'report.html'}  ({report.summary().splitlines()[0].split(';')[0]})"
    )
    lines.append(
        f"            {report_dir / 'report.md'} and {sum(p.suffix == '.csv' for p in report.files)} CSV tables"
    )
    lines.append(
        f"  rerun     {view_session(session, mode='save', save_path=rrd, show_progress=show_progress)}"
    )
    lines.append(f"done in {time.perf_counter() - wall0:.1f} s; open the recording with: rerun {rrd}")
    return "\n".join(lines)
