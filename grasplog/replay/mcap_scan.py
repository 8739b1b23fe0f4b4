"""Low-level MCAP reading: the layout of a file, from its summary or by scanning it.

A complete file is read through its summary (CRC checked). A file without a valid
footer — a killed writer, a full disk, a cut copy — is scanned record by record up to
its last intact record; every chunk met is decompressed and CRC-checked once, so the
number of recoverable messages is known before any is read. Any failure of mcap,
zstd or lz4 comes out as a :class:`~grasplog.errors.SessionReadError`.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Final

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from grasplog.errors import SessionReadError

__all__ = [
    "AttachmentRef",
    "ChunkRef",
    "FileLayout",
    "RawMessage",
    "channel_stats_from_indexes",
    "read_chunk",
    "read_layout",
]

MAGIC: Final = b"\x89MCAP0\r\n"
_FOOTER_LEN: Final = 1 + 8 + 20
_RECORD: Final = struct.Struct("<BQ")
_MSG: Final = struct.Struct("<HIQQ")
_CHUNK: Final = struct.Struct("<QQQI")


def _pick_crc32() -> Callable[[Any, int], int]:
    """The fastest available CRC-32 (IEEE, as zlib's): ISA-L's is ~5x zlib's on chunk-sized buffers."""
    try:
        from isal.isal_zlib import crc32 as fast
    except ImportError:  # isal is a dependency, but a reader without it is still correct
        return zlib.crc32
    return fast


#: CRC-32 of a buffer, continuing from a previous value (``crc32(data, start)``).
_crc32: Final = _pick_crc32()
#: Refuse records claiming more than this (a corrupt length must not allocate 2^60 bytes).
_RECORD_LIMIT: Final = 4 * 2**30


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One message as stored: ids, sequence, times (ns) and its CDR bytes."""

    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: memoryview


@dataclass(frozen=True, slots=True)
class ChunkRef:
    """Where a chunk is and what it spans (log time, ns).

    ``channels`` is None when unknown (no message index), else the channel ids in it.
    """

    offset: int
    length: int
    start_ns: int
    end_ns: int
    channels: frozenset[int] | None
    compression: str = ""
    compressed_size: int = 0
    uncompressed_size: int = 0


@dataclass(frozen=True, slots=True)
class AttachmentRef:
    offset: int
    length: int
    name: str
    media_type: str


@dataclass(slots=True)
class FileLayout:
    """What a file holds, however it was found.

    Attributes:
        complete: The footer and summary were intact.
        truncated: The file has no intact footer (it was read by scanning).
        data_complete: The data section is whole (a footer or DataEnd record was reached,
            or the summary was intact): nothing was cut off.
        problems: What was wrong, one sentence each.
        channel_stats: channel id → (count, first log ns, last log ns).
    """

    path: str
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[RawMessage] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[AttachmentRef] = field(default_factory=list)
    statistics: Statistics | None = None
    channel_stats: dict[int, tuple[int, int, int]] | None = None
    complete: bool = False
    truncated: bool = False
    data_complete: bool = False
    problems: list[str] = field(default_factory=list)
    message_count: int = 0


def _fail(path: str, what: str) -> SessionReadError:
    return SessionReadError(f"{path} is not a readable session: {what}")


def _read_at(f: BinaryIO, offset: int, n: int) -> bytes:
    f.seek(offset)
    return f.read(n)


# --------------------------------------------------------------------------- chunks


def _decompress(path: str, compression: str, data: memoryview, size: int) -> bytes | memoryview:
    try:
        if compression == "":
            return data
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except Exception as err:
        raise _fail(path, f"a {compression} chunk does not decompress ({type(err).__name__}: {err})") from err
    raise _fail(path, f"a chunk uses compression {compression!r}; grasplog reads none, lz4 and zstd")


def parse_chunk(path: str, record: memoryview, layout: FileLayout | None = None) -> list[RawMessage]:
    """Messages of one chunk record's content (after opcode and length), CRC checked.

    Schema and Channel records inside the chunk are added to ``layout`` when given.
    """
    try:
        start_ns, end_ns, size, crc = _CHUNK.unpack_from(record, 0)
        (clen,) = struct.unpack_from("<I", record, 28)
        compression = bytes(record[32 : 32 + clen]).decode()
        (dlen,) = struct.unpack_from("<Q", record, 32 + clen)
        body = record[40 + clen : 40 + clen + dlen]
        if len(body) != dlen:
            raise _fail(path, f"a chunk claims {dlen} bytes of data but holds {len(body)}")
    except (struct.error, UnicodeDecodeError) as err:
        raise _fail(path, f"a chunk header is malformed ({err})") from err
    data = _decompress(path, compression, body, size)
    if len(data) != size:
        raise _fail(path, f"a chunk decompresses to {len(data)} bytes, its header says {size}")
    if crc != 0 and _crc32(data, 0) != crc:
        raise _fail(
            path,
            f"a chunk spanning log times {start_ns}..{end_ns} fails its CRC check (the bytes are corrupt)",
        )
    view = memoryview(data)
    out: list[RawMessage] = []
    pos = 0
    try:
        while pos < size:
            opcode, length = _RECORD.unpack_from(view, pos)
            content = view[pos + 9 : pos + 9 + length]
            if len(content) != length:
                raise _fail(path, "a record inside a chunk runs past the chunk's end")
            if opcode == Opcode.MESSAGE:
                channel, seq, log_ns, pub_ns = _MSG.unpack_from(content, 0)
                out.append(RawMessage(channel, seq, log_ns, pub_ns, content[22:]))
            elif layout is not None and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                _register(layout, opcode, bytes(content))
            pos += 9 + length
    except struct.error as err:
        raise _fail(path, f"a chunk's records are malformed ({err})") from err
    return out


def _chunk_sizes(content: bytes) -> dict[str, Any]:
    """Compression and sizes from an (already validated) chunk record's content."""
    (size,) = struct.unpack_from("<Q", content, 16)
    (clen,) = struct.unpack_from("<I", content, 28)
    (dlen,) = struct.unpack_from("<Q", content, 32 + clen)
    compression = content[32 : 32 + clen].decode()
    return {"compression": compression, "compressed_size": dlen, "uncompressed_size": size}


def read_chunk(f: BinaryIO, path: str, ref: ChunkRef) -> list[RawMessage]:
    """Read and parse the chunk at ``ref`` (CRC checked)."""
    raw = _read_at(f, ref.offset, ref.length)
    if len(raw) != ref.length:
        raise _fail(path, f"the chunk at offset {ref.offset} runs past the end of the file")
    opcode, length = _RECORD.unpack_from(raw, 0)
    if opcode != Opcode.CHUNK or length != ref.length - 9:
        raise _fail(path, f"the summary points at offset {ref.offset}, which holds no chunk")
    return parse_chunk(path, memoryview(raw)[9:])


def _register(layout: FileLayout, opcode: int, content: bytes) -> None:
    stream = ReadDataStream(io.BytesIO(content))
    if opcode == Opcode.SCHEMA:
        schema = Schema.read(stream)
        layout.schemas[schema.id] = schema
    else:
        channel = Channel.read(stream)
        layout.channels[channel.id] = channel


# --------------------------------------------------------------------------- summary


def _read_summary(f: BinaryIO, path: str, size: int, layout: FileLayout) -> bool:
    """Fill ``layout`` from the summary; False when there is no usable footer."""
    if size < len(MAGIC) * 2 + _FOOTER_LEN:
        return False
    tail = _read_at(f, size - len(MAGIC) - _FOOTER_LEN, _FOOTER_LEN + len(MAGIC))
    if tail[-8:] != MAGIC:
        return False
    opcode, length = _RECORD.unpack_from(tail, 0)
    if opcode != Opcode.FOOTER or length != 20:
        return False
    footer = Footer.read(ReadDataStream(io.BytesIO(tail[9:29])))
    footer_at = size - len(MAGIC) - _FOOTER_LEN
    if footer.summary_start == 0:
        return False
    if not 8 <= footer.summary_start <= footer_at:
        layout.problems.append("the footer points outside the file")
        return False
    summary = _read_at(f, footer.summary_start, footer_at - footer.summary_start)
    if footer.summary_crc != 0:
        crc = _crc32(summary, 0)
        crc = _crc32(tail[: 1 + 8 + 16], crc)
        if crc != footer.summary_crc:
            layout.problems.append("the summary section fails its CRC check")
            return False
    stream = ReadDataStream(io.BytesIO(summary))
    indexes: list[ChunkIndex] = []
    meta_indexes: list[MetadataIndex] = []
    try:
        while stream.count < len(summary):
            opcode = stream.read1()
            length = stream.read8()
            start = stream.count
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(stream)
                layout.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(stream)
                layout.channels[channel.id] = channel
            elif opcode == Opcode.STATISTICS:
                layout.statistics = Statistics.read(stream)
            elif opcode == Opcode.CHUNK_INDEX:
                indexes.append(ChunkIndex.read(stream))
            elif opcode == Opcode.METADATA_INDEX:
                meta_indexes.append(MetadataIndex.read(stream))
            elif opcode == Opcode.ATTACHMENT_INDEX:
                a = AttachmentIndex.read(stream)
                layout.attachments.append(AttachmentRef(a.offset, a.length, a.name, a.media_type))
            rest = length - (stream.count - start)
            if rest < 0:
                raise ValueError("a summary record overran its length")
            stream.read(rest)
    except Exception as err:  # noqa: BLE001 - mcap's record readers raise several types
        layout.problems.append(f"the summary section is malformed ({type(err).__name__})")
        return False
    for index in indexes:
        layout.chunks.append(
            ChunkRef(
                offset=index.chunk_start_offset,
                length=index.chunk_length,
                start_ns=index.message_start_time,
                end_ns=index.message_end_time,
                channels=frozenset(index.message_index_offsets) or None,
                compression=index.compression,
                compressed_size=index.compressed_size,
                uncompressed_size=index.uncompressed_size,
            )
        )
    for mi in meta_indexes:
        raw = _read_at(f, mi.offset, mi.length)
        try:
            opcode, length = _RECORD.unpack_from(raw, 0)
            if opcode != Opcode.METADATA:
                raise ValueError("not a metadata record")
            record = Metadata.read(ReadDataStream(io.BytesIO(raw[9:])))
        except Exception as err:
            raise _fail(path, f"the metadata record {mi.name!r} is corrupt ({type(err).__name__})") from err
        layout.metadata.append((record.name, record.metadata))
    if layout.statistics is not None:
        layout.message_count = layout.statistics.message_count
    layout.complete = True
    layout.data_complete = True
    return True


def channel_stats_from_indexes(f: BinaryIO, layout: FileLayout) -> dict[int, tuple[int, int, int]] | None:
    """Per-channel (count, first, last) from the message index records (None if absent).

    Read on demand (topic summaries, start and end times), not at open: plain reading
    of messages never needs it.
    """
    stats: dict[int, tuple[int, int, int]] = {}
    for ref in layout.chunks:
        if ref.channels is None:
            return None
        f.seek(ref.offset + ref.length)
        for _ in ref.channels:
            head = f.read(9)
            if len(head) != 9:
                return None
            opcode, length = _RECORD.unpack(head)
            if opcode != Opcode.MESSAGE_INDEX or length > _RECORD_LIMIT:
                return None
            try:
                index = MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length))))
            except Exception:  # noqa: BLE001 - a corrupt index: the caller counts the (CRC-checked) messages
                return None
            if not index.records:
                continue
            times = [t for t, _ in index.records]
            count, first, last = stats.get(index.channel_id, (0, times[0], times[0]))
            stats[index.channel_id] = (count + len(times), min(first, *times), max(last, *times))
    return stats


