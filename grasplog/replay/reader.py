"""The session reader: topics, metadata, health and typed messages in total order.

Messages come out in the replay order of DESIGN.md §3, ``(log_time, channel id,
sequence)``, merged across chunks (chunks of different compression groups overlap in
time) with only the chunks that overlap in memory. CRCs are checked on every chunk,
attachment and the summary. A session of a newer major format version is refused; a
file without a footer is read up to its last intact record, with a warning.
"""

from __future__ import annotations

import heapq
import json
import os
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

from grasplog import topics
from grasplog.errors import FormatVersionError, SessionReadError, TopicError
from grasplog.recorder.metadata import (
    META_CALIBRATION,
    META_HEALTH,
    META_PIPELINE,
    META_SESSION,
    SessionInfo,
    calibration_from_metadata,
    health_from_metadata,
)
from grasplog.replay.mcap_scan import (
    ChunkRef,
    FileLayout,
    RawMessage,
    channel_stats_from_indexes,
    read_attachment,
    read_chunk,
    read_layout,
)
from grasplog.types import CameraCalibration, Diagnostics, TopicHealth

__all__ = ["Message", "SessionAttachment", "SessionReader", "TopicSummary"]


@dataclass(frozen=True, slots=True)
class Message:
    """One message of a session.

    Attributes:
        topic: Channel topic.
        msgtype: ROS 2 type name from the schema (``sensor_msgs/msg/Image``).
        log_time_ns: When the recorder received it (ns).
        publish_time_ns: Capture stamp of sensor data, else the log time (ns).
        sequence: Per-topic counter assigned by the writer (holes are drops).
        channel_id: MCAP channel id.
        data: The CDR bytes (a view into the decompressed chunk).
        value: The decoded grasplog value, or None (``decode=False`` or a topic
            outside the catalogue).
    """

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    channel_id: int
    data: bytes | memoryview
    value: Any = None


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """One topic: type, message count, first and last log time (ns), mean rate (Hz)."""

    name: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int
    rate_hz: float


@dataclass(frozen=True, slots=True)
class SessionAttachment:
    """An attachment (e.g. the URDF): name, media type, log time (ns), bytes."""

    name: str
    media_type: str
    log_time_ns: int
    data: bytes


def _major(version: str) -> int:
    try:
        return int(version.split(".", 1)[0])
    except ValueError:
        return -1


