"""The session writer: typed values in, one MCAP file (profile ros2, CDR) out.

Producers on any thread call :meth:`SessionWriter.write`; it encodes the value on the
calling thread (an image is one memcpy), stamps it with a per-topic sequence number and
puts it on a bounded queue. One writer thread frames messages into chunks, one open
chunk per compression group, and closes a chunk when its log-time span reaches
``chunk_interval_ns`` or its size reaches ``chunk_size``: a crash loses at most that.
A full queue drops the message and counts the drop (its sequence number stays a hole in
the file, so a reader sees it too); nothing is lost silently.

Chunk boundaries depend only on log times and sizes, and schema/channel ids follow the
order of first use, so the same messages with the same log times give the same bytes.
A live recording may add ``idle_flush_s``: when no message has arrived for that long
(the writer thread's monotonic wait), the open chunks are closed, so a stalled stream
cannot hold its last messages in memory; this makes chunk boundaries depend on timing,
so it is off by default and off for every virtual-clock session (demo, replay).
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from grasplog import topics
from grasplog.codecs_sensor import enc_color
from grasplog.errors import ConfigError, InputError, SessionWriteError, TopicError
from grasplog.recorder.clock import Clock
from grasplog.recorder.compression import (
    DEFAULT_TOPIC_COMPRESSION,
    Compression,
    default_compression_for,
    library_id,
)
from grasplog.recorder.mcap_file import McapFile
from grasplog.recorder.metadata import (
    META_CALIBRATION,
    META_HEALTH,
    META_MODELS,
    META_PIPELINE,
    META_SESSION,
    META_TIMING,
    SessionInfo,
    calibration_to_metadata,
    health_to_metadata,
)
from grasplog.recorder.writer_health import FileHealth
from grasplog.rosmsg import typestore
from grasplog.types import (
    CameraCalibration,
    ColorImage,
    Diagnostics,
    PipelineOutput,
    TopicHealth,
    Transform,
)

__all__ = [
    "DEFAULT_TOPIC_COMPRESSION",
    "Compression",
    "SessionWriter",
    "WriteSummary",
]


@dataclass(frozen=True, slots=True)
class WriteSummary:
    """What a closed session holds.

    Attributes:
        path: The session file.
        messages: Messages written per topic.
        dropped: Messages dropped per topic (queue full).
        chunks: Chunks written.
        bytes_written: File size (bytes).
        start_ns: First log time (ns), 0 when empty.
        end_ns: Last log time (ns), 0 when empty.
    """

    path: str
    messages: Mapping[str, int]
    dropped: Mapping[str, int]
    chunks: int
    bytes_written: int
    start_ns: int
    end_ns: int

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def summary(self) -> str:
        """One line for a user."""
        seconds = (self.end_ns - self.start_ns) / 1e9
        drops = f", {self.total_dropped} dropped" if self.total_dropped else ", nothing dropped"
        return (
            f"wrote {self.path}: {self.total_messages} messages on {len(self.messages)} topics over "
            f"{seconds:.2f} s in {self.chunks} chunks, {self.bytes_written / 1e6:.1f} MB{drops}"
        )


@dataclass(frozen=True, slots=True)
class _Msg:
    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes | memoryview


@dataclass(frozen=True, slots=True)
class _Meta:
    name: str
    data: dict[str, str]


@dataclass(frozen=True, slots=True)
class _Attach:
    name: str
    media_type: str
    data: bytes
    log_time_ns: int


@dataclass(frozen=True, slots=True)
class _Flush:
    done: threading.Event


_Item = _Msg | _Meta | _Attach | _Flush


def _stamp_of(value: Any, default: int) -> int:
    stamp = getattr(value, "stamp_ns", None)
    if isinstance(stamp, int):
        return stamp
    if isinstance(value, (tuple, list)) and value and isinstance(getattr(value[0], "stamp_ns", None), int):
        return int(value[0].stamp_ns)
    return default


class SessionWriter:
    """Write a session to ``path`` (see the module docstring for the threading model).

    Args:
        path: The .mcap file to create (overwritten).
        clock: Where log times come from when ``write`` is given none.
        session_info: The ``grasplog.session`` record, supplied by the caller.
        compression: Per-topic chunk compression, overriding the defaults.
        default_compression: Compression of every topic not in ``compression``; None
            takes :data:`DEFAULT_TOPIC_COMPRESSION` (zstd-3 for small topics).
        chunk_interval_ns: Close a chunk once log time has moved this far past its
            first message (ns).
        chunk_size: Close a chunk once it holds this many bytes (uncompressed).
        color_encoding: ``raw`` keeps colour lossless; ``jpeg`` records ColorImages
            written to COLOR_IMAGE on COLOR_COMPRESSED instead.
        jpeg_quality: JPEG quality (1-100) for ``color_encoding="jpeg"``.
        queue_size: Messages the queue holds before it drops.
        queue_bytes: Payload bytes the queue holds before it drops.
        diagnostics_interval_ns: Log-time period of ``/diagnostics`` messages; 0 = only
            one at close.
        idle_flush_s: Close the open chunks once no message has arrived for this long
            (s, live sessions); None = never (the bytes then depend on log times only).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        clock: Clock,
        session_info: SessionInfo,
        compression: Mapping[str, Compression] | None = None,
        default_compression: Compression | None = None,
        chunk_interval_ns: int = 250_000_000,
        chunk_size: int = 4 * 1024 * 1024,
        color_encoding: Literal["raw", "jpeg"] = "raw",
        jpeg_quality: int = 90,
        queue_size: int = 1024,
        queue_bytes: int = 512 * 1024 * 1024,
        diagnostics_interval_ns: int = 1_000_000_000,
        idle_flush_s: float | None = None,
    ) -> None:
        if color_encoding not in ("raw", "jpeg"):
            msg = f"color_encoding must be 'raw' or 'jpeg', got {color_encoding!r}"
            raise ConfigError(msg)
        if not 1 <= jpeg_quality <= 100:
            msg = f"jpeg_quality runs from 1 to 100, got {jpeg_quality}"
            raise ConfigError(msg)
        if chunk_interval_ns <= 0 or chunk_size <= 0 or queue_size <= 0 or queue_bytes <= 0:
            msg = "chunk_interval_ns, chunk_size, queue_size and queue_bytes must be > 0"
            raise ConfigError(msg)
        if idle_flush_s is not None and not idle_flush_s > 0:
            msg = f"idle_flush_s must be > 0 seconds or None, got {idle_flush_s}"
            raise ConfigError(msg)
        for topic in compression or {}:
            topics.spec_for(topic)
        self._idle_flush_s = idle_flush_s
        self.path = os.fspath(path)
        self._clock = clock
        self._overrides = dict(compression or {})
        self._default = default_compression
        self._chunk_interval_ns = chunk_interval_ns
        self._chunk_size = chunk_size
        self._jpeg = color_encoding == "jpeg"
        self._jpeg_quality = jpeg_quality
        self._queue_size = queue_size
        self._queue_bytes = queue_bytes
        self._diag_interval_ns = diagnostics_interval_ns

        # Producer side (guarded by _cond).
        self._cond = threading.Condition()
        self._queue: collections.deque[_Item] = collections.deque()
        self._queued_msgs = 0
        self._queued_bytes = 0
        self._sequence: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._stopping = False
        self._closed = False
        self._error: SessionWriteError | None = None
        self._jpeg_cache: tuple[ColorImage, memoryview] | None = None
        self._timing: dict[str, str] | None = None
        self._summary: WriteSummary | None = None

        # Writer-thread side.
        self._file_health = FileHealth()
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._now_log_ns = -1
        self._next_diag_ns: int | None = None
        self._diag_sequence = 0

        try:
            self._file = McapFile(self.path, profile=topics.PROFILE, library=library_id())
        except OSError as err:
            msg = f"cannot create session {self.path}: {err.strerror or err}; choose a writable path with free space"
            raise SessionWriteError(msg, path=self.path, kept_messages=0) from err
        try:
            self._file.add_metadata(META_SESSION, session_info.to_metadata())
        except OSError as err:
            self._file.close()
            msg = f"cannot create session {self.path}: {err.strerror or err}; choose a writable path with free space"
            raise SessionWriteError(msg, path=self.path, kept_messages=0) from err
        self._thread = threading.Thread(target=self._run, name=f"grasplog-writer:{self.path}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ context

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ producers

    def compression_for(self, topic: str) -> Compression:
        """The chunk compression ``topic`` is written with."""
        if topic in self._overrides:
            return self._overrides[topic]
        if self._default is not None:
            return self._default
        return default_compression_for(topic)

    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._stopping:
            msg = f"session {self.path} is closed; open a new SessionWriter to record more"
            raise SessionWriteError(msg, path=self.path, kept_messages=self._file.kept_messages)

    def _enqueue(self, item: _Meta | _Attach | _Flush) -> None:
        """Queue a control item (never dropped, not counted against the queue's size)."""
        with self._cond:
            self._check_open()
            self._queue.append(item)
            self._cond.notify()

    def _put_message(
        self,
        topic: str,
        data: memoryview | bytes,
        log_time_ns: int,
        publish_time_ns: int,
        *,
        droppable: bool = True,
    ) -> None:
        if log_time_ns < 0:
            msg = f"a log time must be >= 0 ns, got {log_time_ns} on {topic}"
            raise InputError(msg)
        n = len(data)
        with self._cond:
            self._check_open()
            sequence = self._sequence.get(topic, 0)
            self._sequence[topic] = sequence + 1
            if droppable and (
                self._queued_msgs >= self._queue_size or self._queued_bytes + n > self._queue_bytes
            ):
                self._dropped[topic] = self._dropped.get(topic, 0) + 1
                return
            self._queue.append(_Msg(topic, log_time_ns, publish_time_ns, sequence, data))
            self._queued_msgs += 1
            self._queued_bytes += n
            self._cond.notify()

    def _jpeg_bytes(self, img: ColorImage) -> memoryview:
        with self._cond:
            cached = self._jpeg_cache
        if cached is not None and cached[0] is img:
            return cached[1]
        try:
            msg = enc_color(img, compressed_format="jpeg", jpeg_quality=self._jpeg_quality)
            data: memoryview = typestore().serialize_cdr(msg, "sensor_msgs/msg/CompressedImage")
        except TopicError:
            raise
        except (AttributeError, TypeError, ValueError) as err:
            text = f"cannot JPEG-encode a {type(img).__name__} for {topics.COLOR_COMPRESSED}: {err}"
            raise TopicError(text) from err
        with self._cond:
            self._jpeg_cache = (img, data)
        return data

    def encode_decode_color(self, img: ColorImage) -> ColorImage:
        """The frame the pipeline must see: ``img`` itself when colour is raw, else
        ``img`` through this writer's JPEG encoder and back (DESIGN.md §6).

        The encoded bytes are kept, so writing the same ``img`` next costs no second
        encode.
        """
        if not self._jpeg:
            return img
        decoded: ColorImage = topics.decode(topics.COLOR_COMPRESSED, self._jpeg_bytes(img))
        return decoded

    def write(self, topic: str, value: Any, *, log_time_ns: int | None = None) -> None:
        """Queue ``value`` (a grasplog type) on ``topic`` at ``log_time_ns`` (default: the clock).

        Raises TopicError when the value does not encode for the topic, and
        SessionWriteError once the writer has failed or was closed.
        """
        self._check_open()
        log_ns = self._clock.now_ns() if log_time_ns is None else log_time_ns
        if self._jpeg and topic == topics.COLOR_IMAGE and isinstance(value, ColorImage):
            topic = topics.COLOR_COMPRESSED
            data = self._jpeg_bytes(value)
        else:
            data = topics.encode(topic, value)
        self._put_message(topic, data, log_ns, _stamp_of(value, log_ns))

    def write_encoded(
        self,
        topic: str,
        data: bytes | memoryview,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        droppable: bool = True,
    ) -> None:
        """Queue CDR bytes already encoded for ``topic`` (copying a recorded message).

        ``droppable=False`` bypasses the queue limits (replay: nothing may be dropped;
        the queue then grows without bound while the writer catches up).
        """
        self._check_open()
        topics.spec_for(topic)
        self._put_message(topic, data, log_time_ns, publish_time_ns, droppable=droppable)

    def write_output(self, output: PipelineOutput, *, log_time_ns: int | None = None) -> None:
        """Write every stage output that is not None, in stage order, at one log time."""
        log_ns = self._clock.now_ns() if log_time_ns is None else log_time_ns
        for topic, value in topics.output_messages(output):
            self.write(topic, value, log_time_ns=log_ns)

    def set_calibration(self, calib: CameraCalibration) -> None:
        """Record ``grasplog.calibration`` now, and the extrinsics on ``/tf_static``."""
        log_ns = self._clock.now_ns()
        self._enqueue(_Meta(META_CALIBRATION, calibration_to_metadata(calib)))
        transforms = []
        if calib.T_base_from_world is not None:
            transforms.append(Transform(log_ns, "base_link", "world", calib.T_base_from_world))
        if calib.T_world_from_camera is not None:
            transforms.append(Transform(log_ns, "world", calib.color.frame_id, calib.T_world_from_camera))
        if calib.T_tool0_from_camera is not None:
            transforms.append(Transform(log_ns, "tool0", calib.color.frame_id, calib.T_tool0_from_camera))
        if transforms:
            data = topics.encode(topics.TF_STATIC, tuple(transforms))
            self._put_message(topics.TF_STATIC, data, log_ns, log_ns, droppable=False)

    def set_pipeline(
        self, config_canonical_json: str, config_sha256: str, models: Sequence[tuple[str, str]]
    ) -> None:
        """Record ``grasplog.pipeline`` (config and its hash) and ``grasplog.models``."""
        actual = hashlib.sha256(config_canonical_json.encode()).hexdigest()
        if actual != config_sha256:
            msg = f"the pipeline config hashes to {actual}, not the {config_sha256} given; pass config.sha256() of the same config"
            raise ConfigError(msg)
        try:
            json.loads(config_canonical_json)
        except ValueError as err:
            msg = f"the pipeline config must be canonical JSON, it does not parse: {err}"
            raise ConfigError(msg) from err
        self._enqueue(_Meta(META_PIPELINE, {"config": config_canonical_json, "sha256": config_sha256}))
        self._enqueue(_Meta(META_MODELS, dict(models)))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record now (ordered with the messages queued before it)."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            msg = f"metadata {name!r} must map str to str"
            raise InputError(msg)
        self._enqueue(_Meta(name, dict(data)))

    def add_attachment(self, name: str, data: bytes, media_type: str) -> None:
        """Write an attachment (e.g. the URDF) at the clock's time."""
        self._enqueue(_Attach(name, media_type, bytes(data), self._clock.now_ns()))

    def set_timing(self, timing: Mapping[str, str]) -> None:
        """Per-stage latency, written as ``grasplog.timing`` at close (outside identity)."""
        with self._cond:
            self._timing = dict(timing)

    def flush(self) -> None:
        """Block until everything queued so far is on disk in closed chunks."""
        done = threading.Event()
        self._enqueue(_Flush(done))
        while not done.wait(0.05):
            if self._error is not None or not self._thread.is_alive():
                break
        if self._error is not None:
            raise self._error

    @property
    def kept_messages(self) -> int:
        """Messages in chunks that reached the operating system."""
        return self._file.kept_messages

    def health(self) -> Diagnostics:
        """Per-topic counters now: received and dropped by producers, written by the thread."""
        with self._cond:
            producer = {t: (n, self._dropped.get(t, 0)) for t, n in self._sequence.items()}
            counters = self._file_health.snapshot(producer)
            error = self._error
        dropped = sum(t.dropped for t in counters)
        level: Literal["ok", "warn", "error"] = "error" if error else "warn" if dropped else "ok"
        message = str(error) if error else f"{dropped} messages dropped" if dropped else "ok"
        return Diagnostics(stamp_ns=self._clock.now_ns(), topics=counters, level=level, message=message)

    # ------------------------------------------------------------------ writer thread

    def _fail(self, err: BaseException) -> None:
        kept = self._file.kept_messages
        reason = err.strerror if isinstance(err, OSError) and err.strerror else f"{type(err).__name__}: {err}"
        msg = (
            f"writing session {self.path} failed ({reason}); the file keeps {kept} messages up to its last "
            f"complete chunk: free space and run `grasplog recover {self.path} -o FIXED.mcap`"
        )
        with self._cond:
            self._error = SessionWriteError(msg, path=self.path, kept_messages=kept)
            self._queue.clear()
            self._queued_msgs = self._queued_bytes = 0
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            idle = False
            with self._cond:
                while not self._queue and not self._stopping:
                    if not self._cond.wait(timeout=self._idle_flush_s):
                        idle = True
                        break
                if not self._queue and not idle:
                    return
                batch = list(self._queue)
                self._queue.clear()
            if idle:
                try:
                    self._flush_open_chunks()
                except Exception as err:  # noqa: BLE001 - any failure stops the writer, kept as SessionWriteError
                    self._fail(err)
                    return
            for item in batch:
                try:
                    self._process(item)
                except Exception as err:  # noqa: BLE001 - any failure stops the writer, kept as SessionWriteError
                    self._fail(err)
                    return
                if isinstance(item, _Msg):
                    with self._cond:
                        self._queued_msgs -= 1
                        self._queued_bytes -= len(item.data)

    def _flush_open_chunks(self) -> None:
        """Close every open chunk (writer thread; the stream has stalled)."""
        for group, _start_ns in list(self._file.open_groups()):
            self._file.close_chunk(group)

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            msgtype = topics.spec_for(topic).msgtype
            schema = self._schemas.get(msgtype)
            if schema is None:
                schema = self._file.register_schema(
                    name=msgtype, encoding="ros2msg", data=topics.schema_text(msgtype).encode()
                )
                self._schemas[msgtype] = schema
            channel = self._file.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
            self._channels[topic] = channel
        return channel

    def _add(self, msg: _Msg) -> None:
        comp = self.compression_for(msg.topic)
        size = self._file.add_message(
            comp.key,
            codec=comp.codec,
            level=comp.level,
            channel_id=self._channel(msg.topic),
            sequence=msg.sequence,
            log_time_ns=msg.log_time_ns,
            publish_time_ns=msg.publish_time_ns,
            data=msg.data,
        )
        if size >= self._chunk_size:
            self._file.close_chunk(comp.key)
        if msg.log_time_ns > self._now_log_ns:
            self._now_log_ns = msg.log_time_ns
            for group, start_ns in self._file.open_groups():
                if self._now_log_ns - start_ns >= self._chunk_interval_ns:
                    self._file.close_chunk(group)

    def _process(self, item: _Item) -> None:
        if isinstance(item, _Msg):
            self._add(item)
            self._file_health.record(item.topic, sequence=item.sequence, log_time_ns=item.log_time_ns)
            if self._diag_interval_ns > 0:
                if self._next_diag_ns is None:
                    self._next_diag_ns = item.log_time_ns + self._diag_interval_ns
                elif self._now_log_ns >= self._next_diag_ns:
                    self._write_diagnostics(self._file_health.snapshot())
                    self._next_diag_ns = self._now_log_ns + self._diag_interval_ns
        elif isinstance(item, _Meta):
            self._file.add_metadata(item.name, item.data)
        elif isinstance(item, _Attach):
            self._file.add_attachment(
                name=item.name, media_type=item.media_type, data=item.data, log_time_ns=item.log_time_ns
            )
        else:
            self._file.close_all_chunks()
            item.done.set()

    def _write_diagnostics(self, counters: tuple[TopicHealth, ...]) -> None:
        dropped = sum(t.dropped for t in counters)
        diag = Diagnostics(
            stamp_ns=max(self._now_log_ns, 0),
            topics=counters,
            level="warn" if dropped else "ok",
            message=f"{dropped} messages dropped" if dropped else "ok",
        )
        data = topics.encode(topics.DIAGNOSTICS, diag)
        self._add(_Msg(topics.DIAGNOSTICS, diag.stamp_ns, diag.stamp_ns, self._diag_sequence, data))
        self._diag_sequence += 1

    # ------------------------------------------------------------------ close

    def close(self) -> WriteSummary:
        """Drain the queue, write health, timing, the summary and the footer.

        Call it once every producer has stopped. Raises SessionWriteError when the
        file could not be completed (it then holds ``kept_messages`` recoverable ones).
        """
        with self._cond:
            if self._summary is not None:
                return self._summary
            self._stopping = True
            self._cond.notify_all()
        self._thread.join()
        if self._error is None:
            try:
                self._finish()
            except Exception as err:  # noqa: BLE001 - kept as SessionWriteError below
                self._fail(err)
        self._file.close()
        if self._error is not None:
            raise self._error
        return self._summary  # type: ignore[return-value]

    def _finish(self) -> None:
        with self._cond:
            producer = {t: (n, self._dropped.get(t, 0)) for t, n in self._sequence.items()}
            timing = self._timing
        counters = self._file_health.snapshot(producer)
        if self._now_log_ns >= 0:
            self._write_diagnostics(counters)
        self._file.close_all_chunks()
        self._file.add_metadata(META_HEALTH, health_to_metadata(counters))
        if timing is not None:
            self._file.add_metadata(META_TIMING, timing)
        self._file.finish()
        stats = {t.topic: t for t in counters}
        self._summary = WriteSummary(
            path=self.path,
            messages={t: self._file.messages_on(c) for t, c in sorted(self._channels.items())},
            dropped={t: s.dropped for t, s in stats.items() if s.dropped},
            chunks=self._file.chunk_count,
            bytes_written=self._file.bytes_written,
            start_ns=self._file.start_ns,
            end_ns=self._file.end_ns,
        )
