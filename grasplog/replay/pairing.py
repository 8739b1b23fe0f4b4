"""Pairing messages of two sessions by topic and header stamp (DESIGN.md §3, §6).

Every pipeline output carries the header stamp of the colour frame it was computed
from, so a golden's and a candidate's messages pair by ``(topic, stamp)``. A topic
that carries several messages per stamp (``/arm/command``) pairs them in log order:
the key is ``(topic, stamp, occurrence)``. Messages without a header (``std_msgs/String``)
use their log time as stamp.

Stamps are read straight from the CDR bytes (a header is the first field of the
message), so indexing a session decodes nothing; each message keeps a sha256 digest of
its bytes, so identical pairs are recognised without decoding either.
"""

from __future__ import annotations

import functools
import hashlib
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from grasplog.topics import typestore

__all__ = [
    "IndexedMessage",
    "MessageKey",
    "RawMessage",
    "TopicPairs",
    "header_stamp_ns",
    "index_messages",
    "pair_topic",
]


class RawMessage(Protocol):
    """What pairing needs of a message (``grasplog.replay.reader.Message`` has it)."""

    @property
    def topic(self) -> str: ...

    @property
    def msgtype(self) -> str: ...

    @property
    def log_time_ns(self) -> int: ...

    @property
    def data(self) -> bytes | memoryview: ...


@dataclass(frozen=True, slots=True, order=True)
class MessageKey:
    """The pairing key: topic, header stamp (ns) and occurrence among equal stamps."""

    topic: str
    stamp_ns: int
    occurrence: int = 0


@dataclass(frozen=True, slots=True)
class IndexedMessage:
    """One message as pairing sees it: key, log time (ns), type, byte digest and position."""

    key: MessageKey
    log_time_ns: int
    msgtype: str
    digest: bytes
    size: int
    #: Position of the message within its topic, in log order (0-based).
    position: int


@dataclass(frozen=True, slots=True)
class TopicPairs:
    """One topic's messages paired: both sides, golden only (missing), candidate only (extra)."""

    topic: str
    matched: tuple[tuple[IndexedMessage, IndexedMessage], ...]
    missing: tuple[IndexedMessage, ...]
    extra: tuple[IndexedMessage, ...]


@functools.cache
def _header_kind(msgtype: str) -> str:
    """``header`` when the type starts with a std_msgs/Header, ``tf`` for TFMessage, else ``none``."""
    if msgtype == "tf2_msgs/msg/TFMessage":
        return "tf"
    try:
        _, fields = typestore().fielddefs[msgtype]
    except KeyError:
        return "none"
    if fields and fields[0][1][0].name == "NAME" and fields[0][1][1] == "std_msgs/msg/Header":
        return "header"
    return "none"


def header_stamp_ns(msgtype: str, data: bytes | memoryview) -> int | None:
    """The header stamp (ns) of a CDR message, read from its bytes; None when it has none.

    A ``tf2_msgs/TFMessage`` gives its first transform's stamp (None when empty).
    """
    kind = _header_kind(msgtype)
    if kind == "none" or len(data) < 12:
        return None
    view = memoryview(data)
    little = view[1] == 1  # CDR encapsulation: 0x0001 is CDR_LE, 0x0000 CDR_BE
    fmt = "<" if little else ">"
    offset = 4
    if kind == "tf":
        if len(data) < 16:
            return None
        (count,) = struct.unpack_from(fmt + "I", view, offset)
        if count == 0:
            return None
        offset += 4
    sec, nanosec = struct.unpack_from(fmt + "iI", view, offset)
    return int(sec) * 1_000_000_000 + int(nanosec)


def index_messages(messages: Iterable[RawMessage]) -> dict[str, list[IndexedMessage]]:
    """Index messages (in log order) per topic by pairing key, with a digest of each one's bytes."""
    out: dict[str, list[IndexedMessage]] = {}
    seen: dict[tuple[str, int], int] = {}
    for message in messages:
        stamp = header_stamp_ns(message.msgtype, message.data)
        if stamp is None:
            stamp = message.log_time_ns
        occurrence = seen.get((message.topic, stamp), 0)
        seen[(message.topic, stamp)] = occurrence + 1
        rows = out.setdefault(message.topic, [])
        rows.append(
            IndexedMessage(
                key=MessageKey(message.topic, stamp, occurrence),
                log_time_ns=message.log_time_ns,
                msgtype=message.msgtype,
                digest=hashlib.sha256(message.data).digest(),
                size=len(message.data),
                position=len(rows),
            )
        )
    return out


def pair_topic(
    topic: str, golden: Iterable[IndexedMessage], candidate: Iterable[IndexedMessage]
) -> TopicPairs:
    """Pair one topic's golden and candidate messages by key, in the golden's key order."""
    by_key = {m.key: m for m in candidate}
    matched: list[tuple[IndexedMessage, IndexedMessage]] = []
    missing: list[IndexedMessage] = []
    used: set[MessageKey] = set()
    for g in golden:
        c = by_key.get(g.key)
        if c is None:
            missing.append(g)
        else:
            matched.append((g, c))
            used.add(g.key)
    extra = tuple(m for k, m in sorted(by_key.items()) if k not in used)
    return TopicPairs(topic=topic, matched=tuple(matched), missing=tuple(missing), extra=extra)