# --------------------------------------------------------------------------- scan


def _scan(f: BinaryIO, path: str, size: int, layout: FileLayout, *, strict: bool) -> None:
    """Walk the data section record by record up to the last intact one."""
    layout.truncated = True
    stats: dict[int, tuple[int, int, int]] = {}
    pos = len(MAGIC)
    f.seek(pos)
    while True:
        head = f.read(9)
        if len(head) < 9:
            if head or pos < size:
                layout.problems.append(f"the file ends inside a record header at offset {pos}")
            else:
                layout.problems.append("the file ends without a footer")
            break
        opcode, length = _RECORD.unpack(head)
        if length > _RECORD_LIMIT or pos + 9 + length > size:
            layout.problems.append(
                f"the record at offset {pos} runs past the end of the file (cut at {size} bytes)"
            )
            break
        content = f.read(length)
        if opcode == Opcode.CHUNK:
            try:
                messages = parse_chunk(path, memoryview(content), layout)
            except SessionReadError as err:
                if strict:
                    raise
                layout.problems.append(f"skipped a corrupt chunk at offset {pos}: {err}")
                messages = []
            if messages:
                layout.chunks.append(
                    ChunkRef(
                        offset=pos,
                        length=9 + length,
                        start_ns=min(m.log_time_ns for m in messages),
                        end_ns=max(m.log_time_ns for m in messages),
                        channels=frozenset(m.channel_id for m in messages),
                        **_chunk_sizes(content),
                    )
                )
            for m in messages:
                count, first, last = stats.get(m.channel_id, (0, m.log_time_ns, m.log_time_ns))
                stats[m.channel_id] = (count + 1, min(first, m.log_time_ns), max(last, m.log_time_ns))
            layout.message_count += len(messages)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                _register(layout, opcode, content)
            except Exception as err:
                raise _fail(path, f"the record at offset {pos} is corrupt ({type(err).__name__})") from err
        elif opcode == Opcode.MESSAGE:
            if len(content) < 22:
                raise _fail(path, f"the message at offset {pos} is shorter than its header")
            channel, seq, log_ns, pub_ns = _MSG.unpack_from(content, 0)
            layout.loose.append(RawMessage(channel, seq, log_ns, pub_ns, memoryview(content)[22:]))
            count, first, last = stats.get(channel, (0, log_ns, log_ns))
            stats[channel] = (count + 1, min(first, log_ns), max(last, log_ns))
            layout.message_count += 1
        elif opcode == Opcode.METADATA:
            try:
                record = Metadata.read(ReadDataStream(io.BytesIO(content)))
            except Exception as err:
                raise _fail(
                    path, f"the metadata record at offset {pos} is corrupt ({type(err).__name__})"
                ) from err
            layout.metadata.append((record.name, record.metadata))
        elif opcode == Opcode.ATTACHMENT:
            name, media = _attachment_names(content)
            layout.attachments.append(AttachmentRef(pos, 9 + length, name, media))
        elif opcode == Opcode.HEADER:
            header = Header.read(ReadDataStream(io.BytesIO(content)))
            layout.profile, layout.library = header.profile, header.library
        elif opcode == Opcode.DATA_END:
            layout.data_complete = True
            break
        elif opcode == Opcode.FOOTER:
            layout.data_complete = True
            layout.truncated = False
            break
        pos += 9 + length
    layout.channel_stats = stats
    for message in layout.loose:
        if message.channel_id not in layout.channels:
            raise _fail(path, f"a message refers to channel {message.channel_id}, which is never defined")


