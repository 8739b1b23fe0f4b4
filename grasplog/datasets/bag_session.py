"""A session writer that also copies topics outside the catalogue, with their own schema.

:class:`~grasplog.recorder.writer.SessionWriter` writes catalogue topics only (it takes
each channel's type and schema from :mod:`grasplog.topics`). A bag import must also keep
the topics no grasplog topic takes, byte for byte and with the definition they came
with, so this subclass registers such *foreign* topics with an explicit schema and
writes their CDR without the catalogue check. Everything else (chunking, compression,
health, metadata, the summary) is the session writer's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Final

from grasplog import topics as catalogue
from grasplog.errors import InputError, TopicError
from grasplog.recorder.writer import SessionWriter

__all__ = ["ForeignSchema", "ImportWriter"]

_SCHEMA_ENCODINGS: Final = frozenset({"ros2msg", "ros2idl"})


@dataclass(frozen=True, slots=True)
class ForeignSchema:
    """The definition a copied topic keeps: type name, ``ros2msg``/``ros2idl``, text."""

    name: str
    encoding: str
    text: str


class ImportWriter(SessionWriter):
    """A :class:`SessionWriter` with :meth:`add_foreign_topic` and :meth:`write_foreign`.

    Takes the arguments of :class:`SessionWriter`.
    """

    def __init__(self, path: str | os.PathLike[str], **kwargs: Any) -> None:
        self._foreign: dict[str, ForeignSchema] = {}
        super().__init__(path, **kwargs)

    def add_foreign_topic(self, topic: str, schema: ForeignSchema) -> None:
        """Declare ``topic`` (not a catalogue topic) with its schema, before writing to it."""
        try:
            catalogue.spec_for(topic)
        except TopicError:
            pass
        else:
            msg = f"{topic} is a grasplog topic; copy a foreign topic under another name (e.g. /bag{topic})"
            raise InputError(msg)
        if schema.encoding not in _SCHEMA_ENCODINGS:
            msg = f"a foreign schema is 'ros2msg' or 'ros2idl', got {schema.encoding!r} for {topic}"
            raise InputError(msg)
        self._foreign[topic] = schema

    def write_foreign(
        self, topic: str, data: bytes | memoryview, *, log_time_ns: int, publish_time_ns: int
    ) -> None:
        """Queue CDR ``data`` on a foreign topic declared by :meth:`add_foreign_topic` (never dropped)."""
        if topic not in self._foreign:
            msg = f"{topic} was not declared; call add_foreign_topic({topic!r}, schema) first"
            raise InputError(msg)
        self._put_message(topic, data, log_time_ns, publish_time_ns, droppable=False)

    def _channel(self, topic: str) -> int:
        schema = self._foreign.get(topic)
        if schema is None:
            return super()._channel(topic)
        channel = self._channels.get(topic)
        if channel is None:
            key = f"{schema.encoding}\0{schema.name}\0{schema.text}"
            known = schema.encoding == "ros2msg" and schema.text == _catalogue_schema(schema.name)
            schema_id = self._schemas.get(schema.name if known else key)
            if schema_id is None:
                schema_id = self._file.register_schema(
                    name=schema.name, encoding=schema.encoding, data=schema.text.encode("utf-8")
                )
                self._schemas[schema.name if known else key] = schema_id
            channel = self._file.register_channel(topic=topic, message_encoding="cdr", schema_id=schema_id)
            self._channels[topic] = channel
        return channel


def _catalogue_schema(msgtype: str) -> str:
    """The catalogue's schema text of ``msgtype`` ('' for a type grasplog's store lacks)."""
    if msgtype not in catalogue.typestore().fielddefs:
        return ""
    return catalogue.schema_text(msgtype)
