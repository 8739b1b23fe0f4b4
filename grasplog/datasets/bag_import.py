"""Import a ROS 1 or ROS 2 bag into a grasplog session (``grasplog import``).

Any bag rosbags' ``AnyReader`` opens is read: a ROS 1 ``.bag``, or a rosbag2 directory
with sqlite3 or mcap storage. Each topic is mapped to a grasplog topic, copied through
with its own definition, or skipped (:mod:`grasplog.datasets.bag_mapping`). ROS 1
messages are converted to CDR byte by byte (rosbags' ``ros1_to_cdr``); ROS 2 messages
are copied as they are. Every mapped message is decoded on the way, so the session
reads back strictly; one that does not decode is counted as rejected and left out.

Log times are the bag's own (a virtual clock follows them; no wall clock), publish
times the header stamps of the mapped messages. The first colour and depth camera_info
messages become the session calibration; a bag that grasplog exported brings back its
``grasplog.*`` metadata (calibration, pipeline config, models) instead.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np

from grasplog import topics as catalogue
from grasplog.datasets.bag_mapping import (
    GRASPLOG_DIAGNOSTICS,
    BagTopic,
    TopicPlan,
    UnmappedPolicy,
    plan_topics,
)
from grasplog.datasets.bag_session import ForeignSchema, ImportWriter
from grasplog.datasets.bag_types import conversion_store, same_wire
from grasplog.errors import GrasplogError, InputError, TopicError
from grasplog.progress import progress
from grasplog.recorder.clock import VirtualClock
from grasplog.recorder.metadata import META_CALIBRATION, META_HEALTH, META_SESSION, SessionInfo
from grasplog.recorder.writer import WriteSummary
from grasplog.rosmsg import schema_text, stamp_of, typestore
from grasplog.types import CameraCalibration, CameraInfo, CameraIntrinsics

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

__all__ = ["ImportReport", "SourceFormat", "TopicImport", "import_bag"]

SourceFormat = Literal["rosbag1", "rosbag2-mcap", "rosbag2-sqlite3"]

#: Metadata a grasplog export keeps in a rosbag2's ``custom_data``, by record name prefix.
CUSTOM_PREFIX: Final = "grasplog."
_NOT_RESTORED: Final = frozenset({META_SESSION, META_HEALTH})
_URDF_ATTACHMENT: Final = "robot_description.urdf"
_HINTED: Final = frozenset(
    {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "diagnostic_msgs/msg/DiagnosticArray"}
)


@dataclass(frozen=True, slots=True)
class TopicImport:
    """What became of one bag topic.

    Attributes:
        plan: Its destination and why.
        in_bag: Messages on the topic in the bag.
        messages: Messages written to the session.
        rejected: Messages left out because they did not convert or decode.
    """

    plan: TopicPlan
    in_bag: int
    messages: int
    rejected: int = 0


@dataclass(frozen=True, slots=True)
class ImportReport:
    """What ``import_bag`` wrote.

    Attributes:
        source: The bag.
        output: The session written.
        source_format: ``rosbag1``, ``rosbag2-mcap`` or ``rosbag2-sqlite3``.
        topics: Per bag topic, in name order.
        calibration_from: Where the session calibration came from ('' = none).
        write: The session writer's summary.
        restored_metadata: ``grasplog.*`` records restored from the bag's custom data.
    """

    source: str
    output: str
    source_format: SourceFormat
    topics: tuple[TopicImport, ...]
    calibration_from: str
    write: WriteSummary = field(compare=False)
    restored_metadata: tuple[str, ...] = ()

    def counts(self) -> dict[str, int]:
        """Messages written per session topic."""
        return {t.plan.destination: t.messages for t in self.topics if t.plan.destination and t.messages}

    def by_action(self, action: str) -> tuple[TopicImport, ...]:
        return tuple(t for t in self.topics if t.plan.action == action)

    @property
    def total_messages(self) -> int:
        return sum(t.messages for t in self.topics)

    def summary(self) -> str:
        """One line for a user."""
        mapped = self.by_action("mapped")
        copied = self.by_action("copied") + self.by_action("renamed")
        skipped = self.by_action("skipped")
        rejected = sum(t.rejected for t in self.topics)
        written = sum(1 for t in self.topics if t.messages)
        moved = [
            f"{t.plan.source} → {t.plan.destination}" for t in mapped if t.plan.source != t.plan.destination
        ]
        names = ", ".join(moved[:3]) + (f", {len(moved) - 3} more" if len(moved) > 3 else "")
        parts = [
            f"imported {self.source_format} {self.source} into {self.output}: "
            f"{self.total_messages} messages on {written} topics",
            f"{len(mapped)} mapped to grasplog topics" + (f" ({names})" if names else ""),
            f"{len(copied)} copied through unchanged"
            + (
                f" ({len(self.by_action('renamed'))} renamed under /bag)" if self.by_action("renamed") else ""
            ),
            f"{len(skipped)} skipped" + (f" ({sum(t.in_bag for t in skipped)} messages)" if skipped else ""),
        ]
        if self.by_action("empty"):
            parts.append(f"{len(self.by_action('empty'))} empty")
        if rejected:
            parts.append(f"{rejected} messages rejected (did not decode)")
        if self.calibration_from:
            parts.append(f"calibration from {self.calibration_from}")
        return "; ".join(parts)


def _tool_versions() -> tuple[tuple[str, str], ...]:
    out = []
    for name in ("grasplog", "rosbags"):
        with suppress(importlib_metadata.PackageNotFoundError):
            out.append((name, importlib_metadata.version(name)))
    return tuple(out)


def _rosbags_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        OSError,
        KeyError,
        ValueError,
    )


@contextmanager
def _open_bag(path: Path) -> Iterator[AnyReader]:
    from rosbags.highlevel import AnyReader

    if not path.exists():
        msg = f"no bag at {path}; pass a ROS 1 .bag file or a rosbag2 directory"
        raise InputError(msg)
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        msg = f"{path} is a folder without metadata.yaml; a rosbag2 directory holds metadata.yaml and its .mcap or .db3 file"
        raise InputError(msg)
    try:
        reader = AnyReader([path])
        reader.open()
    except _rosbags_errors() as err:
        what = (
            "a ROS 1 .bag file"
            if path.suffix == ".bag"
            else "a rosbag2 directory (metadata.yaml and its storage file)"
        )
        msg = f"{path} is not a readable bag ({type(err).__name__}: {err}); expected {what}"
        raise InputError(msg) from err
    try:
        yield reader
    finally:
        with suppress(*_rosbags_errors()):
            reader.close()


def _storages(reader: AnyReader) -> list[object]:
    """The storage readers (mcap or sqlite3 files) behind a rosbag2 reader."""
    out: list[object] = []
    for r in reader.readers:
        storage = getattr(r, "storage", None)
        out.extend(getattr(storage, "storages", None) or ([storage] if storage is not None else []))
    return out


def _source_format(reader: AnyReader) -> SourceFormat:
    if not reader.is2:
        return "rosbag1"
    from rosbags.rosbag2.storage_mcap import McapReader

    storages = _storages(reader)
    return "rosbag2-mcap" if storages and isinstance(storages[0], McapReader) else "rosbag2-sqlite3"


def _connections(reader: AnyReader) -> list[Connection]:
    """rosbags' connections, each with the QoS of its storage file where they disagree.

    rosbags pairs a rosbag2's metadata.yaml connections with the storage file's by
    topic, type and QoS; when a recorder wrote different QoS to the two (ros2/rosbag2's
    own sqlite3 test bags do), it would read no message of that topic.
    """
    out = []
    for source in reader.connections:
        conn = source
        stored = [
            x
            for storage in getattr(conn.owner, "storages", ())
            for x in storage.connections
            if x.topic == conn.topic and x.msgtype == conn.msgtype
        ]
        if stored and not any(x.ext == conn.ext for x in stored):
            conn = conn._replace(ext=stored[0].ext)
        out.append(conn)
    return out


def _hint(reader: AnyReader, conn: Connection, raw: bytes) -> str:
    try:
        msg: Any = reader.deserialize(raw, conn.msgtype)
    except _rosbags_errors():
        return ""
    if conn.msgtype == "sensor_msgs/msg/Image":
        return str(msg.encoding)
    if conn.msgtype == "sensor_msgs/msg/CompressedImage":
        return str(msg.format)
    names = {str(s.name) for s in msg.status}
    return GRASPLOG_DIAGNOSTICS if "grasplog/recorder" in names else ""


def _foreign_schema(
    reader: AnyReader, conn: Connection, first_cdr: bytes | memoryview, conv: Typestore | None
) -> ForeignSchema | None:
    """The definition a copied topic keeps: the bag's own when it parses the first
    message, else the standard ROS 2 one of the same name; None when neither does."""
    std = typestore()
    name = conn.msgtype
    if conv is not None:  # ROS 1: the standard definition when the layout is the same.
        if name in std.fielddefs and same_wire(conv, std, name):
            return ForeignSchema(name, "ros2msg", schema_text(name))
        text, _ = conv.generate_msgdef(name, ros_version=2)
        return ForeignSchema(name, "ros2msg", text) if _parses(conv, first_cdr, name) else None
    from rosbags.interfaces import MessageDefinitionFormat

    if conn.msgdef.format != MessageDefinitionFormat.NONE and _parses(reader.typestore, first_cdr, name):
        encoding = "ros2idl" if conn.msgdef.format == MessageDefinitionFormat.IDL else "ros2msg"
        return ForeignSchema(name, encoding, conn.msgdef.data)
    if name in std.fielddefs and _parses(std, first_cdr, name):
        return ForeignSchema(name, "ros2msg", schema_text(name))
    return None


def _parses(store: Typestore, cdr: bytes | memoryview, msgtype: str) -> bool:
    try:
        store.deserialize_cdr(cdr, msgtype)
    except _rosbags_errors():
        return False
    return True


def _check(topic: str, cdr: bytes | memoryview, *, first: bool) -> tuple[Any, int | None]:
    """The decoded value of a mapped message and its header stamp (ns; None without one).

    Compressed colour is decoded (JPEG/PNG) on its first message only; later ones are
    checked by deserializing, which keeps a long import from decoding every frame.
    """
    spec = catalogue.spec_for(topic)
    if topic == catalogue.COLOR_COMPRESSED and not first:
        try:
            msg: Any = typestore().deserialize_cdr(cdr, spec.msgtype)
        except _rosbags_errors() as err:
            text = f"a corrupt {spec.msgtype} on {topic}: {err}"
            raise TopicError(text) from err
        return None, stamp_of(msg.header)
    value = catalogue.decode(topic, cdr, msgtype=spec.msgtype)
    stamp = getattr(value, "stamp_ns", None)
    if isinstance(stamp, int):
        return value, stamp
    if isinstance(value, tuple) and value and isinstance(getattr(value[0], "stamp_ns", None), int):
        return value, int(value[0].stamp_ns)
    return value, None


def _color_to_depth(
    color: CameraIntrinsics, depth: CameraIntrinsics
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """Colour pixel → depth pixel from the intrinsics alone (exact for registered depth;
    ignores the baseline between two sensors, i.e. exact at infinity)."""
    sx, sy = depth.fx / color.fx, depth.fy / color.fy
    return np.array([[sx, 0.0, depth.cx - sx * color.cx], [0.0, sy, depth.cy - sy * color.cy]])


def _calibration(color: CameraInfo | None, depth: CameraInfo | None) -> CameraCalibration | None:
    """Colour and depth intrinsics from the first camera_info of each; a missing one
    takes the other's (a registered depth stream)."""
    first = color or depth
    if first is None:
        return None
    c = first.intrinsics if color is None else color.intrinsics
    d = c if depth is None else depth.intrinsics
    return CameraCalibration(color=c, depth=d, color_to_depth=_color_to_depth(c, d))


