"""SessionWriter: round trip, determinism, chunking, threads, drops, JPEG, failures."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from session_samples import FRAME_NS, START_NS, frame_values, tiny_calibration, write_tiny_session

from grasplog import topics
from grasplog.errors import ConfigError, SessionWriteError, TopicError
from grasplog.recorder import Compression, MonotonicClock, SessionInfo, SessionWriter, VirtualClock
from grasplog.replay.reader import SessionReader
from grasplog.types import ArmState, ColorImage, DepthImage, PipelineOutput

INFO = SessionInfo(start_time_ns=START_NS)


def _chunk_indexes(path: Path) -> list[object]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        return list(summary.chunk_indexes)


def test_every_topic_round_trips(tiny_session: Path) -> None:
    rng = np.random.default_rng(0)
    expected = dict(frame_values(START_NS, rng))
    with SessionReader(tiny_session) as reader:
        summaries = reader.topics()
        for topic in expected:
            assert summaries[topic].count == 5 + (topic == topics.TF_STATIC), topic  # + set_calibration's
        first = {m.topic: m for m in reader.messages(end_ns=START_NS + 1)}
    for topic, value in expected.items():
        got = first[topic]
        assert got.sequence == (1 if topic == topics.TF_STATIC else 0)
        if topic != topics.COLOR_COMPRESSED:  # JPEG: compared in the JPEG test
            assert bytes(got.data) == topics.encode(topic, value).tobytes(), topic
        assert type(got.value) is type(value) or isinstance(value, tuple)


def test_same_messages_give_identical_bytes(session_factory) -> None:  # type: ignore[no-untyped-def]
    a = session_factory("a.mcap", frames=12, seed=3)
    b = session_factory("b.mcap", frames=12, seed=3)
    c = session_factory("c.mcap", frames=12, seed=4)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


@pytest.mark.parametrize("codec", ["none", "lz4", "zstd"])
def test_codecs_round_trip_and_are_deterministic(session_factory, codec: str) -> None:  # type: ignore[no-untyped-def]
    comp = Compression.parse(codec)
    a = session_factory(f"a-{codec}.mcap", default_compression=comp)
    b = session_factory(f"b-{codec}.mcap", default_compression=comp)
    assert a.read_bytes() == b.read_bytes()
    compressions = {ci.compression for ci in _chunk_indexes(a)}  # type: ignore[attr-defined]
    assert compressions == {"" if codec == "none" else codec}
    with SessionReader(a) as reader:
        assert sum(1 for _ in reader.messages()) == reader.message_count


def test_per_topic_compression_defaults(tiny_session: Path) -> None:
    with tiny_session.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        ids = {c.topic: c.id for c in summary.channels.values()}
        by_channel: dict[int, set[str]] = {}
        for ci in summary.chunk_indexes:
            for channel in ci.message_index_offsets:
                by_channel.setdefault(channel, set()).add(ci.compression)
    assert by_channel[ids[topics.COLOR_IMAGE]] == {""}
    assert by_channel[ids[topics.DEPTH_IMAGE]] == {"zstd"}
    assert by_channel[ids[topics.JOINT_STATES]] == {"zstd"}
    assert Compression.parse("zstd-5") == Compression("zstd", 5)
    with pytest.raises(ConfigError):
        Compression("zstd", 40)
    with pytest.raises(ConfigError):
        Compression.parse("brotli")


def test_chunks_close_by_log_time_and_size(tmp_path: Path) -> None:
    clock = VirtualClock(START_NS)
    path = tmp_path / "chunks.mcap"
    with SessionWriter(
        path, clock=clock, session_info=INFO, chunk_interval_ns=100_000_000, chunk_size=50_000
    ) as w:
        for i in range(60):
            t = START_NS + i * 10_000_000
            w.write(topics.JOINT_STATES, ArmState(t, ("a",), (float(i),)), log_time_ns=t)
            if i % 3 == 0:
                w.write(topics.DEPTH_IMAGE, DepthImage(t, np.full((48, 64), i, np.uint16)), log_time_ns=t)
    for ci in _chunk_indexes(path):
        assert ci.message_end_time - ci.message_start_time <= 100_000_000  # type: ignore[attr-defined]
        assert ci.uncompressed_size < 50_000 + 7000  # type: ignore[attr-defined]
    assert len(_chunk_indexes(path)) >= 6


def test_two_producer_threads_lose_nothing(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    clock = MonotonicClock(epoch_ns=START_NS)
    n = 400
    with SessionWriter(path, clock=clock, session_info=INFO, queue_size=100_000) as writer:

        def produce(joint: str) -> None:
            for i in range(n):
                writer.write(topics.JOINT_STATES, ArmState(START_NS + i, (joint,), (float(i),)))
                writer.write(topics.EVENTS if joint == "a" else topics.TF, _other(joint, i))

        threads = [threading.Thread(target=produce, args=(j,)) for j in ("a", "b")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        summary = writer.close()
    assert summary.total_dropped == 0
    with SessionReader(path) as reader:
        states = list(reader.messages([topics.JOINT_STATES]))
        assert sorted(m.sequence for m in states) == list(range(2 * n))
        per_joint = {
            j: [m.value.position_rad[0] for m in states if m.value.joint_names == (j,)] for j in "ab"
        }
        assert all(sorted(v) == [float(i) for i in range(n)] for v in per_joint.values())
        assert reader.topics()[topics.EVENTS].count == n
        assert reader.topics()[topics.TF].count == n
        assert reader.health()[topics.JOINT_STATES].written == 2 * n


def _other(joint: str, i: int) -> object:
    from grasplog.types import Event, Transform

    if joint == "a":
        return Event(START_NS + i, "note", text=str(i))
    return (Transform(START_NS + i, "base_link", "tool0", np.eye(4)),)


def test_full_queue_counts_every_drop(tmp_path: Path) -> None:
    path = tmp_path / "drops.mcap"
    clock = VirtualClock(START_NS)
    release = threading.Event()
    with SessionWriter(path, clock=clock, session_info=INFO, queue_size=4) as writer:
        original = writer._file.add_message

        def slow_add(*args: object, **kwargs: object) -> int:
            release.wait(10)
            return original(*args, **kwargs)  # type: ignore[arg-type]

        writer._file.add_message = slow_add  # type: ignore[method-assign]
        for i in range(20):
            writer.write(
                topics.JOINT_STATES, ArmState(START_NS + i, ("a",), (float(i),)), log_time_ns=START_NS + i
            )
        health = {t.topic: t for t in writer.health().topics}
        assert health[topics.JOINT_STATES].received == 20
        assert health[topics.JOINT_STATES].dropped == 16
        assert writer.health().level == "warn"
        release.set()
        summary = writer.close()
    assert summary.dropped == {topics.JOINT_STATES: 16}
    with SessionReader(path) as reader:
        seqs = [m.sequence for m in reader.messages([topics.JOINT_STATES])]
        assert seqs == [0, 1, 2, 3]
        stored = reader.health()[topics.JOINT_STATES]
        assert (stored.received, stored.written, stored.dropped) == (20, 4, 16)
        last_diag = list(reader.messages([topics.DIAGNOSTICS]))[-1].value
        assert {t.topic: t.dropped for t in last_diag.topics}[topics.JOINT_STATES] == 16


def test_jpeg_colour_feeds_the_pipeline_what_was_recorded(tmp_path: Path) -> None:
    path = tmp_path / "jpeg.mcap"
    rng = np.random.default_rng(1)
    img = ColorImage(START_NS, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    with SessionWriter(
        path, clock=VirtualClock(START_NS), session_info=INFO, color_encoding="jpeg", jpeg_quality=70
    ) as w:
        seen = w.encode_decode_color(img)
        w.write(topics.COLOR_IMAGE, img)
    assert not np.array_equal(seen.pixels, img.pixels)  # lossy
    with SessionReader(path) as reader:
        assert set(reader.topics()) >= {topics.COLOR_COMPRESSED}
        assert topics.COLOR_IMAGE not in reader.topics()
        (msg,) = list(reader.messages([topics.COLOR_COMPRESSED]))
    np.testing.assert_array_equal(msg.value.pixels, seen.pixels)
    assert msg.value.stamp_ns == img.stamp_ns


def test_metadata_calibration_pipeline_timing_attachment(tiny_session: Path) -> None:
    with SessionReader(tiny_session) as reader:
        meta = reader.metadata()
        calib = reader.calibration()
        assert calib is not None
        expected = tiny_calibration()
        np.testing.assert_array_equal(calib.T_world_from_camera, expected.T_world_from_camera)  # type: ignore[arg-type]
        assert calib.color == expected.color
        assert reader.pipeline_config() == {"a": 1}
        assert reader.config_sha256() == meta["grasplog.pipeline"]["sha256"]
        assert meta["grasplog.models"] == {"m": "ab"}
        assert meta["grasplog.timing"] == {"segment": "1.5"}
        assert json.loads(meta["grasplog.session"]["tool_versions"]) == {"grasplog": "test"}
        (att,) = reader.attachments()
        assert att.name == "robot.urdf"
        assert att.data.startswith(b"<robot")
        tf_static = list(reader.messages([topics.TF_STATIC]))
        frames = {(t.parent_frame, t.child_frame) for m in tf_static for t in m.value}
        assert ("world", "camera_color_optical_frame") in frames
        assert ("base_link", "world") in frames


def test_write_output_writes_every_stage(tmp_path: Path) -> None:
    values = dict(frame_values(START_NS, np.random.default_rng(0)))
    output = PipelineOutput(
        stamp_ns=START_NS,
        detections=values[topics.DETECTIONS],
        instances=values[topics.INSTANCES],
        refined=values[topics.REFINED],
        object_depths=values[topics.OBJECT_DEPTHS],
        candidates=values[topics.GRASP_CANDIDATES],
        target=values[topics.GRASP_TARGET],
        trajectory=values[topics.ARM_TRAJECTORY],
        commands=(values[topics.ARM_COMMAND], values[topics.ARM_COMMAND]),
    )
    path = tmp_path / "out.mcap"
    with SessionWriter(path, clock=VirtualClock(START_NS), session_info=INFO) as w:
        w.write_output(output)
    with SessionReader(path) as reader:
        counts = {t: s.count for t, s in reader.topics().items()}
    assert all(counts[t] == 1 for t in topics.PIPELINE_TOPICS if t != topics.ARM_COMMAND)
    assert counts[topics.ARM_COMMAND] == 2


def test_misuse_is_a_typed_error(tmp_path: Path) -> None:
    writer = SessionWriter(tmp_path / "m.mcap", clock=VirtualClock(), session_info=INFO)
    with pytest.raises(TopicError):
        writer.write(topics.DEPTH_IMAGE, "not an image")
    with pytest.raises(TopicError):
        writer.write("/no/such/topic", 1)
    with pytest.raises(ConfigError):
        writer.set_pipeline("{}", "0" * 64, [])
    writer.close()
    with pytest.raises(SessionWriteError, match="closed"):
        writer.write(topics.JOINT_STATES, ArmState(0, ("a",), (0.0,)))
    with pytest.raises(SessionWriteError, match="cannot create"):
        SessionWriter(tmp_path / "missing" / "x.mcap", clock=VirtualClock(), session_info=INFO)


_PRODUCER = """
import sys, numpy as np
from grasplog import topics
from grasplog.recorder import Compression, SessionInfo, SessionWriter, VirtualClock
from grasplog.errors import SessionWriteError
from grasplog.types import DepthImage
clock = VirtualClock(1_000)
frame = np.arange(480 * 640, dtype=np.uint16).reshape(480, 640)
w = SessionWriter(sys.argv[1], clock=clock, session_info=SessionInfo(), default_compression=Compression("none"))
try:
    for i in range(int(sys.argv[2])):
        clock.advance(33_333_333)
        w.write(topics.DEPTH_IMAGE, DepthImage(clock.now_ns(), frame))
        if i == 20:
            w.flush()
            print("flushed", w.kept_messages, flush=True)
    w.close()