class SessionReader:
    """Open a session file for reading.

    Args:
        path: The .mcap file.
        strict: Raise SessionReadError on any corrupt chunk or undecodable message
            (replay, goldens, tests). ``False`` skips them with a warning (recover).
    """

    def __init__(self, path: str | os.PathLike[str], *, strict: bool = True) -> None:
        self.path = os.fspath(path)
        self.strict = strict
        try:
            self._file: BinaryIO = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as err:
            msg = f"cannot open session {self.path}: {err.strerror or err}; check the path"
            raise SessionReadError(msg) from err
        try:
            self._layout: FileLayout = read_layout(self._file, self.path, strict=strict)
            self._check_profile_and_version()
        except BaseException:
            self._file.close()
            raise
        self._info = self._session_info()
        if self._layout.truncated:
            warnings.warn(
                f"{self.path} is truncated ({'; '.join(self._layout.problems)}): recovered "
                f"{self._layout.message_count} messages up to its last intact record",
                stacklevel=2,
            )

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def _check_profile_and_version(self) -> None:
        layout = self._layout
        if layout.profile and layout.profile != topics.PROFILE:
            msg = f"{self.path} has MCAP profile {layout.profile!r}; grasplog sessions use {topics.PROFILE!r}"
            raise SessionReadError(msg)
        version = self.metadata().get(META_SESSION, {}).get("format_version", "")
        if version and _major(version) != _major(topics.FORMAT_VERSION):
            if _major(version) > _major(topics.FORMAT_VERSION):
                msg = (
                    f"{self.path} is in session format {version}, newer than the {topics.FORMAT_VERSION} this "
                    f"grasplog reads: upgrade grasplog to one that reads format {_major(version)}.x"
                )
                raise FormatVersionError(msg)
            msg = f"{self.path} is in session format {version}, which this grasplog ({topics.FORMAT_VERSION}) cannot read"
            raise FormatVersionError(msg)

    def _session_info(self) -> SessionInfo | None:
        record = self.metadata().get(META_SESSION)
        return None if record is None else SessionInfo.from_metadata(record)

    # ------------------------------------------------------------------ facts

    @property
    def format_version(self) -> str:
        """The session format version ('' for an MCAP file grasplog did not write)."""
        return "" if self._info is None else self._info.format_version

    @property
    def session_info(self) -> SessionInfo | None:
        """The ``grasplog.session`` record, parsed."""
        return self._info

    @property
    def truncated(self) -> bool:
        """True when the file has no intact footer (it was read by scanning)."""
        return self._layout.truncated

    @property
    def data_complete(self) -> bool:
        """True when nothing was cut off the data section (even if the footer was)."""
        return self._layout.data_complete

    @property
    def recovered_messages(self) -> int:
        """Messages readable in the file (all of them for an intact file)."""
        return self._layout.message_count

    @property
    def problems(self) -> tuple[str, ...]:
        """What was found wrong with the file, one sentence each."""
        return tuple(self._layout.problems)

    @property
    def library(self) -> str:
        """The writer library named in the MCAP header."""
        return self._layout.library

    @property
    def summary_message_count(self) -> int | None:
        """The message count the summary claims (None without a summary)."""
        stats = self._layout.statistics
        return None if stats is None else stats.message_count

    def channel_schema(self, channel_id: int) -> tuple[str, str, str, bytes]:
        """``(message encoding, schema name, schema encoding, schema data)`` of a channel."""
        channel = self._layout.channels[channel_id]
        schema = self._layout.schemas.get(channel.schema_id)
        if schema is None:
            return channel.message_encoding, "", "", b""
        return channel.message_encoding, schema.name, schema.encoding, schema.data

    @property
    def chunk_count(self) -> int:
        return len(self._layout.chunks)

    def compression_stats(self) -> dict[str, tuple[int, int, int]]:
        """Per codec ('' = none): (chunks, compressed bytes, uncompressed bytes)."""
        out: dict[str, tuple[int, int, int]] = {}
        for ref in self._layout.chunks:
            n, c, u = out.get(ref.compression, (0, 0, 0))
            out[ref.compression] = (n + 1, c + ref.compressed_size, u + ref.uncompressed_size)
        return dict(sorted(out.items()))

    @property
    def message_count(self) -> int:
        return self._layout.message_count

    def _stats(self) -> dict[int, tuple[int, int, int]]:
        if self._layout.channel_stats is None and self._layout.complete:
            self._layout.channel_stats = channel_stats_from_indexes(self._file, self._layout)
        if self._layout.channel_stats is None:
            stats: dict[int, tuple[int, int, int]] = {}
            for m in self._iter_raw(None, None, None):
                count, first, last = stats.get(m.channel_id, (0, m.log_time_ns, m.log_time_ns))
                stats[m.channel_id] = (count + 1, min(first, m.log_time_ns), max(last, m.log_time_ns))
            self._layout.channel_stats = stats
        return self._layout.channel_stats

    @property
    def start_ns(self) -> int:
        """First log time (ns), 0 for an empty session."""
        stats = self._stats()
        return min((s[1] for s in stats.values()), default=0)

    @property
    def end_ns(self) -> int:
        """Last log time (ns), 0 for an empty session."""
        stats = self._stats()
        return max((s[2] for s in stats.values()), default=0)

    def _msgtype(self, channel_id: int) -> str:
        channel = self._layout.channels[channel_id]
        schema = self._layout.schemas.get(channel.schema_id)
        return "" if schema is None else schema.name

    def topics(self) -> dict[str, TopicSummary]:
        """Every topic with at least one channel, sorted by name."""
        stats = self._stats()
        out: dict[str, TopicSummary] = {}
        for channel_id, channel in sorted(self._layout.channels.items(), key=lambda kv: kv[1].topic):
            count, first, last = stats.get(channel_id, (0, 0, 0))
            prev = out.get(channel.topic)
            if prev is not None:
                count, first, last = prev.count + count, min(prev.first_ns, first), max(prev.last_ns, last)
            rate = (count - 1) * 1e9 / (last - first) if count > 1 and last > first else 0.0
            out[channel.topic] = TopicSummary(
                channel.topic, self._msgtype(channel_id), count, first, last, rate
            )
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name wins)."""
        return {name: dict(data) for name, data in self._layout.metadata}

    def attachments(self) -> list[SessionAttachment]:
        """Every attachment, CRC checked."""
        out = []
        for ref in self._layout.attachments:
            log_ns, data = read_attachment(self._file, self.path, ref)
            out.append(SessionAttachment(ref.name, ref.media_type, log_ns, data))
        return out

    def calibration(self) -> CameraCalibration | None:
        """The ``grasplog.calibration`` record, parsed (None when absent)."""
        record = self.metadata().get(META_CALIBRATION)
        return None if record is None else calibration_from_metadata(record)

    def pipeline_config(self) -> dict[str, Any] | None:
        """The resolved pipeline config stored in ``grasplog.pipeline`` (None when absent)."""
        record = self.metadata().get(META_PIPELINE)
        if record is None or "config" not in record:
            return None
        try:
            config = json.loads(record["config"])
        except ValueError as err:
            msg = f"{self.path}: the {META_PIPELINE} config is not JSON ({err})"
            raise SessionReadError(msg) from err
        if not isinstance(config, dict):
            msg = f"{self.path}: the {META_PIPELINE} config is a JSON {type(config).__name__}, not an object"
            raise SessionReadError(msg)
        return config

    def config_sha256(self) -> str | None:
        """The config hash recorded with the pipeline config (None when absent)."""
        return self.metadata().get(META_PIPELINE, {}).get("sha256")

    def health(self) -> dict[str, TopicHealth]:
        """Recorder counters per topic: ``grasplog.health``, else the last ``/diagnostics``."""
        record = self.metadata().get(META_HEALTH)
        if record is not None:
            return health_from_metadata(record)
        last: Diagnostics | None = None
        if topics.DIAGNOSTICS in self.topics():
            for msg in self.messages([topics.DIAGNOSTICS]):
                last = msg.value
        return {} if last is None else {t.topic: t for t in last.topics}

    # ------------------------------------------------------------------ messages

    def _channel_filter(self, wanted: Iterable[str] | None) -> set[int] | None:
        if wanted is None:
            return None
        names = {wanted} if isinstance(wanted, str) else set(wanted)
        return {cid for cid, ch in self._layout.channels.items() if ch.topic in names}

    def _read_chunk(self, ref: ChunkRef) -> list[RawMessage]:
        try:
            return read_chunk(self._file, self.path, ref)
        except SessionReadError as err:
            if self.strict:
                raise
            warnings.warn(f"skipped a corrupt chunk: {err}", stacklevel=3)
            return []

    def _iter_raw(
        self, channels: set[int] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[RawMessage]:
        """Raw messages in total order ``(log_time, channel, sequence)``."""

        def keep(m: RawMessage) -> bool:
            if channels is not None and m.channel_id not in channels:
                return False
            if start_ns is not None and m.log_time_ns < start_ns:
                return False
            return end_ns is None or m.log_time_ns < end_ns

        keep_all = channels is None and start_ns is None and end_ns is None

        refs = [
            r
            for r in self._layout.chunks
            if (start_ns is None or r.end_ns >= start_ns)
            and (end_ns is None or r.start_ns < end_ns)
            and (channels is None or r.channels is None or not channels.isdisjoint(r.channels))
        ]
        refs.sort(key=lambda r: (r.start_ns, r.offset))
        heap: list[tuple[int, int, int, int, int, RawMessage | None]] = []
        counter = 0
        for m in self._layout.loose:
            if keep(m):
                heap.append((m.log_time_ns, 1, m.channel_id, m.sequence, counter, m))
                counter += 1
        heapq.heapify(heap)
        next_ref = 0
        while heap or next_ref < len(refs):
            # A chunk is expanded before any message at or after its start time leaves.
            if next_ref < len(refs) and (not heap or refs[next_ref].start_ns <= heap[0][0]):
                for m in self._read_chunk(refs[next_ref]):
                    if keep_all or keep(m):
                        heapq.heappush(heap, (m.log_time_ns, 1, m.channel_id, m.sequence, counter, m))
                        counter += 1
                next_ref += 1
                continue
            item = heapq.heappop(heap)[5]
            assert item is not None
            yield item

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        decode: bool = True,
    ) -> Iterator[Message]:
        """Messages in total order, filtered by topic and by log time ``[start_ns, end_ns)``.

        With ``decode=True`` each catalogue topic's value is decoded to its grasplog type;
        a message that does not decode raises SessionReadError (or, not strict, is
        yielded with ``value=None`` after a warning).
        """
        from grasplog import topics as catalogue

        channels = self._channel_filter(topics)
        # channel id -> (topic, msgtype, decodable), looked up once per channel, not per message.
        facts: dict[int, tuple[str, str, bool]] = {}
        for raw in self._iter_raw(channels, start_ns, end_ns):
            fact = facts.get(raw.channel_id)
            if fact is None:
                topic = self._layout.channels[raw.channel_id].topic
                fact = facts[raw.channel_id] = (topic, self._msgtype(raw.channel_id), _known(topic))
            topic, msgtype, known = fact
            value = None
            if decode and known:
                try:
                    value = catalogue.decode(topic, raw.data, msgtype=msgtype)
                except TopicError as err:
                    text = f"{self.path}: message {raw.sequence} on {topic} at {raw.log_time_ns} ns does not decode: {err}"
                    if self.strict:
                        raise SessionReadError(text) from err
                    warnings.warn(text, stacklevel=2)
            yield Message(
                topic=topic,
                msgtype=msgtype,
                log_time_ns=raw.log_time_ns,
                publish_time_ns=raw.publish_time_ns,
                sequence=raw.sequence,
                channel_id=raw.channel_id,
                data=raw.data,
                value=value,
            )


def _known(topic: str) -> bool:
    try:
        topics.spec_for(topic)
    except TopicError:
        return False
    return True
