"""Export a grasplog session as a ROS bag (``grasplog export``).

Three formats, all written by rosbags:

- ``rosbag2`` (default): a rosbag2 directory (format version 9) with mcap storage and
  its ``metadata.yaml``; ``rosbag2-sqlite3`` the same with sqlite3 storage. Messages are
  the session's CDR bytes unchanged, each connection carries its full definition (the
  ``grasplog_msgs`` types included) and its RIHS01 type hash, ``/tf_static`` and
  ``/robot_description`` are offered latched (transient local), and the session's
  ``grasplog.*`` metadata records go to ``custom_data`` as JSON, so that
  :func:`~grasplog.datasets.bag_import.import_bag` restores them.
- ``rosbag1``: a ROS 1 ``.bag``; CDR is converted byte by byte (rosbags' ``cdr_to_ros1``,
  headers get ``seq`` 0) and every connection carries its ROS 1 definition and md5sum
  (Noetic's for standard types, generated for ``grasplog_msgs``). ROS 1 bags have no
  place for metadata; ``/tf_static`` and ``/robot_description`` are latched.

Attachments (the URDF) have no place in a bag either; the URDF also travels on
``/robot_description``.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from grasplog import topics as catalogue
from grasplog.datasets.bag_types import ros1_definition, store_from_schema
from grasplog.errors import GrasplogError, InputError
from grasplog.progress import progress
from grasplog.replay.reader import SessionReader

if TYPE_CHECKING:
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

__all__ = ["BAG_FORMATS", "BagFormat", "ExportReport", "TopicExport", "export_session"]

BagFormat = Literal["rosbag2", "rosbag2-sqlite3", "rosbag1"]
BAG_FORMATS: Final[tuple[BagFormat, ...]] = ("rosbag2", "rosbag2-sqlite3", "rosbag1")
#: Topics offered latched: late subscribers of a replayed bag still get them.
LATCHED: Final = frozenset({catalogue.TF_STATIC, catalogue.ROBOT_DESCRIPTION})
ROSBAG2_VERSION: Final = 9
_IDL_SEPARATOR: Final = "=" * 80 + "\n"


@dataclass(frozen=True, slots=True)
class TopicExport:
    """One session topic in the bag: type, messages written, why it was left out ('' = kept)."""

    topic: str
    msgtype: str
    messages: int
    skipped_reason: str = ""


@dataclass(frozen=True, slots=True)
class ExportReport:
    """What ``export_session`` wrote.

    Attributes:
        source: The session.
        output: The bag (a directory for rosbag2, a file for rosbag1).
        bag_format: ``rosbag2``, ``rosbag2-sqlite3`` or ``rosbag1``.
        topics: Per session topic, in name order.
        metadata_records: Session metadata records kept in the bag's custom data.
    """

    source: str
    output: str
    bag_format: BagFormat
    topics: tuple[TopicExport, ...]
    metadata_records: tuple[str, ...] = ()

    @property
    def total_messages(self) -> int:
        return sum(t.messages for t in self.topics)

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {t.topic: t.messages for t in self.topics if not t.skipped_reason}

    def summary(self) -> str:
        """One line for a user."""
        kept = [t for t in self.topics if not t.skipped_reason]
        skipped = [t for t in self.topics if t.skipped_reason]
        storage = {
            "rosbag2": "rosbag2 (mcap)",
            "rosbag2-sqlite3": "rosbag2 (sqlite3)",
            "rosbag1": "ROS 1 bag",
        }
        line = (
            f"exported {self.source} to {storage[self.bag_format]} {self.output}: "
            f"{self.total_messages} messages on {len(kept)} topics"
        )
        if self.metadata_records:
            line += f", {len(self.metadata_records)} metadata records in custom_data"
        if skipped:
            first = skipped[0]
            line += f"; skipped {len(skipped)} topics ({first.topic}: {first.skipped_reason})"
        return line


@dataclass(slots=True)
class _Channel:
    topic: str
    msgtype: str
    connection: Connection | None = None
    ros2: Typestore | None = None
    skipped: str = ""
    messages: int = 0


def _rosbags_errors() -> tuple[type[BaseException], ...]:
    from rosbags.rosbag1 import WriterError as Writer1Error
    from rosbags.rosbag2 import WriterError as Writer2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (Writer1Error, Writer2Error, SerdeError, TypesysError, OSError, ValueError, KeyError)


def _latched_qos() -> list[Any]:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(sec=0, nsec=0)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1,
            reliability=QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL,
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )
    ]


class _Schemas:
    """Per-schema type stores (built once per distinct definition); conflicting
    definitions of one type name are refused after the first."""

    def __init__(self) -> None:
        self._stores: dict[tuple[str, str, bytes], Typestore] = {}
        self._first: dict[str, bytes] = {}

    def store(self, name: str, encoding: str, data: bytes) -> tuple[Typestore | None, str]:
        first = self._first.setdefault(name, data)
        if first != data:
            return None, f"a second, different definition of {name}"
        key = (name, encoding, data)
        if key not in self._stores:
            if encoding == "ros2msg" and data.decode("utf-8", "replace") == _catalogue_schema(name):
                self._stores[key] = catalogue.typestore()
            else:
                self._stores[key] = store_from_schema(name, encoding, data.decode("utf-8"))
        return self._stores[key], ""


def _catalogue_schema(msgtype: str) -> str:
    return catalogue.schema_text(msgtype) if msgtype in catalogue.typestore().fielddefs else ""


def _check_output(out: Path, bag_format: BagFormat) -> None:
    if bag_format not in BAG_FORMATS:
        msg = f"a bag format is one of {', '.join(BAG_FORMATS)}, got {bag_format!r}"
        raise InputError(msg)
    if out.exists():
        msg = f"{out} exists; rosbags writes new bags only: remove it or pass another -o"
        raise InputError(msg)
    if bag_format == "rosbag1" and out.suffix != ".bag":
        msg = f"a ROS 1 bag's name ends in .bag (ROS tools and rosbags tell the formats apart by it), got {out.name!r}"
        raise InputError(msg)
    if bag_format != "rosbag1" and out.suffix == ".bag":
        msg = f"{out.name!r} ends in .bag, which readers take for a ROS 1 bag; name the rosbag2 directory without it"
        raise InputError(msg)
    if not out.parent.is_dir():
        msg = f"the folder of {out} does not exist; create it first"
        raise InputError(msg)


def export_session(
    session: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    bag_format: BagFormat = "rosbag2",
    topics: Sequence[str] | None = None,
    show_progress: bool | None = None,
) -> ExportReport:
    """Export ``session`` to a new bag at ``output`` (see the module docstring).

    Args:
        session: The session .mcap.
        output: A new rosbag2 directory, or a new ``.bag`` file for ``rosbag1``.
        bag_format: ``rosbag2`` (mcap storage), ``rosbag2-sqlite3`` or ``rosbag1``.
        topics: Export only these session topics (default all).
        show_progress: Progress bar on stderr (None: when it is a terminal).

    Raises SessionReadError for an unreadable session, InputError for an existing
    output, an unknown format or topic; a failed export leaves nothing behind.
    """
    src, out = os.fspath(session), Path(output)
    _check_output(out, bag_format)
    with SessionReader(src) as reader:
        available = reader.topics()
        if topics is not None:
            missing = sorted(set(topics) - set(available))
            if missing:
                msg = f"{src} has no topic {', '.join(missing)}; its topics are {sorted(available)}"
                raise InputError(msg)
        selected = set(available) if topics is None else set(topics)
        try:
            report = _export(
                reader,
                src=src,
                out=out,
                bag_format=bag_format,
                selected=selected,
                show_progress=show_progress,
            )
        except BaseException:
            if out.is_dir():
                shutil.rmtree(out, ignore_errors=True)
            else:
                out.unlink(missing_ok=True)
            raise
    return report


def _export(
    reader: SessionReader,
    *,
    src: str,
    out: Path,
    bag_format: BagFormat,
    selected: set[str],
    show_progress: bool | None,
) -> ExportReport:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    errors = _rosbags_errors()
    schemas = _Schemas()
    channels: dict[int, _Channel] = {}
    records: list[str] = []
    writer: Writer1 | Writer2
    if bag_format == "rosbag1":
        writer = Writer1(out)
    else:
        plugin = StoragePlugin.MCAP if bag_format == "rosbag2" else StoragePlugin.SQLITE3
        writer = Writer2(out, version=ROSBAG2_VERSION, storage_plugin=plugin)
        for name, record in sorted(reader.metadata().items()):
            writer.set_custom_data(name, json.dumps(record, sort_keys=True, separators=(",", ":")))
            records.append(name)
    try:
        writer.open()
        stream = reader.messages(sorted(selected), decode=False)
        total = sum(info.count for t, info in reader.topics().items() if t in selected)
        for message in progress(stream, total=total, desc="export", unit="msg", enabled=show_progress):
            channel = channels.get(message.channel_id)
            if channel is None:
                channel = _add_channel(reader, writer, message.channel_id, message.topic, schemas)
                channels[message.channel_id] = channel
            if channel.connection is None:
                channel.messages += 1
                continue
            data: bytes | memoryview = message.data
            if isinstance(writer, Writer1):
                assert channel.ros2 is not None
                data = channel.ros2.cdr_to_ros1(message.data, channel.msgtype)
            writer.write(channel.connection, message.log_time_ns, bytes(data))
            channel.messages += 1
        writer.close()
    except GrasplogError:
        _abort(writer)
        raise
    except errors as err:
        _abort(writer)
        msg = f"writing {out} failed ({type(err).__name__}: {err}); nothing was kept: free space or fix the path and export again"
        raise InputError(msg) from err
    per_topic: dict[str, TopicExport] = {}
    for channel in channels.values():
        prev = per_topic.get(channel.topic)
        count = channel.messages + (prev.messages if prev else 0)
        per_topic[channel.topic] = TopicExport(
            channel.topic, channel.msgtype, 0 if channel.skipped else count, channel.skipped
        )
    return ExportReport(
        source=src,
        output=str(out),
        bag_format=bag_format,
        topics=tuple(per_topic[t] for t in sorted(per_topic)),
        metadata_records=tuple(records),
    )


def _abort(writer: Any) -> None:
    try:
        writer.abort()
    except Exception:  # noqa: BLE001 - the original error is the one to report
        return


def _add_channel(
    reader: SessionReader, writer: Any, channel_id: int, topic: str, schemas: _Schemas
) -> _Channel:
    from rosbags.rosbag1 import Writer as Writer1

    encoding, name, schema_encoding, data = reader.channel_schema(channel_id)
    channel = _Channel(topic=topic, msgtype=name)
    if encoding != "cdr" or not name:
        channel.skipped = (
            f"its messages are {encoding or 'not'} CDR with schema {name or 'none'}; bags carry ROS 2 CDR"
        )
        return channel
    store, why = schemas.store(name, schema_encoding, data)
    if store is None:
        channel.skipped = why
        return channel
    channel.ros2 = store
    latched = topic in LATCHED
    if isinstance(writer, Writer1):
        msgdef, md5sum = ros1_definition(name, store)
        channel.connection = writer.add_connection(
            topic, name, msgdef=msgdef, md5sum=md5sum, latching=1 if latched else 0
        )
    else:
        text = data.decode("utf-8")
        if schema_encoding == "ros2idl" and not text.startswith(_IDL_SEPARATOR):
            text = f"{_IDL_SEPARATOR}IDL: {name}\n{text}"
        channel.connection = writer.add_connection(
            topic,
            name,
            msgdef=text,
            rihs01=store.hash_rihs01(name),
            offered_qos_profiles=_latched_qos() if latched else (),
        )
    return channel