def _restorable(reader: AnyReader) -> dict[str, dict[str, str]]:
    """``grasplog.*`` records a grasplog export left in the rosbag2's custom data."""
    out: dict[str, dict[str, str]] = {}
    for r in reader.readers:
        custom = getattr(getattr(getattr(r, "storage", None), "metadata", None), "custom", None) or {}
        for key, text in sorted(custom.items()):
            if not key.startswith(CUSTOM_PREFIX) or key in _NOT_RESTORED:
                continue
            try:
                record = json.loads(text)
            except ValueError:
                continue
            if isinstance(record, dict) and all(
                isinstance(k, str) and isinstance(v, str) for k, v in record.items()
            ):
                out[key] = record
    return out


def import_bag(
    bag: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    topics: Sequence[str] | None = None,
    topic_map: Mapping[str, str] | None = None,
    unmapped: UnmappedPolicy = "copy",
    show_progress: bool | None = None,
) -> ImportReport:
    """Import the bag at ``bag`` into a new session ``output`` (overwritten).

    Args:
        bag: A ROS 1 ``.bag`` file or a rosbag2 directory (sqlite3 or mcap storage).
        output: The session .mcap to write.
        topics: Import only these bag topics (default all).
        topic_map: Explicit ``{bag topic: session topic}`` entries, over the defaults.
        unmapped: ``copy`` topics no grasplog topic takes under their own name (their
            definitions kept), or ``skip`` them (counted).
        show_progress: Progress bar on stderr (None: when it is a terminal).

    Raises InputError for a bag that does not open or read, or a bad topic selection or
    map; SessionWriteError when the session cannot be written (nothing is left behind).
    """
    src, out = Path(bag), os.fspath(output)
    if src.exists() and Path(out).resolve() == src.resolve():
        msg = f"import writes a new session; the output {out} is the bag itself: pass another -o"
        raise InputError(msg)
    with _open_bag(src) as reader:
        fmt = _source_format(reader)
        by_topic: dict[str, list[Connection]] = {}
        for conn in _connections(reader):
            by_topic.setdefault(conn.topic, []).append(conn)
        if topics is not None:
            missing = sorted(set(topics) - set(by_topic))
            if missing:
                msg = f"the bag has no topic {', '.join(missing)}; its topics are {sorted(by_topic)}"
                raise InputError(msg)
            by_topic = {t: c for t, c in by_topic.items() if t in set(topics)}
        return _import(
            reader,
            src=src,
            out=out,
            fmt=fmt,
            by_topic=by_topic,
            topic_map=topic_map,
            unmapped=unmapped,
            show_progress=show_progress,
        )


