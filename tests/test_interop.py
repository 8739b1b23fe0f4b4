"""A SessionWriter file read by other tools: the rerun CLI and rosbags.

rerun-sdk 0.41 ships ``rerun mcap check`` (structure and timeline check, exit 1 on a
broken file), ``rerun mcap convert`` (.mcap → .rrd) and ``rerun rrd print`` (lists the
converted chunks with their archetype columns), which these tests run as subprocesses.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from grasplog import topics

RERUN = Path(sys.executable).with_name("rerun")
ENV = {**os.environ, "RERUN_ANALYTICS": "0"}


def _rerun(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(RERUN), *args], capture_output=True, text=True, env=ENV, timeout=120, check=False
    )


def test_rerun_mcap_check_passes(tiny_session: Path) -> None:
    proc = _rerun("mcap", "check", "--full", str(tiny_session))
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if re.match(r"^(ok|warn|error|fail)\b", line)]
    assert len(rows) >= len(topics.CATALOGUE)
    assert all(row.startswith("ok") for row in rows), rows


def test_rerun_mcap_check_fails_on_a_cut_file(tiny_session: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(tiny_session.read_bytes()[:-100])
    assert _rerun("mcap", "check", str(cut)).returncode != 0
    assert _rerun("mcap", "check", "--recover", str(cut)).returncode == 0


def test_rerun_mcap_convert_gives_images_depth_and_pinhole(tiny_session: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "tiny.rrd"
    proc = _rerun("mcap", "convert", str(tiny_session), "-o", str(rrd))
    assert proc.returncode == 0, proc.stderr
    printed = _rerun("rrd", "print", str(rrd))
    assert printed.returncode == 0, printed.stderr
    columns: dict[str, str] = {}
    for line in printed.stdout.splitlines():
        m = re.search(r" - (/\S+) - data columns: \[(.*)\]", line)
        if m:
            columns[m.group(1)] = columns.get(m.group(1), "") + " " + m.group(2)
    assert "Image:buffer" in columns[topics.COLOR_IMAGE]
    assert "DepthImage:buffer" in columns[topics.DEPTH_IMAGE]
    assert "Pinhole:image_from_camera" in columns[topics.COLOR_INFO]
    assert "Pinhole:image_from_camera" in columns[topics.DEPTH_INFO]
    assert "EncodedImage:blob" in columns[topics.COLOR_COMPRESSED]
    assert "Transform3D:translation" in columns[topics.TF_STATIC]


@pytest.mark.parametrize("reader_kind", ["anyreader", "rosbag2"])
def test_rosbags_reads_and_deserializes_every_message(tiny_session: Path, reader_kind: str) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    from grasplog.replay.reader import SessionReader

    with SessionReader(tiny_session) as ours:
        expected = {name: s.count for name, s in ours.topics().items()}
    counts: dict[str, int] = {}
    if reader_kind == "anyreader":
        with AnyReader([tiny_session]) as reader:
            for conn, _, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                assert msg is not None
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
    else:
        from grasplog.rosmsg import typestore

        with Reader(tiny_session) as reader:
            for conn, _, raw in reader.messages():
                typestore().deserialize_cdr(raw, conn.msgtype)
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts == expected
