"""The golden diff: pair two sessions' messages, judge them by a policy, name the first divergence.

DESIGN.md §6: messages pair by topic and header stamp; each pair is compared under the
tolerance policy; the report counts, per topic, the pairs matched (in both), within
tolerance (identical bytes or every field within its rule), out of tolerance, missing
(golden only) and extra (candidate only), and names the **first divergence**: the
earliest stamp at which a topic is out (or missing, or extra), the stage that produced
it, the field, expected and actual values, the metric, and the most upstream stage
whose output already differed on that frame (by a single byte, within tolerance or not).

Identical pairs are recognised by a digest of their bytes and never decoded; only the
pairs that differ are decoded and compared field by field, so diffing a replay against
its golden costs little more than reading both.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

from grasplog.errors import InputError, TopicError
from grasplog.pipeline.registry import SLOTS
from grasplog.replay.compare import FieldResult, compare_values
from grasplog.replay.pairing import IndexedMessage, RawMessage, index_messages, pair_topic
from grasplog.replay.tolerances import TolerancePolicy, load_policy
from grasplog.topics import CATALOGUE, GROUND_TRUTH_PREFIX, decode

__all__ = [
    "ConfigDifference",
    "DiffReport",
    "Divergence",
    "TopicCounts",
    "config_differences",
    "diff_messages",
    "diff_sessions",
    "session_path",
    "stage_of",
]

#: Stages in data-flow order: inputs first, then the pipeline's slots.
STAGE_ORDER: Final = ("session", "calibration", "source", "arm", "operator", *SLOTS)
_NOT_UPSTREAM: Final = frozenset({"recorder", "ground_truth", "unknown"})

DivergenceKind = Literal["out", "missing", "extra"]


def stage_of(topic: str) -> str:
    """The stage that produces ``topic`` (``ground_truth`` for mirrors, ``unknown`` for foreign topics)."""
    if topic.startswith(GROUND_TRUTH_PREFIX + "/"):
        return "ground_truth"
    spec = CATALOGUE.get(topic)
    return spec.stage if spec is not None else "unknown"


def _stage_rank(stage: str) -> int:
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


# --------------------------------------------------------------------------- core

Fetch = Callable[[Sequence[IndexedMessage]], dict[tuple[str, int], bytes]]


def _pixel_of(value: Any) -> tuple[float, float] | None:
    center = getattr(value, "center_px", None)
    if center is not None:
        return float(center[0]), float(center[1])
    target = getattr(value, "target", None)
    if callable(target):
        grasp = target()
        if grasp is not None:
            return float(grasp.center_px[0]), float(grasp.center_px[1])
    return None


def _compare(
    index_g: Mapping[str, list[IndexedMessage]],
    index_c: Mapping[str, list[IndexedMessage]],
    *,
    policy: TolerancePolicy,
    fetch_golden: Fetch,
    fetch_candidate: Fetch,
) -> tuple[tuple[TopicCounts, ...], list[Divergence], list[Divergence], dict[int, list[tuple[int, str]]]]:
    topics = sorted(set(index_g) | set(index_c), key=lambda t: (_stage_rank(stage_of(t)), t))
    pairs = {t: pair_topic(t, index_g.get(t, ()), index_c.get(t, ())) for t in topics}
    # Pairs that differ by a byte, per frame stamp: the raw material of "upstream".
    differed: dict[int, list[tuple[int, str]]] = {}
    for t, p in pairs.items():
        rank = _stage_rank(stage_of(t))
        changed = [g.key.stamp_ns for g, c in p.matched if g.digest != c.digest]
        changed += [m.key.stamp_ns for m in (*p.missing, *p.extra)]
        for stamp in changed:
            differed.setdefault(stamp, []).append((rank, t))
    need_g: list[IndexedMessage] = []
    need_c: list[IndexedMessage] = []
    for t, p in pairs.items():
        if policy.compares_fields(t):
            for g, c in p.matched:
                if g.digest != c.digest:
                    need_g.append(g)
                    need_c.append(c)
    data_g = fetch_golden(need_g) if need_g else {}
    data_c = fetch_candidate(need_c) if need_c else {}
    counts: list[TopicCounts] = []
    outs: list[Divergence] = []
    drift: list[Divergence] = []
    for t in topics:
        p = pairs[t]
        stage = stage_of(t)
        topic_policy = policy.topic(t)
        if topic_policy.ignore:
            counts.append(TopicCounts(topic=t, stage=stage, ignored=True))
            continue
        identical = within = out = 0
        for g, c in p.matched:
            if g.digest == c.digest:
                identical += 1
                within += 1
                continue
            if not policy.compares_fields(t):
                out += 1
                outs.append(
                    Divergence(
                        stamp_ns=g.key.stamp_ns,
                        log_time_ns=g.log_time_ns,
                        topic=t,
                        stage=stage,
                        kind="out",
                        field="bytes",
                        metric="exact",
                        measure=1.0,
                        expected=f"{g.size} bytes",
                        actual=f"{c.size} bytes",
                    )
                )
                continue
            expected = _decode(t, data_g[(t, g.position)], g.msgtype, side="golden")
            actual = _decode(t, data_c[(t, c.position)], c.msgtype, side="candidate")
            results = compare_values(t, expected, actual, policy)
            bad = [r for r in results if not r.within]
            div = _divergence(t, stage=stage, g=g, results=results, bad=bad, pixel=_pixel_of(expected))
            if bad:
                out += 1
                outs.append(div)
            else:
                within += 1
                drift.append(div)
        outs.extend(
            Divergence(
                m.key.stamp_ns, m.log_time_ns, t, stage, "missing", expected="a message", actual="none"
            )
            for m in p.missing
        )
        outs.extend(
            Divergence(m.key.stamp_ns, m.log_time_ns, t, stage, "extra", expected="none", actual="a message")
            for m in p.extra
        )
        counts.append(
            TopicCounts(
                topic=t,
                stage=stage,
                matched=len(p.matched),
                identical=identical,
                within=within,
                out=out,
                missing=len(p.missing),
                extra=len(p.extra),
            )
        )
    return tuple(counts), outs, drift, differed


def _decode(topic: str, data: bytes, msgtype: str, *, side: str) -> Any:
    try:
        return decode(topic, data, msgtype=msgtype)
    except TopicError as err:
        msg = f"the {side} session holds an undecodable {topic} message ({err}); it cannot be diffed"
        raise InputError(msg) from err


def _divergence(
    topic: str,
    *,
    stage: str,
    g: IndexedMessage,
    results: Sequence[FieldResult],
    bad: Sequence[FieldResult],
    pixel: tuple[float, float] | None,
) -> Divergence:
    changed = [r for r in results if r.measure != (1.0 if r.rule.kind in ("iou", "cornell") else 0.0)]
    first = bad[0] if bad else (changed[0] if changed else (results[0] if results else None))
    return Divergence(
        stamp_ns=g.key.stamp_ns,
        log_time_ns=g.log_time_ns,
        topic=topic,
        stage=stage,
        kind="out",
        field=first.field if first else "",
        metric=first.metric if first else "",
        measure=first.measure if first else float("nan"),
        expected=first.expected if first else "",
        actual=first.actual if first else "",
        pixel_uv=pixel,
        fields=tuple(r.field for r in (bad or changed)),
    )


def _with_upstream(d: Divergence, differed: Mapping[int, list[tuple[int, str]]]) -> Divergence:
    candidates = [(rank, t) for rank, t in differed.get(d.stamp_ns, []) if stage_of(t) not in _NOT_UPSTREAM]
    rank, topic = min(candidates, default=(_stage_rank(d.stage), d.topic))
    if rank > _stage_rank(d.stage):
        topic = d.topic
    return Divergence(
        **{
            **{f: getattr(d, f) for f in Divergence.__dataclass_fields__},
            "upstream_stage": stage_of(topic),
            "upstream_topic": topic,
        }
    )


def _sort_key(d: Divergence) -> tuple[int, int, str, str]:
    return (d.stamp_ns, _stage_rank(d.stage), d.topic, d.field)


def _report(
    index_g: Mapping[str, list[IndexedMessage]],
    index_c: Mapping[str, list[IndexedMessage]],
    *,
    policy: TolerancePolicy,
    fetch_golden: Fetch,
    fetch_candidate: Fetch,
    golden_path: str,
    candidate_path: str,
    configs: tuple[ConfigDifference, ...],
) -> DiffReport:
    counts, outs, drift, differed = _compare(
        index_g, index_c, policy=policy, fetch_golden=fetch_golden, fetch_candidate=fetch_candidate
    )
    outs_sorted = tuple(sorted((_with_upstream(d, differed) for d in outs), key=_sort_key))
    drift_sorted = tuple(sorted((_with_upstream(d, differed) for d in drift), key=_sort_key))
    return DiffReport(
        golden_path=golden_path,
        candidate_path=candidate_path,
        policy_source=policy.source,
        topics=counts,
        divergences=outs_sorted,
        first_divergence=outs_sorted[0] if outs_sorted else None,
        config_differences=configs,
        drift=drift_sorted,
    )


def _policy(tolerances: str | Path | TolerancePolicy | None) -> TolerancePolicy:
    return tolerances if isinstance(tolerances, TolerancePolicy) else load_policy(tolerances)


def diff_messages(
    golden: Iterable[RawMessage],
    candidate: Iterable[RawMessage],
    *,
    tolerances: str | Path | TolerancePolicy | None = None,
    golden_config: Mapping[str, Any] | None = None,
    candidate_config: Mapping[str, Any] | None = None,
    golden_path: str = "",
    candidate_path: str = "",
) -> DiffReport:
    """Diff two message streams held in memory (each in log order)."""
    policy = _policy(tolerances)
    g_list, c_list = list(golden), list(candidate)
    index_g, index_c = index_messages(g_list), index_messages(c_list)

    def fetcher(messages: list[RawMessage]) -> Fetch:
        by_pos: dict[tuple[str, int], bytes] = {}
        counters: dict[str, int] = {}
        for m in messages:
            n = counters.get(m.topic, 0)
            counters[m.topic] = n + 1
            by_pos[(m.topic, n)] = bytes(m.data)
        return lambda need: {(n.key.topic, n.position): by_pos[(n.key.topic, n.position)] for n in need}

    return _report(
        index_g,
        index_c,
        policy=policy,
        fetch_golden=fetcher(g_list),
        fetch_candidate=fetcher(c_list),
        golden_path=golden_path,
        candidate_path=candidate_path,
        configs=config_differences(golden_config, candidate_config),
    )


def _open(path: str | Path, role: str) -> Any:
    from grasplog.replay.reader import SessionReader

    p = session_path(path)
    if not p.is_file():
        msg = f"the {role} session {p} does not exist; pass an .mcap session (or a golden folder holding golden.mcap)"
        raise InputError(msg)
    return SessionReader(p)


def _session_fetcher(reader: Any) -> Fetch:
    def fetch(need: Sequence[IndexedMessage]) -> dict[tuple[str, int], bytes]:
        wanted: dict[str, set[int]] = {}
        for n in need:
            wanted.setdefault(n.key.topic, set()).add(n.position)
        counters: dict[str, int] = {}
        out: dict[tuple[str, int], bytes] = {}
        for m in reader.messages(topics=sorted(wanted), decode=False):
            position = counters.get(m.topic, 0)
            counters[m.topic] = position + 1
            if position in wanted[m.topic]:
                out[(m.topic, position)] = bytes(m.data)
        return out

    return fetch


def diff_sessions(
    golden: str | Path,
    candidate: str | Path,
    *,
    tolerances: str | Path | TolerancePolicy | None = None,
) -> DiffReport:
    """Diff a candidate session against a golden session (or golden folder) under a policy.

    ``tolerances`` is a TOML policy file laid over the defaults (None = the defaults).
    Raises InputError (exit 2) when a session is unusable.
    """
    policy = _policy(tolerances)
    reader_g = _open(golden, "golden")
    reader_c = _open(candidate, "candidate")
    try:
        index_g = index_messages(reader_g.messages(decode=False))
        index_c = index_messages(reader_c.messages(decode=False))
        configs = config_differences(reader_g.pipeline_config(), reader_c.pipeline_config())
        return _report(
            index_g,
            index_c,
            policy=policy,
            fetch_golden=_session_fetcher(reader_g),
            fetch_candidate=_session_fetcher(reader_c),
            golden_path=str(session_path(golden)),
            candidate_path=str(session_path(candidate)),
            configs=configs,
        )
    finally:
        for r in (reader_g, reader_c):
            close = getattr(r, "close", None)
            if callable(close):
                close()


def session_path(path: str | Path) -> Path:
    """The session file of a path that names a file, or a golden folder holding ``golden.mcap``."""
    p = Path(path)
    return p / "golden.mcap" if p.is_dir() else p
