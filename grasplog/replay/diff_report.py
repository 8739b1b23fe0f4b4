"""The result of a golden diff: per-topic counts, divergences, config differences.

:class:`DiffReport` is what ``grasplog diff`` prints (``table``, ``to_json``) and what a
Rerun diff view reads (``golden_path``, ``candidate_path``, ``first_divergence`` with
its ``stamp_ns`` and ``pixel_uv``). Stages are ordered by data flow, inputs first.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Final, Literal

from grasplog.pipeline.registry import SLOTS
from grasplog.topics import CATALOGUE, GROUND_TRUTH_PREFIX

__all__ = [
    "STAGE_ORDER",
    "ConfigDifference",
    "DiffReport",
    "Divergence",
    "DivergenceKind",
    "TopicCounts",
    "config_differences",
    "model_differences",
    "stage_of",
    "stage_rank",
]

#: Stages in data-flow order: inputs first, then the pipeline's slots.
STAGE_ORDER: Final = ("session", "calibration", "source", "arm", "operator", *SLOTS)

DivergenceKind = Literal["out", "missing", "extra"]


def stage_of(topic: str) -> str:
    """The stage that produces ``topic`` (``ground_truth`` for mirrors, ``unknown`` for foreign topics)."""
    if topic.startswith(GROUND_TRUTH_PREFIX + "/"):
        return "ground_truth"
    spec = CATALOGUE.get(topic)
    return spec.stage if spec is not None else "unknown"


def stage_rank(stage: str) -> int:
    """Position of ``stage`` in :data:`STAGE_ORDER` (unknown stages last)."""
    return STAGE_ORDER.index(stage) if stage in STAGE_ORDER else len(STAGE_ORDER)


@dataclass(frozen=True, slots=True)
class TopicCounts:
    """One topic's tally. ``identical`` pairs are byte-equal; ``drifted`` = within - identical."""

    topic: str
    stage: str
    matched: int = 0
    identical: int = 0
    within: int = 0
    out: int = 0
    missing: int = 0
    extra: int = 0
    ignored: bool = False

    @property
    def drifted(self) -> int:
        """Pairs that differ in bytes yet are within tolerance."""
        return self.within - self.identical

    @property
    def ok(self) -> bool:
        return self.ignored or (self.out == 0 and self.missing == 0 and self.extra == 0)


@dataclass(frozen=True, slots=True)
class Divergence:
    """A message out of tolerance, missing or extra.

    Attributes:
        stamp_ns: The header stamp (ns) the pair shares: the frame it belongs to.
        log_time_ns: The golden's log time (the candidate's for an extra message).
        topic, stage: Where it happened.
        kind: ``out``, ``missing`` or ``extra``.
        field, metric, measure: The first field out of tolerance, its rule and the
            measured difference in the rule's unit ('' / nan for missing and extra).
        expected, actual: Both values, as short text.
        upstream_stage, upstream_topic: The most upstream stage (and its topic) whose
            message already differed on this frame; the divergent stage itself when
            nothing upstream differed.
        pixel_uv: An image point to mark (a detection's or grasp's centre), or None.
        fields: Every field out of tolerance in this message.
    """

    stamp_ns: int
    log_time_ns: int
    topic: str
    stage: str
    kind: DivergenceKind
    field: str = ""
    metric: str = ""
    measure: float = float("nan")
    expected: str = ""
    actual: str = ""
    upstream_stage: str = ""
    upstream_topic: str = ""
    pixel_uv: tuple[float, float] | None = None
    fields: tuple[str, ...] = ()

    def describe(self) -> str:
        """One line for people."""
        head = f"t={self.stamp_ns} ns {self.topic} (stage {self.stage})"
        if self.kind == "missing":
            body = "missing from the candidate"
        elif self.kind == "extra":
            body = "extra in the candidate (not in the golden)"
        else:
            body = f"{self.field}: expected {self.expected}, got {self.actual} [{self.metric}, measured {self.measure:.4g}]"
        return f"{head}: {body}; first differing stage on this frame: {self.upstream_stage} ({self.upstream_topic})"


@dataclass(frozen=True, slots=True)
class ConfigDifference:
    """One key of the resolved pipeline config that differs: ``pipeline.threads``, ``refine.kernel_px``."""

    key: str
    golden: Any
    candidate: Any

    def describe(self) -> str:
        note = (
            " (outputs are bit-identical only at one thread count)" if self.key == "pipeline.threads" else ""
        )
        return f"{self.key}: golden {self.golden!r}, candidate {self.candidate!r}{note}"


