"""Rewrite a damaged session keeping every intact message (``grasplog recover``).

The source is read leniently (corrupt chunks skipped, a missing footer tolerated); the
intact messages are written again with their original log times, publish times and
sequence numbers, with every metadata record and attachment that survived, plus a
``grasplog.recovery`` record saying what was kept.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from grasplog import topics
from grasplog.errors import InputError, SessionReadError, SessionWriteError
from grasplog.progress import progress
from grasplog.recorder.compression import default_compression_for, library_id
from grasplog.recorder.mcap_file import McapFile
from grasplog.replay.reader import SessionReader

__all__ = ["META_RECOVERY", "RecoverReport", "recover_session"]

META_RECOVERY: Final = "grasplog.recovery"
_CHUNK_INTERVAL_NS: Final = 250_000_000
_CHUNK_SIZE: Final = 4 * 1024 * 1024


@dataclass(frozen=True, slots=True)
class RecoverReport:
    """What ``recover_session`` kept.

    Attributes:
        source: The damaged file.
        output: The rewritten file.
        kept: Messages written to ``output``.
        lost: Messages known lost (None when the source cannot tell, e.g. no footer).
        complete: True when nothing was lost.
        problems: What was wrong with the source.
    """

    source: str
    output: str
    kept: int
    lost: int | None
    complete: bool
    problems: tuple[str, ...] = ()

    def summary(self) -> str:
        """One line for a user."""
        if self.complete:
            return f"recovered all {self.kept} messages of {self.source} into {self.output}"
        lost = (
            "an unknown number of messages (the file has no footer)"
            if self.lost is None
            else f"{self.lost} messages"
        )
        why = f" ({self.problems[0]})" if self.problems else ""
        return f"recovered {self.kept} messages of {self.source} into {self.output}; lost {lost}{why}"


def recover_session(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, show_progress: bool | None = None
) -> RecoverReport:
    """Copy every intact message of ``src`` into a new, complete session ``dst``.

    Raises SessionReadError when nothing could be read from ``src`` (the CLI exits 2).
    """
    source, output = os.fspath(src), os.fspath(dst)
    if Path(source).resolve() == Path(output).resolve():
        msg = f"recover writes a new file; the output {output} is the damaged input itself: pass another -o"
        raise InputError(msg)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        reader = SessionReader(source, strict=False)
    with reader:
        problems = list(reader.problems)
        if reader.recovered_messages == 0 and not reader.metadata():
            msg = f"nothing could be read from {source} ({'; '.join(problems) or 'no message, no metadata'}); it is not a recoverable session"
            raise SessionReadError(msg)
        expected = reader.summary_message_count
        try:
            out = McapFile(output, profile=topics.PROFILE, library=library_id())
        except OSError as err:
            msg = f"cannot create {output}: {err.strerror or err}"
            raise SessionWriteError(msg, path=output) from err
        kept = 0
        try:
            for name, data in reader.metadata().items():
                if name != META_RECOVERY:
                    out.add_metadata(name, data)
            channel_map: dict[int, int] = {}
            schema_map: dict[str, int] = {}
            now_ns = -1
            with warnings.catch_warnings(record=True) as read_warnings:
                warnings.simplefilter("always")
                stream = reader.messages(decode=False)
                for message in progress(
                    stream, total=reader.recovered_messages, desc="recover", unit="msg", enabled=show_progress
                ):
                    channel = channel_map.get(message.channel_id)
                    if channel is None:
                        encoding, schema_name, schema_encoding, schema_data = reader.channel_schema(
                            message.channel_id
                        )
                        schema = schema_map.get(schema_name)
                        if schema is None:
                            schema = out.register_schema(
                                name=schema_name, encoding=schema_encoding, data=schema_data
                            )
                            schema_map[schema_name] = schema
                        channel = out.register_channel(
                            topic=message.topic, message_encoding=encoding, schema_id=schema
                        )
                        channel_map[message.channel_id] = channel
                    comp = default_compression_for(message.topic)
                    size = out.add_message(
                        comp.key,
                        codec=comp.codec,
                        level=comp.level,
                        channel_id=channel,
                        sequence=message.sequence,
                        log_time_ns=message.log_time_ns,
                        publish_time_ns=message.publish_time_ns,
                        data=message.data,
                    )
                    kept += 1
                    if size >= _CHUNK_SIZE:
                        out.close_chunk(comp.key)
                    if message.log_time_ns > now_ns:
                        now_ns = message.log_time_ns
                        for group, start_ns in out.open_groups():
                            if now_ns - start_ns >= _CHUNK_INTERVAL_NS:
                                out.close_chunk(group)
            problems.extend(str(w.message) for w in read_warnings)
            skipped = len(read_warnings)
            for attachment in reader.attachments():
                out.add_attachment(
                    name=attachment.name,
                    media_type=attachment.media_type,
                    data=attachment.data,
                    log_time_ns=attachment.log_time_ns,
                )
            lost = None if expected is None else max(expected - kept, 0)
            complete = reader.data_complete and skipped == 0 and (lost is None or lost == 0)
            if complete and lost is None:
                lost = 0
            out.add_metadata(
                META_RECOVERY,
                {
                    "kept": str(kept),
                    "lost": "unknown" if lost is None else str(lost),
                    "complete": "true" if complete else "false",
                    "problems": "; ".join(problems),
                },
            )
            out.finish()
        except OSError as err:
            msg = f"writing {output} failed ({err.strerror or err}) after {kept} messages; free space and run recover again"
            raise SessionWriteError(msg, path=output, kept_messages=out.kept_messages) from err
        finally:
            out.close()
    return RecoverReport(
        source=source, output=output, kept=kept, lost=lost, complete=complete, problems=tuple(problems)
    )
