"""recover_session: complete, truncated, corrupt, unreadable."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from grasplog.errors import InputError, SessionReadError
from grasplog.replay.reader import SessionReader
from grasplog.replay.recover import recover_session


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with SessionReader(path) as reader:
        return [(m.topic, m.sequence, m.log_time_ns, bytes(m.data)) for m in reader.messages()]


def test_intact_file_is_recovered_completely(tiny_session: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    report = recover_session(tiny_session, out, show_progress=False)
    assert report.complete
    assert report.lost == 0
    assert report.kept == len(_messages(tiny_session))
    assert _messages(out) == _messages(tiny_session)
    with SessionReader(out) as reader:
        assert reader.metadata()["grasplog.recovery"]["complete"] == "true"
        assert reader.calibration() is not None
        assert [a.name for a in reader.attachments()] == ["robot.urdf"]
    assert "all" in report.summary()


def test_truncated_file_keeps_every_intact_message(tiny_session: Path, tmp_path: Path) -> None:
    data = tiny_session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "out.mcap"
    report = recover_session(cut, out, show_progress=False)
    assert not report.complete
    assert report.lost is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with SessionReader(cut) as reader:
            expected = [(m.topic, m.sequence, m.log_time_ns, bytes(m.data)) for m in reader.messages()]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the output is a complete file: no warning
        assert _messages(out) == expected
    assert report.kept == len(expected) > 0
    assert "unknown number" in report.summary()


def test_corrupt_chunk_is_skipped_and_counted(tiny_session: Path, tmp_path: Path) -> None:
    from mcap.reader import make_reader

    with tiny_session.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        big = max(summary.chunk_indexes, key=lambda c: c.uncompressed_size)
    raw = bytearray(tiny_session.read_bytes())
    raw[big.chunk_start_offset + big.chunk_length // 2] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    report = recover_session(bad, tmp_path / "out.mcap", show_progress=False)
    total = len(_messages(tiny_session))
    assert not report.complete
    assert report.lost is not None
    assert report.lost > 0
    assert report.kept + report.lost == total
    assert "CRC" in " ".join(report.problems)


def test_nothing_readable_is_an_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    with pytest.raises(SessionReadError, match="nothing could be read"):
        recover_session(junk, tmp_path / "out.mcap")
    with pytest.raises(InputError):
        recover_session(junk, junk)


def test_footer_cut_off_loses_nothing(tiny_session: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(tiny_session.read_bytes()[:-30])
    report = recover_session(cut, tmp_path / "out.mcap", show_progress=False)
    assert report.complete
    assert report.kept == len(_messages(tiny_session))
