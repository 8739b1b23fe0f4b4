"""Per-topic recorder health: what producers handed in, what reached the file, gaps.

Two views are kept. The *producer view* (received, dropped) is updated under the
writer's lock by the threads that call ``write``; it is exact at close. The *file view*
is updated by the writer thread alone, from the messages it dequeues: ``received`` is
the highest sequence number seen plus one, ``dropped`` the holes in the sequence, gaps
come from log times. The ``/diagnostics`` messages carry the file view, so the bytes of a
session do not depend on thread timing.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Final

from grasplog.types import TopicHealth

__all__ = ["GAP_FACTOR", "FileHealth"]

#: A gap is an interval between two messages of a topic longer than this many times
#: the topic's running mean interval (after ``_WARMUP`` intervals).
GAP_FACTOR: Final = 3.0
_WARMUP: Final = 5
_ALPHA: Final = 0.1


@dataclass(slots=True)
class _TopicFileState:
    next_sequence: int = 0
    written: int = 0
    last_log_ns: int = -1
    mean_interval_ns: float = 0.0
    intervals: int = 0
    gaps: int = 0
    max_gap_ns: int = 0


class FileHealth:
    """The writer thread's deterministic view of each topic (safe to read from any thread)."""

    def __init__(self) -> None:
        self._topics: dict[str, _TopicFileState] = {}
        self._lock = threading.Lock()

    def record(self, topic: str, *, sequence: int, log_time_ns: int) -> None:
        """Count one message written (``sequence`` as assigned at ``write``)."""
        with self._lock:
            self._record(topic, sequence, log_time_ns)

    def _record(self, topic: str, sequence: int, log_time_ns: int) -> None:
        state = self._topics.get(topic)
        if state is None:
            state = self._topics[topic] = _TopicFileState()
        state.next_sequence = max(state.next_sequence, sequence + 1)
        state.written += 1
        if state.last_log_ns >= 0:
            interval = log_time_ns - state.last_log_ns
            if interval > 0:
                if state.intervals >= _WARMUP and interval > GAP_FACTOR * state.mean_interval_ns:
                    state.gaps += 1
                state.max_gap_ns = max(state.max_gap_ns, interval)
                if state.intervals == 0:
                    state.mean_interval_ns = float(interval)
                else:
                    state.mean_interval_ns += _ALPHA * (interval - state.mean_interval_ns)
                state.intervals += 1
        state.last_log_ns = max(state.last_log_ns, log_time_ns)

    def written(self, topic: str) -> int:
        with self._lock:
            state = self._topics.get(topic)
            return 0 if state is None else state.written

    def snapshot(self, producer: dict[str, tuple[int, int]] | None = None) -> tuple[TopicHealth, ...]:
        """Per-topic counters, sorted by topic.

        ``producer`` maps topic → (received, dropped) from the producer view; when given
        (at close), it replaces the file view's estimate of those two counters.
        """
        with self._lock:
            return self._snapshot(producer)

    def _snapshot(self, producer: dict[str, tuple[int, int]] | None) -> tuple[TopicHealth, ...]:
        names = set(self._topics) | set(producer or {})
        out = []
        for name in sorted(names):
            state = self._topics.get(name) or _TopicFileState()
            if producer is not None and name in producer:
                received, dropped = producer[name]
            else:
                received, dropped = state.next_sequence, state.next_sequence - state.written
            out.append(
                TopicHealth(
                    topic=name,
                    received=received,
                    written=state.written,
                    dropped=dropped,
                    gaps=state.gaps,
                    max_gap_ns=state.max_gap_ns,
                )
            )
        return tuple(out)