except SessionWriteError as err:
    print("ERROR", err.kept_messages, err, flush=True)
    sys.exit(7)
"""


def test_full_disk_leaves_a_recoverable_file(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    script = tmp_path / "producer.py"
    script.write_text(_PRODUCER)
    # 8 MiB file-size limit: about 13 depth frames fit.
    cmd = f"ulimit -f 8192 && exec {sys.executable} {script} {path} 200"
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 7, proc.stderr
    line = proc.stdout.strip().splitlines()[-1]
    assert line.startswith("ERROR")
    kept = int(line.split()[1])
    assert str(path) in line
    assert f"keeps {kept} messages" in line
    assert 0 < kept < 200
    with pytest.warns(UserWarning, match=f"recovered {kept} messages"):
        reader = SessionReader(path)
    with reader:
        assert reader.truncated
        assert reader.recovered_messages == kept
        assert sum(1 for _ in reader.messages()) == kept


def test_sigkill_loses_at_most_the_open_chunks(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = tmp_path / "producer.py"
    script.write_text(_PRODUCER.replace("w.close()", "import time; time.sleep(60)"))
    proc = subprocess.Popen([sys.executable, str(script), str(path), "40"], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("flushed")
    flushed = int(line.split()[1])
    time.sleep(0.5)  # the remaining frames reach the queue and the file
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = SessionReader(path)
    with reader:
        depth = sum(1 for _ in reader.messages([topics.DEPTH_IMAGE]))
        assert reader.truncated
        recovered = reader.recovered_messages
    assert flushed == 21
    assert flushed <= depth <= 40
    assert any(f"recovered {recovered} messages" in str(w.message) for w in caught)


def test_health_reports_gaps(tmp_path: Path) -> None:
    path = tmp_path / "gaps.mcap"
    clock = VirtualClock(START_NS)
    with SessionWriter(path, clock=clock, session_info=INFO) as w:
        for i in range(30):
            t = START_NS + i * FRAME_NS + (500_000_000 if i >= 20 else 0)
            w.write(topics.JOINT_STATES, ArmState(t, ("a",), (0.0,)), log_time_ns=t)
    with SessionReader(path) as reader:
        h = reader.health()[topics.JOINT_STATES]
    assert h.gaps == 1
    assert h.max_gap_ns == FRAME_NS + 500_000_000


def test_depth_frames_survive_the_file(tmp_path: Path) -> None:
    path = write_tiny_session(tmp_path / "d.mcap", frames=3, seed=9)
    rng = np.random.default_rng(9)
    expected = [dict(frame_values(START_NS + i * FRAME_NS, rng))[topics.DEPTH_IMAGE] for i in range(3)]
    with SessionReader(path) as reader:
        got = [m.value for m in reader.messages([topics.DEPTH_IMAGE])]
    for e, g in zip(expected, got, strict=True):
        np.testing.assert_array_equal(e.raw, g.raw)
        assert e.stamp_ns == g.stamp_ns


def test_write_encoded_copies_bytes_unchanged(tiny_session: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy.mcap"
    with (
        SessionReader(tiny_session) as reader,
        SessionWriter(out, clock=VirtualClock(), session_info=INFO) as w,
    ):
        original = [(m.topic, m.log_time_ns, m.publish_time_ns, bytes(m.data)) for m in reader.messages()]
        for topic, log_ns, pub_ns, data in original:
            if topic != topics.DIAGNOSTICS:
                w.write_encoded(topic, data, log_time_ns=log_ns, publish_time_ns=pub_ns, droppable=False)
    with SessionReader(out) as copy:
        copied = [(m.topic, m.log_time_ns, m.publish_time_ns, bytes(m.data)) for m in copy.messages()]
    assert [c for c in copied if c[0] != topics.DIAGNOSTICS] == [
        o for o in original if o[0] != topics.DIAGNOSTICS
    ]


@pytest.mark.parametrize(("idle_flush_s", "on_disk"), [(0.05, 5), (None, 0)])
def test_a_stalled_live_stream_reaches_the_disk(
    tmp_path: Path, idle_flush_s: float | None, on_disk: int
) -> None:
    """With ``idle_flush_s`` the open chunk is written once messages stop; without, it waits."""
    path = tmp_path / "stalled.mcap"
    w = SessionWriter(path, clock=VirtualClock(START_NS), session_info=INFO, idle_flush_s=idle_flush_s)
    try:
        for i in range(5):  # well inside one chunk interval
            t = START_NS + i * 1_000_000
            w.write(topics.JOINT_STATES, ArmState(t, ("a",), (float(i),)), log_time_ns=t)
        time.sleep(0.5)  # the stream stalls
        snapshot = tmp_path / "snapshot.mcap"
        snapshot.write_bytes(path.read_bytes())  # what a crash now would leave
    finally:
        w.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = SessionReader(snapshot)
    with reader:
        assert sum(1 for _ in reader.messages([topics.JOINT_STATES])) == on_disk
    with SessionReader(path) as full:
        assert sum(1 for _ in full.messages([topics.JOINT_STATES])) == 5


def test_idle_flush_must_be_positive(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="idle_flush_s"):
        SessionWriter(tmp_path / "x.mcap", clock=VirtualClock(START_NS), session_info=INFO, idle_flush_s=0.0)