def _attachment_names(content: bytes) -> tuple[str, str]:
    stream = ReadDataStream(io.BytesIO(content))
    stream.read8()
    stream.read8()
    return stream.read_prefixed_string(), stream.read_prefixed_string()


def read_attachment(f: BinaryIO, path: str, ref: AttachmentRef) -> tuple[int, bytes]:
    """``(log time ns, data)`` of an attachment, its CRC checked."""
    raw = _read_at(f, ref.offset, ref.length)
    try:
        opcode, length = _RECORD.unpack_from(raw, 0)
        if opcode != Opcode.ATTACHMENT or len(raw) != 9 + length:
            raise ValueError("not an attachment record")
        stream = ReadDataStream(io.BytesIO(raw[9:]))
        log_ns = stream.read8()
        stream.read8()
        stream.read_prefixed_string()
        stream.read_prefixed_string()
        data = stream.read(stream.read8())
        (crc,) = struct.unpack_from("<I", raw, len(raw) - 4)
    except Exception as err:
        raise _fail(path, f"the attachment {ref.name!r} is corrupt ({type(err).__name__}: {err})") from err
    if crc != 0 and _crc32(raw[9:-4], 0) != crc:
        raise _fail(path, f"the attachment {ref.name!r} fails its CRC check")
    return log_ns, data


def read_layout(f: BinaryIO, path: str, *, strict: bool) -> FileLayout:
    """The layout of the open file ``f`` (see the module docstring)."""
    size = os.fstat(f.fileno()).st_size
    layout = FileLayout(path=path)
    if _read_at(f, 0, len(MAGIC)) != MAGIC:
        raise _fail(path, "it does not start with the MCAP magic bytes (is it an .mcap file?)")
    head = f.read(9)
    if len(head) == 9:
        opcode, length = _RECORD.unpack(head)
        if opcode == Opcode.HEADER and length < _RECORD_LIMIT:
            try:
                header = Header.read(ReadDataStream(io.BytesIO(f.read(length))))
                layout.profile, layout.library = header.profile, header.library
            except Exception as err:
                raise _fail(path, f"its header record is corrupt ({type(err).__name__})") from err
    if _read_summary(f, path, size, layout):
        return layout
    if strict and layout.problems and "CRC" in layout.problems[-1]:
        raise _fail(path, layout.problems[-1])
    layout.schemas.clear()
    layout.channels.clear()
    layout.chunks.clear()
    layout.metadata.clear()
    layout.attachments.clear()
    layout.statistics = None
    _scan(f, path, size, layout, strict=strict)
    return layout
