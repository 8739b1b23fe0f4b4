"""A chunked MCAP file writer with one open chunk per compression group.

``mcap.writer.Writer`` compresses every chunk of a file with one codec at a fixed zstd
level (3), closes chunks by size only and copies each payload three times. The session
writer needs a codec and level per topic, chunks closed by log time, and payloads
passed from the numpy buffer untouched, so this module frames the hot records
(Message, Chunk) itself and uses mcap's own record classes for everything else. The
output is plain MCAP: schemas and channels in the data section outside chunks, chunks
(possibly overlapping in time across groups) followed by their message indexes, CRCs on
chunks, attachments and the summary, and a full summary section.

Bytes depend only on the calls made: ids in registration order, no clock, no host.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final, Literal

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MAGIC", "Codec", "McapFile"]

MAGIC: Final = b"\x89MCAP0\r\n"
Codec = Literal["none", "lz4", "zstd"]

_MSG_HEADER: Final = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_CHUNK_HEADER: Final = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_DIRECT_WRITE: Final = 64 * 1024
_BUFFER_LIMIT: Final = 1024 * 1024
#: Chunks below this size are joined and compressed in one call; larger ones stream.
_JOIN_LIMIT: Final = 1024 * 1024


def _end(builder: RecordBuilder) -> bytes:
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class _Sink:
    """An unbuffered file with a small write buffer, exact offsets and no hidden retries."""

    def __init__(self, path: str) -> None:
        self._file = io.FileIO(path, "w")
        self._buf = bytearray()
        self.offset = 0

    def write(self, data: bytes | bytearray | memoryview) -> None:
        n = len(data)
        if n >= _DIRECT_WRITE:
            self.flush()
            self._write_all(data)
        else:
            self._buf += data
            if len(self._buf) >= _BUFFER_LIMIT:
                self.flush()
        self.offset += n

    def _write_all(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data).cast("B")
        while view.nbytes:
            written = self._file.write(view)
            if not written:
                msg = "the file accepted no bytes"
                raise OSError(msg)
            view = view[written:]

    def flush(self) -> None:
        """Hand everything to the operating system (a SIGKILL loses nothing written)."""
        if self._buf:
            data, self._buf = self._buf, bytearray()
            self._write_all(data)

    def close(self) -> None:
        self._file.close()


@dataclass(slots=True)
class _OpenChunk:
    codec: Codec
    level: int
    pieces: list[bytes | memoryview] = field(default_factory=list)
    size: int = 0
    count: int = 0
    start_ns: int = 0
    end_ns: int = 0
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)


def _compress(chunk: _OpenChunk) -> bytes | Sequence[bytes | memoryview]:
    if chunk.codec == "none":
        return chunk.pieces
    if chunk.codec == "zstd":
        import zstandard

        cctx = zstandard.ZstdCompressor(level=chunk.level)
        if chunk.size <= _JOIN_LIMIT:
            return cctx.compress(b"".join(chunk.pieces))
        cobj = cctx.compressobj(size=chunk.size)
        parts = [cobj.compress(p) for p in chunk.pieces]
        parts.append(cobj.flush())
        return b"".join(parts)
    import lz4.frame

    if chunk.size <= _JOIN_LIMIT:
        return bytes(lz4.frame.compress(b"".join(chunk.pieces), compression_level=chunk.level))
    comp = lz4.frame.LZ4FrameCompressor(compression_level=chunk.level)
    parts = [comp.begin(chunk.size)]
    parts.extend(comp.compress(p) for p in chunk.pieces)
    parts.append(comp.flush())
    return b"".join(parts)


class McapFile:
    """Low-level writer: the caller decides groups, chunk closing and record order.

    Every method raises OSError from the file unchanged; the caller turns it into a
    SessionWriteError. ``kept_messages`` counts messages whose chunk reached the OS.
    """

    def __init__(self, path: str, *, profile: str, library: str) -> None:
        self._sink = _Sink(path)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: dict[str, _OpenChunk] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_ns = 0
        self._end_ns = 0
        self.kept_messages = 0
        self.bytes_written = 0
        self._sink.write(MAGIC)
        self._write_record(Header(profile=profile, library=library))
        self._sink.flush()

    # ------------------------------------------------------------------ records

    def _write_record(self, record: Header | Schema | Channel | Metadata | Attachment | DataEnd) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = _end(builder)
        offset = self._sink.offset
        self._sink.write(data)
        return offset

    def register_schema(self, *, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record now; ids count from 1 in call order."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas[schema.id] = schema
        self._write_record(schema)
        return schema.id

    def register_channel(self, *, topic: str, message_encoding: str, schema_id: int) -> int:
        """Write a Channel record now; ids count from 1 in call order."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata={},
            schema_id=schema_id,
        )
        self._channels[channel.id] = channel
        self._write_record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record now and flush it."""
        builder = RecordBuilder()
        Metadata(name=name, metadata=data).write(builder)
        raw = _end(builder)
        self._metadata_indexes.append(MetadataIndex(offset=self._sink.offset, length=len(raw), name=name))
        self._sink.write(raw)
        self._sink.flush()

    def add_attachment(self, *, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        """Write an Attachment record (with its CRC) now and flush it."""
        builder = RecordBuilder()
        Attachment(
            create_time=log_time_ns, log_time=log_time_ns, name=name, media_type=media_type, data=data
        ).write(builder)
        raw = _end(builder)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=self._sink.offset,
                length=len(raw),
                log_time=log_time_ns,
                create_time=log_time_ns,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._sink.write(raw)
        self._sink.flush()

    # ------------------------------------------------------------------ messages

    def open_chunk(self, group: str) -> _OpenChunk | None:
        return self._chunks.get(group)

    def add_message(
        self,
        group: str,
        *,
        codec: Codec,
        level: int,
        channel_id: int,
        sequence: int,
        log_time_ns: int,
        publish_time_ns: int,
        data: bytes | memoryview,
    ) -> int:
        """Append a message to ``group``'s open chunk; returns that chunk's size (bytes)."""
        chunk = self._chunks.get(group)
        if chunk is None:
            chunk = self._chunks[group] = _OpenChunk(codec=codec, level=level, start_ns=log_time_ns)
        n = len(data)
        chunk.index.setdefault(channel_id, []).append((log_time_ns, chunk.size))
        chunk.pieces.append(
            _MSG_HEADER.pack(
                Opcode.MESSAGE, 22 + n, channel_id, sequence & 0xFFFFFFFF, log_time_ns, publish_time_ns
            )
        )
        chunk.pieces.append(data)
        chunk.size += 31 + n
        if chunk.count == 0:
            chunk.start_ns = chunk.end_ns = log_time_ns
        else:
            chunk.start_ns = min(chunk.start_ns, log_time_ns)
            chunk.end_ns = max(chunk.end_ns, log_time_ns)
        chunk.count += 1
        if self._message_count == 0:
            self._start_ns = self._end_ns = log_time_ns
        else:
            self._start_ns = min(self._start_ns, log_time_ns)
            self._end_ns = max(self._end_ns, log_time_ns)
        self._message_count += 1
        self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + 1
        return chunk.size

    def open_groups(self) -> list[tuple[str, int]]:
        """``(group, chunk start ns)`` of every open chunk, in opening order."""
        return [(g, c.start_ns) for g, c in self._chunks.items()]

    def close_chunk(self, group: str) -> None:
        """Write ``group``'s open chunk and its message indexes, then flush."""
        chunk = self._chunks.pop(group, None)
        if chunk is None or chunk.count == 0:
            return
        crc = 0
        for piece in chunk.pieces:
            crc = zlib.crc32(piece, crc)
        body = _compress(chunk)
        pieces: Sequence[bytes | memoryview] = [body] if isinstance(body, bytes) else body
        compressed_size = sum(len(p) for p in pieces)
        compression = b"" if chunk.codec == "none" else chunk.codec.encode()
        length = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + compressed_size
        start = self._sink.offset
        self._sink.write(
            _CHUNK_HEADER.pack(Opcode.CHUNK, length, chunk.start_ns, chunk.end_ns, chunk.size, crc)
            + struct.pack("<I", len(compression))
            + compression
            + struct.pack("<Q", compressed_size)
        )
        for piece in pieces:
            self._sink.write(piece)
        chunk_length = self._sink.offset - start
        index_start = self._sink.offset
        offsets: dict[int, int] = {}
        builder = RecordBuilder()
        for channel_id in sorted(chunk.index):
            offsets[channel_id] = index_start + builder.count
            MessageIndex(channel_id=channel_id, records=chunk.index[channel_id]).write(builder)
        index_data = _end(builder)
        self._sink.write(index_data)
        self._sink.flush()
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.start_ns,
                message_end_time=chunk.end_ns,
                chunk_start_offset=start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=len(index_data),
                compression=compression.decode(),
                compressed_size=compressed_size,
                uncompressed_size=chunk.size,
            )
        )
        self.kept_messages += chunk.count
        self.bytes_written = self._sink.offset

    def close_all_chunks(self) -> None:
        for group in list(self._chunks):
            self.close_chunk(group)

    @property
    def chunk_count(self) -> int:
        return len(self._chunk_indexes)

    @property
    def start_ns(self) -> int:
        """First log time (ns), 0 when no message was added."""
        return self._start_ns

    @property
    def end_ns(self) -> int:
        """Last log time (ns), 0 when no message was added."""
        return self._end_ns

    def messages_on(self, channel_id: int) -> int:
        """Messages added on ``channel_id``."""
        return self._channel_counts.get(channel_id, 0)

    # ------------------------------------------------------------------ end

    def finish(self) -> None:
        """Close every chunk, write DataEnd, the summary, the footer and the magic."""
        self.close_all_chunks()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._sink.offset
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(
            opcode: Opcode,
            records: Sequence[Schema | Channel | Statistics | ChunkIndex | AttachmentIndex | MetadataIndex],
        ) -> None:
            if not records:
                return
            begin = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + begin, group_length=builder.count - begin
                )
            )

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        stats = Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels),
            channel_message_counts=dict(sorted(self._channel_counts.items())),
            chunk_count=len(self._chunk_indexes),
            message_count=self._message_count,
            message_end_time=self._end_ns,
            message_start_time=self._start_ns,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = _end(builder)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._sink.write(summary)
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(
            footer
        )
        self._sink.write(_end(footer))
        self._sink.write(MAGIC)
        self._sink.flush()
        self.bytes_written = self._sink.offset

    def close(self) -> None:
        """Close the file descriptor (after finish, or after an error, as it stands)."""
        self._sink.close()
