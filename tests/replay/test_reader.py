"""SessionReader: order, filters, versions, truncation, corruption (typed errors only)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from session_samples import FRAME_NS, START_NS

from grasplog import topics
from grasplog.errors import FormatVersionError, SessionReadError
from grasplog.recorder import SessionInfo, SessionWriter, VirtualClock
from grasplog.replay.reader import SessionReader
from grasplog.types import ArmState, DepthImage


def test_total_order_and_filters(tiny_session: Path) -> None:
    with SessionReader(tiny_session) as reader:
        msgs = list(reader.messages())
        keys = [(m.log_time_ns, m.channel_id, m.sequence) for m in msgs]
        assert keys == sorted(keys)
        assert len(msgs) == reader.message_count == sum(t.count for t in reader.topics().values())
        depth = list(reader.messages([topics.DEPTH_IMAGE]))
        assert [m.sequence for m in depth] == list(range(5))
        window = list(reader.messages(start_ns=START_NS + FRAME_NS, end_ns=START_NS + 3 * FRAME_NS))
        assert {m.log_time_ns for m in window} == {START_NS + FRAME_NS, START_NS + 2 * FRAME_NS}
        raw = next(reader.messages([topics.JOINT_STATES], decode=False))
        assert raw.value is None
        assert len(raw.data) > 0
        assert reader.start_ns == START_NS
        assert reader.end_ns >= START_NS + 4 * FRAME_NS
        rate = reader.topics()[topics.COLOR_IMAGE].rate_hz
        assert rate == pytest.approx(1e9 / FRAME_NS)
        assert reader.format_version == topics.FORMAT_VERSION
        assert not reader.truncated


def test_merge_across_overlapping_chunks(tmp_path: Path) -> None:
    """Chunks of different compression groups overlap in time; order is still total."""
    path = tmp_path / "overlap.mcap"
    clock = VirtualClock(START_NS)
    with SessionWriter(path, clock=clock, session_info=SessionInfo(), chunk_interval_ns=10**12) as w:
        for i in range(200):
            t = START_NS + (i * 7919) % 1000  # out-of-order log times
            w.write(topics.JOINT_STATES, ArmState(t, ("a",), (float(i),)), log_time_ns=t)
            if i % 10 == 0:
                w.write(topics.DEPTH_IMAGE, DepthImage(t, np.zeros((4, 4), np.uint16)), log_time_ns=t)
    with SessionReader(path) as reader:
        keys = [(m.log_time_ns, m.channel_id, m.sequence) for m in reader.messages()]
    assert keys == sorted(keys)
    assert len(keys) == 220 + 1  # + the closing /diagnostics


def _with_version(tmp_path: Path, version: str) -> Path:
    path = tmp_path / f"v{version}.mcap"
    with SessionWriter(path, clock=VirtualClock(), session_info=SessionInfo(format_version=version)) as w:
        w.write(topics.JOINT_STATES, ArmState(0, ("a",), (0.0,)))
    return path


def test_newer_major_version_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FormatVersionError, match=r"format 2\.0.*upgrade grasplog.*format 2\.x"):
        SessionReader(_with_version(tmp_path, "2.0"))
    with SessionReader(_with_version(tmp_path, "1.9")) as reader:  # a newer minor reads
        assert reader.format_version == "1.9"


@pytest.mark.parametrize("fraction", [0.2, 0.5, 0.8])
def test_truncated_file_reads_up_to_its_last_intact_record(
    tiny_session: Path, tmp_path: Path, fraction: float
) -> None:
    data = tiny_session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with SessionReader(tiny_session) as full:
        everything = [(m.topic, m.sequence, bytes(m.data)) for m in full.messages()]
    with pytest.warns(UserWarning, match=r"truncated .*recovered (\d+) messages"):
        reader = SessionReader(cut)
    with reader:
        got = [(m.topic, m.sequence, bytes(m.data)) for m in reader.messages()]
        assert reader.truncated
        assert len(got) == reader.recovered_messages
    assert set(got) <= set(everything)
    assert len(got) < len(everything)


def test_cut_in_the_summary_loses_nothing(tiny_session: Path, tmp_path: Path) -> None:
    data = tiny_session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-40])  # footer and magic gone, data section intact
    with SessionReader(tiny_session) as full:
        n = full.message_count
    with pytest.warns(UserWarning, match=f"recovered {n} messages"):
        reader = SessionReader(cut)
    with reader:
        assert reader.truncated
        assert reader.data_complete
        assert reader.recovered_messages == n
        assert reader.calibration() is not None


def _first_chunk_payload_offset(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        big = max(summary.chunk_indexes, key=lambda c: c.uncompressed_size)
        return int(big.chunk_start_offset + big.chunk_length // 2)


def test_corrupt_chunk_raises_a_typed_error(tiny_session: Path, tmp_path: Path) -> None:
    data = bytearray(tiny_session.read_bytes())
    data[_first_chunk_payload_offset(tiny_session)] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with SessionReader(bad) as reader, pytest.raises(SessionReadError, match="CRC"):
        list(reader.messages())
    with (
        SessionReader(bad, strict=False) as reader,
        pytest.warns(UserWarning, match="skipped a corrupt chunk"),
    ):
        assert 0 < sum(1 for _ in reader.messages()) < reader.message_count


def test_not_a_session(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not an mcap")
    with pytest.raises(SessionReadError, match="magic"):
        SessionReader(junk)
    with pytest.raises(SessionReadError, match="cannot open"):
        SessionReader(tmp_path / "missing.mcap")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_files_raise_only_typed_errors(
    tiny_session: Path, tmp_path: Path, data: st.DataObject
) -> None:
    raw = bytearray(tiny_session.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(bytes(raw))
    with SessionReader(tiny_session) as good:
        truth = {(m.topic, m.sequence): bytes(m.data) for m in good.messages()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            with SessionReader(path) as reader:
                for m in reader.messages():
                    # CRCs on: whatever is read is what was written.
                    assert truth[(m.topic, m.sequence)] == bytes(m.data)
                reader.metadata()
                reader.health()
                reader.attachments()
        except SessionReadError:
            pass