def _import(
    reader: AnyReader,
    *,
    src: Path,
    out: str,
    fmt: SourceFormat,
    by_topic: Mapping[str, list[Connection]],
    topic_map: Mapping[str, str] | None,
    unmapped: UnmappedPolicy,
    show_progress: bool | None,
) -> ImportReport:
    errors = _rosbags_errors()
    conv = None if reader.is2 else conversion_store(reader.typestore)

    def to_cdr(conn: Connection, raw: bytes) -> bytes | memoryview:
        return raw if conv is None else conv.ros1_to_cdr(raw, conn.msgtype)

    firsts: dict[str, tuple[Connection, bytes]] = {}
    try:
        for name, conns in sorted(by_topic.items()):
            head = reader.messages(connections=conns)
            first = next(head, None)
            head.close()
            if first is not None:
                firsts[name] = (first[0], first[2])
    except errors as err:
        msg = f"reading {src} failed ({type(err).__name__}: {err}); the bag is damaged"
        raise InputError(msg) from err
    bag_topics = []
    for name, conns in sorted(by_topic.items()):
        types = {c.msgtype for c in conns}
        msgtype = types.pop() if len(types) == 1 else ""
        head_msg = firsts.get(name)
        hint = _hint(reader, *head_msg) if head_msg and msgtype in _HINTED else ""
        count = sum(c.msgcount for c in conns) if head_msg else 0
        bag_topics.append(BagTopic(name, msgtype, count, hint))
    plans = plan_topics(bag_topics, topic_map=topic_map, unmapped=unmapped)
    in_bag = {t.name: t.count for t in bag_topics}

    schemas: dict[str, ForeignSchema] = {}
    for name, plan in list(plans.items()):
        if plan.action in ("copied", "renamed"):
            conn, raw = firsts[name]
            try:
                schema = _foreign_schema(reader, conn, to_cdr(conn, raw), conv)
            except errors:
                schema = None
            if schema is None:
                plans[name] = TopicPlan(
                    name, plan.msgtype, "", "skipped", "its definition does not parse its messages"
                )
            else:
                schemas[plan.destination] = schema

    start_ns = reader.start_time if reader.message_count else 0
    clock = VirtualClock(start_ns)
    info = SessionInfo(
        start_time_ns=start_ns,
        tool_versions=_tool_versions(),
        scenario="import",
        extra=(("source", src.name), ("source_format", fmt)),
    )
    written = dict.fromkeys(plans, 0)
    rejected = dict.fromkeys(plans, 0)
    infos: dict[str, tuple[str, CameraInfo]] = {}
    restored = _restorable(reader)
    wanted = [c for name, conns in by_topic.items() if plans[name].destination for c in conns]
    writer = ImportWriter(out, clock=clock, session_info=info, diagnostics_interval_ns=0)
    try:
        for dst, schema in schemas.items():
            writer.add_foreign_topic(dst, schema)
        stream = reader.messages(connections=wanted) if wanted else iter(())
        total = sum(c.msgcount for c in wanted)
        try:
            for conn, log_ns, raw in progress(
                stream, total=total, desc="import", unit="msg", enabled=show_progress
            ):
                plan = plans[conn.topic]
                if log_ns > clock.now_ns():
                    clock.set(log_ns)
                try:
                    cdr = to_cdr(conn, raw)
                except errors:
                    rejected[conn.topic] += 1
                    continue
                if plan.action != "mapped":
                    writer.write_foreign(plan.destination, cdr, log_time_ns=log_ns, publish_time_ns=log_ns)
                    written[conn.topic] += 1
                    continue
                try:
                    value, publish_ns = _check(plan.destination, cdr, first=not written[conn.topic])
                except TopicError:
                    rejected[conn.topic] += 1
                    continue
                if plan.destination in (catalogue.COLOR_INFO, catalogue.DEPTH_INFO):
                    infos.setdefault(plan.destination, (conn.topic, value))
                if plan.destination == catalogue.ROBOT_DESCRIPTION and not written[conn.topic]:
                    writer.add_attachment(_URDF_ATTACHMENT, str(value).encode("utf-8"), "application/xml")
                writer.write_encoded(
                    plan.destination,
                    cdr,
                    log_time_ns=log_ns,
                    publish_time_ns=log_ns if publish_ns is None else publish_ns,
                    droppable=False,
                )
                written[conn.topic] += 1
        except errors as err:
            msg = f"reading {src} failed ({type(err).__name__}: {err}); the bag is damaged, nothing was imported"
            raise InputError(msg) from err
        for name, record in restored.items():
            writer.add_metadata(name, record)
        calib_from = "bag metadata" if META_CALIBRATION in restored else ""
        if not calib_from:
            color, depth = infos.get(catalogue.COLOR_INFO), infos.get(catalogue.DEPTH_INFO)
            calib = _calibration(color[1] if color else None, depth[1] if depth else None)
            if calib is not None:
                writer.set_calibration(calib)
                calib_from = " and ".join(s for s, _ in (x for x in (color, depth) if x is not None))
        summary = writer.close()
    except BaseException:
        with suppress(GrasplogError):
            writer.close()
        Path(out).unlink(missing_ok=True)
        raise
    return ImportReport(
        source=str(src),
        output=out,
        source_format=fmt,
        topics=tuple(
            TopicImport(plans[name], in_bag[name], written[name], rejected[name]) for name in sorted(plans)
        ),
        calibration_from=calib_from,
        restored_metadata=tuple(sorted(restored)),
        write=summary,
    )
