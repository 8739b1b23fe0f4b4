"""What a replay is asked for and what it reports (the types of :mod:`grasplog.replay.engine`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grasplog.pipeline.config import PipelineConfig
from grasplog.replay.diff_report import ConfigDifference, DiffReport
from grasplog.types import PipelineOutput

__all__ = ["ReplayOptions", "ReplayReport", "ReplayResult", "ReplayedMessage", "StageTiming"]


@dataclass(frozen=True, slots=True)
class ReplayOptions:
    """What ``grasplog replay`` asks for.

    Attributes:
        session: The session to replay.
        output: Where to write the replay; None writes ``<session>.replay.mcap`` next to
            the session, or a temporary file when ``check`` is set.
        config_file: A partial TOML config laid over the stored one.
        assignments: ``stage.param=value`` overrides (TOML-typed), highest precedence.
        segmenter: ``classical``, ``learned`` or ``torchscript:PATH``.
        all_frames: Run on every colour frame, not only those with recorded outputs.
        check: Diff the replay against the session's own recorded outputs.
        tolerances: Tolerance policy (TOML) for ``check``.
        show_progress: Show a progress bar (on a terminal).
    """

    session: Path
    output: Path | None = None
    config_file: str | None = None
    assignments: tuple[str, ...] = ()
    segmenter: str | None = None
    all_frames: bool = False
    check: bool = False
    tolerances: str | None = None
    show_progress: bool = False


@dataclass(frozen=True, slots=True)
class ReplayedMessage:
    """One message of a replay, in the replay's total order (bytes as written)."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    value: Any = None


@dataclass(frozen=True, slots=True)
class StageTiming:
    """Latency of one stage over a replay (ns)."""

    stage: str
    count: int
    total_ns: int
    max_ns: int

    @property
    def mean_ns(self) -> float:
        return self.total_ns / self.count if self.count else 0.0


@dataclass(frozen=True)
class ReplayResult:
    """What :meth:`ReplayEngine.run` did. ``messages`` is filled with ``keep_messages``."""

    source: str
    output: str
    frames_run: int
    color_frames: int
    input_sha256: str
    config: PipelineConfig
    source_config_sha256: str
    config_differences: tuple[ConfigDifference, ...]
    timing: tuple[StageTiming, ...]
    pipeline_ns: int
    messages: tuple[ReplayedMessage, ...] = ()
    outputs: tuple[PipelineOutput, ...] = ()


@dataclass(frozen=True)
class ReplayReport:
    """What ``grasplog replay`` prints: the replay, its config differences and the check."""

    result: ReplayResult
    diff: DiffReport | None = None
    kept_output: bool = True

    @property
    def ok(self) -> bool:
        """True unless a check ran and found the replay out of tolerance."""
        return self.diff is None or self.diff.ok

    def summary(self) -> str:
        r = self.result
        where = r.output if self.kept_output else "(temporary file, removed)"
        lines = [
            f"replayed {r.frames_run} of {r.color_frames} colour frames of {r.source} -> {where}",
            f"config {r.config.sha256()[:12]} (session {r.source_config_sha256[:12] or 'none stored'}), "
            f"input {r.input_sha256[:12]}",
        ]
        if r.frames_run == 0 and r.color_frames:
            lines.append("no frame has recorded pipeline outputs: pass --all to run on every colour frame")
        if r.config_differences:
            lines.append("config differs from the session's:")
            lines.extend(f"  {d.describe()}" for d in r.config_differences)
        if r.timing:
            stage_text = ", ".join(f"{t.stage} {t.mean_ns / 1e6:.1f}" for t in r.timing)
            lines.append(f"mean latency (ms): {stage_text}")
        if self.diff is not None:
            lines.append("")
            lines.append(self.diff.table())
        return "\n".join(lines)
