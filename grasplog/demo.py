"""The full loop on the demo scenario: record, replay, diff, report, view.

``make demo`` runs ``grasplog demo --out demo-out``; every step is a library call that
the CLI also exposes, so the printed commands can be rerun one by one.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["run_demo"]


def run_demo(out_dir: Path, *, seed: int = 0, show_progress: bool = True) -> str:
    """Record the demo scenario, replay and diff it, write the report and the .rrd.

    Returns the lines that tell the user where each artefact is.
    """
    from grasplog.pipeline.config import default_config
    from grasplog.recorder.live import RecordOptions, record
    from grasplog.replay.diff import diff_sessions
    from grasplog.replay.engine import ReplayOptions, replay_session
    from grasplog.replay.report import write_report
    from grasplog.view.session import view_session

    out_dir.mkdir(parents=True, exist_ok=True)
    session = out_dir / "demo.mcap"
    replay = out_dir / "replay.mcap"
    report_dir = out_dir / "report"
    rrd = out_dir / "demo.rrd"

    lines = [f"grasplog demo → {out_dir}/"]
    recorded = record(
        RecordOptions(
            output=session,
            demo=True,
            source="synthetic",
            arm="tm5_900",
            camera_mount="fixed",
            seed=seed,
            color_encoding="raw",
            duration_s=None,
            config=default_config(),
            show_progress=show_progress,
        )
    )
    lines.append(f"  recorded  {session}  ({recorded.summary()})")
    replayed = replay_session(
        ReplayOptions(
            session=session,
            output=replay,
            config_file=None,
            assignments=(),
            segmenter=None,
            all_frames=False,
            check=False,
            tolerances=None,
            show_progress=show_progress,
        )
    )
    lines.append(f"  replayed  {replay}  ({replayed.summary().splitlines()[0]})")
    diff = diff_sessions(session, replay, tolerances=None)
    verdict = "identical within tolerance" if diff.ok else "DIFFERS"
    lines.append(f"  diff      {verdict}: grasplog diff {session} {replay}")
    report = write_report(str(session), [str(replay)], out_dir=str(report_dir), show_progress=show_progress)
    lines.append(f"  report    {report_dir}/report.html  ({report.summary().splitlines()[0]})")
    lines.append(f"  rerun     {view_session(str(session), mode='save', save_path=str(rrd))}")
    lines.append(f"open the recording with: rerun {rrd}")
    return "\n".join(lines)
