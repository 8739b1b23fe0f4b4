"""The replay engine: ordering, input pairing, stamps and log times, config, determinism."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from replay_helpers import (
    FRAME_NS,
    SessionPlan,
    message_tuples,
    replaytest_config,
    write_session,
)

from grasplog import topics
from grasplog.errors import ReplayError
from grasplog.replay.diff import diff_sessions
from grasplog.replay.engine import ReplayEngine, ReplayOptions, replay_session
from grasplog.replay.identity import is_copied_input
from grasplog.replay.reader import SessionReader


def _replay(session: Path, out: Path, **kwargs: object) -> object:
    with ReplayEngine(session, **kwargs) as engine:  # type: ignore[arg-type]
        return engine.run(out, keep_messages=True)


def test_replay_reproduces_the_recorded_outputs(session: Path, tmp_path: Path) -> None:
    result = _replay(session, tmp_path / "r.mcap")
    assert result.frames_run == result.color_frames == 6
    report = diff_sessions(session, tmp_path / "r.mcap")
    assert report.identical, report.table()
    counts = {t.topic: t for t in report.topics}
    for topic in (
        topics.INSTANCES,
        topics.DETECTIONS,
        topics.REFINED,
        topics.OBJECT_DEPTHS,
        topics.GRASP_CANDIDATES,
    ):
        assert counts[topic].matched == 6
        assert counts[topic].identical == 6


def test_replaying_twice_gives_byte_identical_messages(session: Path, tmp_path: Path) -> None:
    first = _replay(session, tmp_path / "a.mcap")
    second = _replay(session, tmp_path / "b.mcap")
    assert [(m.topic, m.log_time_ns, m.data) for m in first.messages] == [
        (m.topic, m.log_time_ns, m.data) for m in second.messages
    ]
    assert message_tuples(tmp_path / "a.mcap") == message_tuples(tmp_path / "b.mcap")


def test_inputs_are_copied_byte_for_byte_and_a_replay_replays(session: Path, tmp_path: Path) -> None:
    first = _replay(session, tmp_path / "a.mcap")
    source_inputs = [m for m in message_tuples(session) if is_copied_input(m[0])]
    replay_inputs = [m for m in message_tuples(tmp_path / "a.mcap") if is_copied_input(m[0])]
    assert source_inputs == replay_inputs
    again = _replay(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert again.input_sha256 == first.input_sha256
    outputs = [
        m
        for m in message_tuples(tmp_path / "a.mcap")
        if not is_copied_input(m[0]) and m[0] != topics.DIAGNOSTICS
    ]
    assert outputs == [
        m
        for m in message_tuples(tmp_path / "b.mcap")
        if not is_copied_input(m[0]) and m[0] != topics.DIAGNOSTICS
    ]


def test_outputs_carry_the_colour_stamp_and_its_log_time(session: Path, tmp_path: Path) -> None:
    _replay(session, tmp_path / "r.mcap")
    with SessionReader(tmp_path / "r.mcap") as reader:
        color_log = {m.value.stamp_ns: m.log_time_ns for m in reader.messages([topics.COLOR_IMAGE])}
        outputs = list(reader.messages([topics.DETECTIONS, topics.OBJECT_DEPTHS, topics.GRASP_CANDIDATES]))
    assert len(outputs) == 18
    for m in outputs:
        assert m.value.stamp_ns in color_log
        assert m.log_time_ns == color_log[m.value.stamp_ns]


@pytest.mark.parametrize(
    ("offset_ns", "expect_same_index"),
    [(30_000_000, True), (60_000_000, False), (50_000_000, False)],
    ids=["nearest-after", "nearest-before", "tie-goes-earlier"],
)
def test_depth_is_the_nearest_stamp(
    tmp_path: Path, replaytest_stages: None, offset_ns: int, expect_same_index: bool
) -> None:
    plan = SessionPlan(depth_stamp_offset_ns=offset_ns, depth_log_delay_ns=offset_ns + 5_000_000)
    session = write_session(tmp_path / "s.mcap", replaytest_config(), plan)
    result = _replay(session, tmp_path / "r.mcap")
    for out in result.outputs:
        index = out.stamp_ns // FRAME_NS - 1
        seen = int(out.detections.detections[0].class_name.split(";")[0].split("=")[1])
        want_index = index if expect_same_index or index == 0 else index - 1
        assert seen == (want_index + 1) * FRAME_NS + offset_ns


def test_arm_state_is_the_latest_not_after_the_frame(tmp_path: Path, replaytest_stages: None) -> None:
    # joint states every 50 ms from 50 ms: one shares each colour frame's log time exactly
    plan = SessionPlan(joint_period_ns=50_000_000)
    session = write_session(tmp_path / "s.mcap", replaytest_config(), plan)
    result = _replay(session, tmp_path / "r.mcap")
    for out in result.outputs:
        seen = int(out.detections.detections[0].class_name.split("arm=")[1])
        assert seen == out.stamp_ns  # equal log time counts as "not after"
    assert diff_sessions(session, tmp_path / "r.mcap").identical


def test_only_frames_with_recorded_outputs_run_unless_all(tmp_path: Path, replaytest_stages: None) -> None:
    session = write_session(tmp_path / "s.mcap", replaytest_config(), SessionPlan(outputs_on=(1, 4)))
    some = _replay(session, tmp_path / "some.mcap")
    assert some.frames_run == 2
    assert {o.stamp_ns for o in some.outputs} == {2 * FRAME_NS, 5 * FRAME_NS}
    assert diff_sessions(session, tmp_path / "some.mcap").identical
    every = _replay(session, tmp_path / "all.mcap", all_frames=True)
    assert every.frames_run == 6
    report = diff_sessions(session, tmp_path / "all.mcap")
    assert not report.ok
    assert {t.topic: t.extra for t in report.topics}[topics.DETECTIONS] == 4


def test_overrides_follow_precedence_and_differences_are_reported(session: Path, tmp_path: Path) -> None:
    config_file = tmp_path / "c.toml"
    config_file.write_text('[refine]\nkernel_px = 3\n[depth]\nmethod = "mean"\n')
    with ReplayEngine(session, config_file=config_file, assignments=("refine.kernel_px=5",)) as engine:
        assert engine.config.stage("refine").params.kernel_px == 5  # --set beats --config
        assert engine.config.stage("depth").params.method == "mean"  # --config beats the session
        keys = {d.key for d in engine.config_differences}
    assert keys == {"refine.kernel_px", "depth.method"}


def test_a_thread_count_change_is_a_config_difference(session: Path, tmp_path: Path) -> None:
    report = replay_session(
        ReplayOptions(
            session=session, output=tmp_path / "r.mcap", assignments=("pipeline.threads=2",), check=True
        )
    )
    assert [d.key for d in report.result.config_differences] == ["pipeline.threads"]
    assert "pipeline.threads" in report.summary()
    assert [d.key for d in report.diff.config_differences] == ["pipeline.threads"]
    assert "bit-identical only at one thread count" in report.diff.table()


def test_replay_records_config_models_and_timing_outside_identity(session: Path, tmp_path: Path) -> None:
    result = _replay(session, tmp_path / "r.mcap", assignments=("refine.kernel_px=3",))
    with SessionReader(tmp_path / "r.mcap") as reader:
        meta = reader.metadata()
        assert reader.config_sha256() == result.config.sha256()
        assert reader.pipeline_config()["refine"]["kernel_px"] == 3
    assert meta["grasplog.replay"]["input_sha256"] == result.input_sha256
    assert meta["grasplog.replay"]["source"] == "session.mcap"
    assert set(meta["grasplog.timing"]) >= {"segment", "refine", "depth", "frames"}
    assert "grasplog.calibration" in meta
    assert "grasplog.models" in meta


def test_check_without_output_uses_a_temporary_file(session: Path) -> None:
    before = sorted(p.name for p in session.parent.iterdir())
    report = replay_session(ReplayOptions(session=session, check=True))
    assert report.ok
    assert report.diff is not None
    assert report.diff.identical
    assert sorted(p.name for p in session.parent.iterdir()) == before
    assert "temporary" in report.summary()


def test_default_output_sits_next_to_the_session(session: Path) -> None:
    report = replay_session(ReplayOptions(session=session))
    assert report.result.output == str(session.with_name("session.replay.mcap"))
    assert Path(report.result.output).is_file()


def test_unusable_input_is_a_replay_error(session: Path, tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match="does not exist"):
        ReplayEngine(tmp_path / "nope.mcap")
    with ReplayEngine(session) as engine, pytest.raises(ReplayError, match="is the session itself"):
        engine.run(session)


def test_input_hash_is_the_digest_of_the_input_messages(session: Path, tmp_path: Path) -> None:
    result = _replay(session, tmp_path / "r.mcap")
    sha = hashlib.sha256()
    for topic, log_ns, data in message_tuples(session):
        if is_copied_input(topic):
            sha.update(
                topic.encode() + b"\0" + log_ns.to_bytes(8, "little") + len(data).to_bytes(8, "little") + data
            )
    assert result.input_sha256 == sha.hexdigest()


def test_a_jpeg_session_replays_bit_identically(tmp_path: Path, replaytest_stages: None) -> None:
    session = write_session(tmp_path / "s.mcap", replaytest_config(), SessionPlan(color_encoding="jpeg"))
    with SessionReader(session) as reader:
        assert topics.COLOR_COMPRESSED in reader.topics()
        assert topics.COLOR_IMAGE not in reader.topics()
    result = _replay(session, tmp_path / "r.mcap")
    assert result.frames_run == 6
    assert diff_sessions(session, tmp_path / "r.mcap").identical
    # the JPEG bytes are copied, never re-encoded
    assert message_tuples(session, [topics.COLOR_COMPRESSED]) == message_tuples(
        tmp_path / "r.mcap", [topics.COLOR_COMPRESSED]
    )


@pytest.mark.parametrize("frames", [6, 20], ids=["short", "beyond-the-waiting-bound"])
def test_frames_after_the_depth_stream_stops_take_the_last_depth(
    tmp_path: Path, replaytest_stages: None, frames: int
) -> None:
    session = write_session(
        tmp_path / "s.mcap", replaytest_config(), SessionPlan(frames=frames, depth_frames=2)
    )
    result = _replay(session, tmp_path / "r.mcap")
    assert result.frames_run == frames
    last_depth = 2 * FRAME_NS + SessionPlan().depth_stamp_offset_ns
    seen = {
        int(o.detections.detections[0].class_name.split(";")[0].split("=")[1]) for o in result.outputs[2:]
    }
    assert seen == {last_depth}
    assert diff_sessions(session, tmp_path / "r.mcap").identical


def test_an_output_stamped_off_its_frame_is_an_error(session: Path, tmp_path: Path) -> None:
    with (
        ReplayEngine(session, assignments=("grasp.stamp_offset_ns=5",)) as engine,
        pytest.raises(ReplayError, match="must carry its colour frame's stamp"),
    ):
        engine.run(tmp_path / "r.mcap")
