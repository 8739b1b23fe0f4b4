"""The diff is sharp: it names the stage that changed, not one upstream or downstream of it.

Two sets: the replaytest stages (every run, exact control over what changes) and the
real default pipeline replaying the shipped goldens (the morphology kernel of refine
and the imputation method of depth, as the issue asks).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from grasplog import topics
from grasplog.pipeline.config import apply_overrides
from grasplog.replay.diff import diff_messages, diff_sessions
from grasplog.replay.engine import ReplayEngine, ReplayResult
from grasplog.replay.reader import SessionReader

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
UPSTREAM_OF_REFINE = (topics.INSTANCES, topics.DETECTIONS)
UPSTREAM_OF_DEPTH = (topics.INSTANCES, topics.DETECTIONS, topics.REFINED)


def _run(session: Path, out: Path, *assignments: str) -> ReplayResult:
    with ReplayEngine(session, assignments=assignments) as engine:
        return engine.run(out, keep_messages=True)


def _run_current(session: Path, out: Path, *assignments: str) -> ReplayResult:
    """Replay with today's stage defaults (the session's run settings kept), so the test
    is about the one change and not about a golden made before a stage's keys changed."""
    with SessionReader(session) as reader:
        stored = reader.pipeline_config() or {}
    config = apply_overrides({"pipeline": stored.get("pipeline", {})}, assignments=assignments)
    with ReplayEngine(session, config=config) as engine:
        return engine.run(out, keep_messages=True)


def _assert_only_from(report: object, stage: str, untouched: tuple[str, ...]) -> None:
    first = report.first_divergence  # type: ignore[attr-defined]
    assert first is not None, report.table()  # type: ignore[attr-defined]
    assert first.stage == stage, report.table()  # type: ignore[attr-defined]
    assert first.upstream_stage == stage
    counts = {t.topic: t for t in report.topics}  # type: ignore[attr-defined]
    for topic in untouched:
        assert counts[topic].identical == counts[topic].matched > 0, topic
    for d in report.divergences:  # type: ignore[attr-defined]
        assert d.upstream_stage == stage


@pytest.mark.parametrize(
    ("assignment", "stage", "untouched"),
    [
        ("refine.kernel_px=3", "refine", UPSTREAM_OF_REFINE),
        ("depth.method=mean", "depth", UPSTREAM_OF_DEPTH),
    ],
)
def test_a_changed_parameter_diverges_at_its_stage(
    session: Path, tmp_path: Path, assignment: str, stage: str, untouched: tuple[str, ...]
) -> None:
    _run(session, tmp_path / "r.mcap", assignment)
    _assert_only_from(diff_sessions(session, tmp_path / "r.mcap"), stage, untouched)


def test_a_dropped_message_is_reported_missing(session: Path, tmp_path: Path) -> None:
    result = _run(session, tmp_path / "r.mcap")
    dropped = next(i for i, m in enumerate(result.messages) if m.topic == topics.OBJECT_DEPTHS)
    candidate = [m for i, m in enumerate(result.messages) if i != dropped]
    report = diff_messages(result.messages, candidate)
    counts = {t.topic: t for t in report.topics}
    assert counts[topics.OBJECT_DEPTHS].missing == 1
    assert sum(t.missing for t in report.topics) == 1
    assert report.first_divergence is not None
    assert report.first_divergence.kind == "missing"
    assert report.first_divergence.topic == topics.OBJECT_DEPTHS


def test_a_change_within_tolerance_passes(session: Path, tmp_path: Path) -> None:
    _run(session, tmp_path / "r.mcap", "depth.method=mean")
    loose = tmp_path / "loose.toml"
    loose.write_text(
        '[topic."/perception/object_depths"]\nchosen_method = {ignore = true}\n'
        "depth_m = {abs_mm = 50}\nmethods = {abs_mm = 50}\n"
        '[topic."/grasp/candidates"]\ndepth_m = {abs_mm = 50}\n'
    )
    report = diff_sessions(session, tmp_path / "r.mcap", tolerances=loose)
    assert report.ok, report.table()
    assert report.drifted
    assert report.first_divergence is None


def test_byte_identical_replays_have_zero_differences(session: Path, tmp_path: Path) -> None:
    a = _run(session, tmp_path / "a.mcap")
    b = _run(session, tmp_path / "b.mcap")
    report = diff_sessions(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert report.identical
    assert report.divergences == ()
    assert report.drift == ()
    assert all(t.matched == t.identical for t in report.topics if not t.ignored)
    assert diff_messages(a.messages, b.messages).identical


# --------------------------------------------------------------------------- the real pipeline

GOLDENS = sorted(p for p in GOLDEN_DIR.glob("*/golden.mcap"))


@dataclass(frozen=True)
class Change:
    assignment: str
    stage: str
    topic: str
    untouched: tuple[str, ...]
    strict_rule: str  # holds the stage's own topic exact


REAL_CHANGES = (
    Change("refine.kernel_px=11", "refine", topics.REFINED, UPSTREAM_OF_REFINE, "ids = {exact = true}"),
    Change(
        'depth.method="skip"',
        "depth",
        topics.OBJECT_DEPTHS,
        UPSTREAM_OF_DEPTH,
        "depth_m = {abs_mm = 0.0}\nmethods = {abs_mm = 0.0}",
    ),
)


@pytest.fixture(scope="module")
def baselines() -> dict[Path, Path]:
    """One baseline replay per golden, shared by the changes tried on it."""
    return {}


@pytest.mark.parametrize("golden", GOLDENS, ids=[p.parent.name for p in GOLDENS])
@pytest.mark.parametrize("change", REAL_CHANGES, ids=["refine-kernel", "depth-imputation"])
def test_real_stages_diverge_where_they_changed(
    golden: Path, tmp_path: Path, change: Change, baselines: dict[Path, Path]
) -> None:
    # Diff against a fresh replay of the golden's input, so that the test is about the
    # change alone (test_goldens.py is the one that compares with the accepted outputs).
    base = baselines.get(golden)
    if base is None:
        base = baselines[golden] = tmp_path / "base.mcap"
        _run_current(golden, base)
    _run_current(golden, tmp_path / "r.mcap", change.assignment)
    # Under the defaults the change may stay within tolerance at its own stage (a wider
    # kernel barely moves a bottle's mask) and surface downstream: the divergence then
    # still names the changed stage as the first that differed, and nothing upstream moved.
    report = diff_sessions(base, tmp_path / "r.mcap")
    assert report.first_divergence is not None, report.table()
    assert report.first_divergence.upstream_stage == change.stage, report.table()
    counts = {t.topic: t for t in report.topics}
    for name in change.untouched:
        assert counts[name].identical == counts[name].matched > 0, name
    # With the changed stage's own topic held exact, the first divergence is that stage.
    strict = tmp_path / "strict.toml"
    strict.write_text(f'[topic."{change.topic}"]\n{change.strict_rule}\n')
    strict_report = diff_sessions(base, tmp_path / "r.mcap", tolerances=strict)
    _assert_only_from(strict_report, change.stage, change.untouched)


def test_goldens_exist_for_the_real_pipeline() -> None:
    assert GOLDENS, f"no goldens under {GOLDEN_DIR}"
