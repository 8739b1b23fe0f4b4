"""Goldens: accept shows the diff and records hashes; update and check share one path."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest
from replay_helpers import SessionPlan, replaytest_config, write_session

from grasplog.cli import main
from grasplog.errors import GoldenError
from grasplog.replay.engine import ReplayEngine
from grasplog.replay.golden import (
    accept_golden,
    check_golden,
    golden_paths,
    read_record,
    session_record,
    update_golden,
)
from grasplog.replay.pytest_plugin import GoldenDriftWarning, GoldenMismatchError, assert_replay_matches


def _replay(session: Path, out: Path, *assignments: str) -> Path:
    with ReplayEngine(session, assignments=assignments) as engine:
        engine.run(out)
    return out


def test_accept_writes_the_session_and_its_record(session: Path, tmp_path: Path) -> None:
    replay = _replay(session, tmp_path / "r.mcap")
    result = accept_golden(replay, tmp_path / "golden" / "demo")
    paths = golden_paths(tmp_path / "golden" / "demo")
    assert paths.session.read_bytes() == replay.read_bytes()
    record = read_record(paths.record)
    assert record == result.record
    assert record.input_sha256 == session_record(session).input_sha256  # a replay copies its input
    assert record.config_sha256 == replaytest_config().sha256()
    assert record.config == json.loads(replaytest_config().canonical_json())
    assert record.messages["/perception/detections"] == 6
    assert "numpy" in record.tool_versions
    assert "new golden" in result.summary()
    assert not result.replaced


def test_accept_shows_the_diff_against_the_old_golden(session: Path, tmp_path: Path) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    changed = _replay(session, tmp_path / "b.mcap", "depth.method=mean")
    result = accept_golden(changed, golden)
    assert result.replaced
    assert result.diff is not None
    assert not result.diff.ok
    text = result.summary()
    assert "first divergence" in text
    assert "depth.method" in text  # the config change is shown too
    assert read_record(golden / "golden.json").config["depth"]["method"] == "mean"


def test_a_golden_from_another_input_is_refused_unless_forced(
    session: Path, tmp_path: Path, replaytest_stages: None
) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    before = (golden / "golden.mcap").read_bytes()
    other = write_session(tmp_path / "other.mcap", replaytest_config(), SessionPlan(frames=4))
    other_replay = _replay(other, tmp_path / "o.mcap")
    with pytest.raises(GoldenError, match="never regenerated from a different input"):
        accept_golden(other_replay, golden)
    assert (golden / "golden.mcap").read_bytes() == before
    forced = accept_golden(other_replay, golden, force=True)
    assert "accepted with --force" in forced.summary()
    assert read_record(golden / "golden.json").input_sha256 == session_record(other).input_sha256


def test_a_golden_can_be_a_file_with_a_sidecar_record(session: Path, tmp_path: Path) -> None:
    result = accept_golden(_replay(session, tmp_path / "a.mcap"), tmp_path / "demo.mcap")
    assert result.golden.record == tmp_path / "demo.golden.json"
    assert check_golden(tmp_path / "demo.mcap").identical


def test_check_and_update_replay_the_golden_itself(session: Path, tmp_path: Path) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    assert check_golden(golden).identical
    record_before = (golden / "golden.json").read_text()
    session_before = (golden / "golden.mcap").read_bytes()
    result = update_golden(golden)
    assert result.diff is not None
    assert result.diff.identical
    assert result.unchanged  # same outputs, input and config: nothing rewritten, no churn
    assert "left unchanged" in result.summary()
    assert (golden / "golden.json").read_text() == record_before
    assert (golden / "golden.mcap").read_bytes() == session_before


def test_a_hand_replaced_golden_session_is_detected(
    session: Path, tmp_path: Path, replaytest_stages: None
) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    other = write_session(tmp_path / "other.mcap", replaytest_config(), SessionPlan(frames=3))
    shutil.copyfile(other, golden / "golden.mcap")
    with pytest.raises(GoldenError, match="does not describe"):
        check_golden(golden)
    with pytest.raises(GoldenError, match="different input"):
        update_golden(golden)
    update_golden(golden, force=True)
    assert check_golden(golden).identical


def test_accepting_the_golden_onto_itself_is_refused(session: Path, tmp_path: Path) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    with pytest.raises(GoldenError, match="already is the golden"):
        accept_golden(golden / "golden.mcap", golden)


def test_assert_replay_matches_fails_warns_and_updates(session: Path, tmp_path: Path) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap", "depth.method=mean"), golden)
    # the session's own config (median) is out of tolerance against the mean golden
    with pytest.raises(GoldenMismatchError, match="does not match golden") as info:
        assert_replay_matches(session, golden=golden)
    assert info.value.report.first_divergence is not None
    assert info.value.report.first_divergence.stage == "depth"
    # a loose policy lets it through as drift, with a warning
    loose = tmp_path / "loose.toml"
    loose.write_text(
        '[topic."/perception/object_depths"]\nchosen_method = {ignore = true}\ndepth_m = {abs_mm = 100}\n'
        'methods = {abs_mm = 100}\n[topic."/grasp/candidates"]\ndepth_m = {abs_mm = 100}\n'
    )
    with pytest.warns(GoldenDriftWarning, match="drifted"):
        report = assert_replay_matches(session, golden=golden, tolerances=loose)
    assert report is not None
    assert report.ok
    # update rewrites the golden from the session's input with the session's config
    assert_replay_matches(session, golden=golden, update=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert assert_replay_matches(session, golden=golden) is not None


def test_the_cli_accepts_and_refuses(
    session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    replay = _replay(session, tmp_path / "a.mcap")
    assert main(["golden", "accept", str(replay), "--as", str(tmp_path / "g")]) == 0
    assert "accepted a.mcap" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "g" / "golden.mcap"), "--check"]) == 0
    assert main(["replay", str(session), "--check", "--set", "depth.method=mean"]) == 1
    assert "first divergence" in capsys.readouterr().out


pytest_plugins = ["pytester"]


def test_the_pytest_plugin_fixture_and_options(
    pytester: pytest.Pytester, session: Path, tmp_path: Path
) -> None:
    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap", "depth.method=mean"), golden)
    pytester.makepyfile(
        f"""
        def test_golden(assert_replay_matches):
            assert_replay_matches({str(session)!r}, golden={str(golden)!r})
        """
    )
    helpers = str(Path(__file__).parent)
    pytester.makeconftest(
        f"""
        import sys
        sys.path.insert(0, {helpers!r})
        import pytest
        from replay_helpers import register_stages

        @pytest.fixture(autouse=True)
        def _stages():
            yield from register_stages()
        """
    )
    pytester.runpytest_inprocess("-p", "no:cacheprovider").assert_outcomes(failed=1)
    pytester.runpytest_inprocess("-p", "no:cacheprovider", "--update-goldens").assert_outcomes(passed=1)
    pytester.runpytest_inprocess("-p", "no:cacheprovider").assert_outcomes(passed=1)


def test_diff_takes_the_golden_folder_policy(session: Path, tmp_path: Path) -> None:
    from grasplog.replay.diff import diff_sessions

    golden = tmp_path / "g"
    accept_golden(_replay(session, tmp_path / "a.mcap"), golden)
    changed = _replay(session, tmp_path / "b.mcap", "depth.method=mean")
    assert not diff_sessions(golden, changed).ok
    (golden / "tolerances.toml").write_text(
        '[topic."/perception/object_depths"]\nchosen_method = {ignore = true}\ndepth_m = {abs_mm = 100}\n'
        'methods = {abs_mm = 100}\n[topic."/grasp/candidates"]\ndepth_m = {abs_mm = 100}\n'
    )
    report = diff_sessions(golden, changed)
    assert report.ok, report.table()
    assert "tolerances.toml" in report.policy_source