@dataclass(frozen=True)
class DiffReport:
    """The result of comparing a candidate with a golden.

    ``golden_path`` and ``candidate_path`` name the sessions ('' for in-memory diffs);
    a Rerun diff view opens both and marks ``first_divergence`` (its ``stamp_ns``).
    """

    golden_path: str
    candidate_path: str
    policy_source: str
    topics: tuple[TopicCounts, ...]
    divergences: tuple[Divergence, ...]
    first_divergence: Divergence | None
    config_differences: tuple[ConfigDifference, ...] = ()
    drift: tuple[Divergence, ...] = field(default=())

    @property
    def ok(self) -> bool:
        """True when every compared topic is within tolerance with nothing missing or extra."""
        return all(t.ok for t in self.topics)

    @property
    def drifted(self) -> bool:
        """True when some pair differs in bytes while staying within tolerance."""
        return any(t.drifted for t in self.topics if not t.ignored)

    @property
    def identical(self) -> bool:
        """True when every compared pair is byte-identical and nothing is missing or extra."""
        return self.ok and not self.drifted

    def table(self) -> str:
        """The per-topic table, config differences and the first divergence, as text."""
        rows = [("topic", "stage", "matched", "within", "out", "missing", "extra", "drifted")]
        for t in self.topics:
            if t.ignored:
                rows.append((t.topic, t.stage, "-", "-", "-", "-", "-", "ignored"))
                continue
            rows.append(
                (
                    t.topic,
                    t.stage,
                    str(t.matched),
                    str(t.within),
                    str(t.out),
                    str(t.missing),
                    str(t.extra),
                    str(t.drifted),
                )
            )
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = [
            "  ".join(
                cell.ljust(w) if i < 2 else cell.rjust(w)
                for i, (cell, w) in enumerate(zip(r, widths, strict=True))
            )
            for r in rows
        ]
        lines.insert(1, "  ".join("-" * w for w in widths))
        if self.config_differences:
            lines.append("")
            lines.append("config differences:")
            lines.extend(f"  {d.describe()}" for d in self.config_differences)
        lines.append("")
        if self.first_divergence is None:
            verdict = "identical" if self.identical else "within tolerance (drifted)"
            lines.append(f"no divergence: {verdict} (policy: {self.policy_source})")
        else:
            lines.append(f"first divergence: {self.first_divergence.describe()}")
            lines.append(f"{len(self.divergences)} message(s) diverge (policy: {self.policy_source})")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Everything in the report as plain data (JSON-ready)."""

        def topic_row(t: TopicCounts) -> dict[str, Any]:
            return {**asdict(t), "drifted": t.drifted, "ok": t.ok}

        return {
            "golden": self.golden_path,
            "candidate": self.candidate_path,
            "policy": self.policy_source,
            "ok": self.ok,
            "identical": self.identical,
            "topics": [topic_row(t) for t in self.topics],
            "first_divergence": None if self.first_divergence is None else _div_dict(self.first_divergence),
            "divergences": [_div_dict(d) for d in self.divergences],
            "drift": [_div_dict(d) for d in self.drift],
            "config_differences": [asdict(d) for d in self.config_differences],
        }

    def to_json(self) -> str:
        """The report as JSON (sorted keys; NaN measures as null)."""
        return json.dumps(self.to_dict(), sort_keys=True, indent=2)


def _div_dict(d: Divergence) -> dict[str, Any]:
    out = asdict(d)
    if out["measure"] != out["measure"] or out["measure"] in (float("inf"), float("-inf")):
        out["measure"] = None if out["measure"] != out["measure"] else str(out["measure"])
    out["pixel_uv"] = None if d.pixel_uv is None else list(d.pixel_uv)
    out["fields"] = list(d.fields)
    return out


# --------------------------------------------------------------------------- config


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k in sorted(value):
            _flatten(f"{prefix}.{k}" if prefix else str(k), value[k], out)
    else:
        out[prefix] = value


def model_differences(
    golden: Mapping[str, str] | None, candidate: Mapping[str, str] | None
) -> tuple[ConfigDifference, ...]:
    """Every model (``grasplog.models``: name → sha256) one session used and the other did
    not, or used with other bytes: the same config can name another table or weights file
    (``classify.confusion = "auto"``, a weights path rewritten)."""
    golden, candidate = golden or {}, candidate or {}
    return tuple(
        ConfigDifference(
            f"grasplog.models.{name}",
            golden.get(name, "absent")[:12] if name in golden else "absent",
            candidate.get(name, "absent")[:12] if name in candidate else "absent",
        )
        for name in sorted(set(golden) | set(candidate))
        if golden.get(name) != candidate.get(name)
    )


def config_differences(
    golden: Mapping[str, Any] | None, candidate: Mapping[str, Any] | None
) -> tuple[ConfigDifference, ...]:
    """Every key where two resolved pipeline configs (``PipelineConfig.as_dict``) differ."""
    if golden is None or candidate is None:
        if golden is None and candidate is None:
            return ()
        return (
            ConfigDifference(
                "grasplog.pipeline",
                "absent" if golden is None else "present",
                "absent" if candidate is None else "present",
            ),
        )
    flat_g: dict[str, Any] = {}
    flat_c: dict[str, Any] = {}
    _flatten("", golden, flat_g)
    _flatten("", candidate, flat_c)
    missing = object()
    return tuple(
        ConfigDifference(k, flat_g.get(k, "absent"), flat_c.get(k, "absent"))
        for k in sorted(set(flat_g) | set(flat_c))
        if flat_g.get(k, missing) != flat_c.get(k, missing)
    )
