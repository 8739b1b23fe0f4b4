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

import bisect
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from grasplog.errors import InputError, TopicError
from grasplog.replay.compare import FieldResult, compare_values
from grasplog.replay.diff_report import (
    ConfigDifference,
    DiffReport,
    Divergence,
    TopicCounts,
    config_differences,
    model_differences,
    stage_of,
    stage_rank,
)
from grasplog.replay.pairing import IndexedMessage, RawMessage, index_messages, pair_topic
from grasplog.replay.tolerances import TolerancePolicy, load_policy
from grasplog.topics import (
    BACKGROUND,
    COLOR_COMPRESSED,
    COLOR_IMAGE,
    DEPTH_IMAGE,
    JOINT_STATES,
    decode,
)

__all__ = [
    "ConfigDifference",
    "DiffReport",
    "Divergence",
    "TopicCounts",
    "config_differences",
    "diff_messages",
    "diff_sessions",
    "golden_policy_path",
    "model_differences",
    "session_path",
    "stage_of",
]

_NOT_UPSTREAM: Final = frozenset({"recorder", "ground_truth", "unknown"})
#: Inputs the replay pairs with colour frames of other stamps.
_PAIRED_INPUTS: Final = frozenset({DEPTH_IMAGE, JOINT_STATES, BACKGROUND})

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
    topics = sorted(set(index_g) | set(index_c), key=lambda t: (stage_rank(stage_of(t)), t))
    pairs = {t: pair_topic(t, index_g.get(t, ()), index_c.get(t, ())) for t in topics}
    # Pairs that differ by a byte, per frame stamp: the raw material of "upstream".
    differed: dict[int, list[tuple[int, str]]] = {}
    frames = _color_frames(index_g) or _color_frames(index_c)
    for t, p in pairs.items():
        rank = stage_rank(stage_of(t))
        changed = [g for g, c in p.matched if g.digest != c.digest]
        changed += [*p.missing, *p.extra]
        if t in _PAIRED_INPUTS:
            # a depth frame or arm state belongs to the colour frames the replay pairs it with
            stamps = _frames_fed(t, changed, index_g.get(t) or index_c.get(t) or [], frames)
        else:
            stamps = [m.key.stamp_ns for m in changed]
        for stamp in stamps:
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
                        expected=f"{g.size} bytes, sha256 {g.digest.hex()[:12]}",
                        actual=f"{c.size} bytes, sha256 {c.digest.hex()[:12]}",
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


def _color_frames(index: Mapping[str, list[IndexedMessage]]) -> list[tuple[int, int]]:
    """(log time, stamp) of the colour frames, in log order."""
    for topic in (COLOR_IMAGE, COLOR_COMPRESSED):
        if topic in index:
            return [(m.log_time_ns, m.key.stamp_ns) for m in index[topic]]
    return []


def _frames_fed(
    topic: str,
    changed: Sequence[IndexedMessage],
    stream: Sequence[IndexedMessage],
    frames: Sequence[tuple[int, int]],
) -> list[int]:
    """Stamps of the colour frames that the changed messages of an input topic were paired with.

    Depth pairs by nearest stamp (ties to the earlier); arm states and background plates
    by the latest log time not after the frame's (DESIGN.md §6).
    """
    if not changed:
        return []
    wanted = {(m.key, m.log_time_ns) for m in changed}
    out = [m.key.stamp_ns for m in changed]  # a frame of the same stamp, if any
    if topic == DEPTH_IMAGE:
        stamps = sorted({m.key.stamp_ns for m in stream} | {m.key.stamp_ns for m in changed})
        changed_stamps = {m.key.stamp_ns for m in changed}
        for _, frame_stamp in frames:
            i = bisect.bisect_left(stamps, frame_stamp)
            near = stamps[max(0, i - 1) : i + 1]  # the last stamp before and the first at or after
            best = near[-1] if len(near) == 2 and near[-1] - frame_stamp < frame_stamp - near[0] else near[0]
            if best in changed_stamps:
                out.append(frame_stamp)
        return out
    logs = sorted({m.log_time_ns for m in stream} | {m.log_time_ns for m in changed})
    changed_logs = {log for _, log in wanted}
    for frame_log, frame_stamp in frames:
        i = bisect.bisect_right(logs, frame_log) - 1
        if i >= 0 and logs[i] in changed_logs:
            out.append(frame_stamp)
    return out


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
    rank, topic = min(candidates, default=(stage_rank(d.stage), d.topic))
    if rank > stage_rank(d.stage):
        topic = d.topic
    return Divergence(
        **{
            **{f: getattr(d, f) for f in Divergence.__dataclass_fields__},
            "upstream_stage": stage_of(topic),
            "upstream_topic": topic,
        }
    )


def _sort_key(d: Divergence) -> tuple[int, int, str, str]:
    return (d.stamp_ns, stage_rank(d.stage), d.topic, d.field)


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

    ``tolerances`` is a TOML policy file laid over the defaults; None takes the golden's
    own ``tolerances.toml`` (a golden folder's, or ``NAME.tolerances.toml`` beside
    ``NAME.mcap``) when it has one, else the defaults. Raises InputError (exit 2) when a
    session is unusable.
    """
    policy = _policy(tolerances if tolerances is not None else golden_policy_path(golden))
    reader_g = _open(golden, "golden")
    reader_c = _open(candidate, "candidate")
    try:
        index_g = index_messages(reader_g.messages(decode=False))
        index_c = index_messages(reader_c.messages(decode=False))
        configs = config_differences(reader_g.pipeline_config(), reader_c.pipeline_config())
        configs += model_differences(
            reader_g.metadata().get("grasplog.models"), reader_c.metadata().get("grasplog.models")
        )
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


def golden_policy_path(golden: str | Path) -> Path | None:
    """The tolerance policy stored with a golden, or None."""
    p = Path(golden)
    own = p / "tolerances.toml" if p.is_dir() else p.with_suffix(".tolerances.toml")
    return own if own.is_file() else None


def session_path(path: str | Path) -> Path:
    """The session file of a path that names a file, or a golden folder holding ``golden.mcap``."""
    p = Path(path)
    return p / "golden.mcap" if p.is_dir() else p
