"""Clocks the recorder takes its log times from (integer nanoseconds).

The writer never reads a clock of its own: the caller injects one. Live recording uses
:class:`MonotonicClock` (monotonic, offset to an epoch the caller chose once, e.g. the
wall-clock time at start); replay and simulation use :class:`VirtualClock`, which only
moves when told to.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

from grasplog.errors import InputError

__all__ = ["Clock", "MonotonicClock", "VirtualClock"]


@runtime_checkable
class Clock(Protocol):
    """A source of log times in nanoseconds."""

    def now_ns(self) -> int:
        """The current time (ns)."""
        ...


class MonotonicClock:
    """``time.monotonic_ns()`` shifted so that it reads ``epoch_ns`` when created.

    ``epoch_ns`` is supplied by the caller (for a live session typically
    ``time.time_ns()`` read once at start); the clock then never jumps with NTP.
    """

    __slots__ = ("_offset_ns",)

    def __init__(self, *, epoch_ns: int) -> None:
        if epoch_ns < 0:
            msg = f"a clock epoch must be >= 0 ns, got {epoch_ns}; pass e.g. time.time_ns() read once"
            raise InputError(msg)
        self._offset_ns = epoch_ns - time.monotonic_ns()

    def now_ns(self) -> int:
        """Monotonic time since the caller's epoch (ns)."""
        return time.monotonic_ns() + self._offset_ns


class VirtualClock:
    """A clock that moves only by :meth:`set` and :meth:`advance` (thread-safe)."""

    __slots__ = ("_lock", "_now_ns")

    def __init__(self, start_ns: int = 0) -> None:
        if start_ns < 0:
            msg = f"a virtual clock starts at >= 0 ns, got {start_ns}"
            raise InputError(msg)
        self._now_ns = start_ns
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        """The time last set (ns)."""
        with self._lock:
            return self._now_ns

    def set(self, ns: int) -> None:
        """Jump to ``ns``; a clock never goes back, so ``ns`` must not be earlier."""
        with self._lock:
            if ns < self._now_ns:
                msg = f"a virtual clock cannot go back from {self._now_ns} ns to {ns} ns; replay inputs in log-time order"
                raise InputError(msg)
            self._now_ns = ns

    def advance(self, ns: int) -> None:
        """Move forward by ``ns`` (>= 0)."""
        if ns < 0:
            msg = f"a virtual clock advances by >= 0 ns, got {ns}"
            raise InputError(msg)
        with self._lock:
            self._now_ns += ns
