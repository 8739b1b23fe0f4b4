"""What identifies a session's input and a replay's output: topic roles and digests.

A replay regenerates the pipeline's topics (:data:`grasplog.topics.PIPELINE_TOPICS`)
and copies every other topic unchanged except ``/diagnostics`` (recorder health, which
its own writer reports). The copied topics are the session's *input*; the sha256 of
their messages, in total order, is the **input hash** a golden records so that it is
never regenerated from a different input by accident.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterable
from typing import Final

from grasplog.replay.pairing import RawMessage
from grasplog.topics import DIAGNOSTICS, PIPELINE_TOPICS

__all__ = ["InputHasher", "input_sha256", "is_copied_input", "is_pipeline_output"]

_OUTPUTS: Final = frozenset(PIPELINE_TOPICS)
_LEN: Final = struct.Struct("<QQ")


def is_pipeline_output(topic: str) -> bool:
    """True for the topics a replay regenerates."""
    return topic in _OUTPUTS


def is_copied_input(topic: str) -> bool:
    """True for the topics a replay copies unchanged (its input)."""
    return topic not in _OUTPUTS and topic != DIAGNOSTICS


class InputHasher:
    """Incremental input hash: topic, log time (ns) and bytes of each input message, in order."""

    __slots__ = ("_count", "_sha")

    def __init__(self) -> None:
        self._sha = hashlib.sha256()
        self._count = 0

    def update(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Add one message (ignored unless its topic is a copied input)."""
        if not is_copied_input(topic):
            return
        self._sha.update(topic.encode())
        self._sha.update(b"\0")
        self._sha.update(_LEN.pack(log_time_ns, len(data)))
        self._sha.update(data)
        self._count += 1

    @property
    def count(self) -> int:
        """Input messages hashed so far."""
        return self._count

    def hexdigest(self) -> str:
        return self._sha.hexdigest()


def input_sha256(messages: Iterable[RawMessage]) -> str:
    """The input hash of messages in total order (pipeline outputs and diagnostics skipped)."""
    hasher = InputHasher()
    for m in messages:
        hasher.update(m.topic, m.log_time_ns, m.data)
    return hasher.hexdigest()
